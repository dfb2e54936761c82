"""The seed's single-link benchmark (ch. VI, eq. 77-78, Fig. 15-17) on Drake.

One 3-DOF module without end-effector (`ArmSpec(modules=1, end_effector=None)`), its
lengths and masses perturbed by up to 10 % (`uncertain_arm`), the eq. 78 disturbances on
the plant's applied-generalized-force input, sliding slope 5, and four controllers on the
same plant, disturbance and reference: sign SMC, boundary-layer SMC, BELBIC-SMC and
computed torque (Drake's InverseDynamicsController). Choices (docs/controllers.md):

* Reference (the seed's Fig. 15 is only a picture): q_d,j(t) = c_j - A_j cos(2 pi t / P),
  P = 2.5 s, so every joint is at rest at t = 0 and reverses at t = 1.25, 2.5, 3.75, 5,
  6.25 s (3 cycles in 7.5 s). c_j is the middle of the joint range; A_j the smaller of a
  third of the range and 95 % of the velocity limit / (2 pi / P), both from the spec.
  The plant starts at rest at the range centre c, A_j away from q_d(0) = c - A, so
  'errors converge' is a real question (the seed's Fig. 16 starts with an error too).
* Switching gain, the same for SMC, boundary layer and BELBIC-SMC (K_r = K_m, as the
  seed): K_j = margin * Dbar_j, Dbar_j = max_t |T_d,j| + fraction * max_t |(f0 + M0
  qdd_d)_j| along the reference (the lumped uncertainty bound that eq. 58 asks for),
  margin 1.5.
* Boundary layer: phi_j = 2 h K_j / M0_jj, twice the smallest layer for which the linear
  part of the sampled loop (one tick of hold delay) is stable.
* Computed torque: `computed_torque_gains(h, 20 rad/s)`, a triple pole at 20 rad/s, below
  the saturation-free bandwidth of every joint at the benchmark's start
  (`ct_saturation_free_bandwidth`: about 25, 22 and 34 rad/s), with the anti-windup
  integral of `make_computed_torque_controller` as a guard (docs/controllers.md).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (Adder, ConstantVectorSource, LogVectorOutput,
                                        Multiplexer, Sine)

from emrm_drake.experiments.metrics import tracking_metrics
from emrm_drake.arm.spec import ArmSpec
from emrm_drake.arm.plant import add_plant_and_scene_graph, uncertain_arm
from emrm_drake.systems.controllers import (DEFAULT_COMPUTED_TORQUE_BANDWIDTH, BelbicGains,
                                            BelbicSmcController, BoundaryLayerSmc,
                                            SlidingModeController, computed_torque_gains,
                                            effort_limits_in_velocity_order,
                                            make_computed_torque_controller,
                                            saturation_free_bandwidth)
from emrm_drake.systems.disturbances import DisturbanceSource, disturbance_profile_values

CONTROLLERS = ("smc", "boundary_layer", "belbic_smc", "computed_torque")
LABELS = {"smc": "sign SMC", "boundary_layer": "boundary-layer SMC",
          "belbic_smc": "BELBIC-SMC", "computed_torque": "computed torque"}


@dataclass(frozen=True)
class LinkExampleConfig:
    duration: float = 7.5  # s
    seed: int = 0  # model uncertainty (and eq. 79's rand if used)
    uncertainty: float = 0.10
    slope: float = 5.0  # alpha, 1/s
    control_period: float = 1e-3  # s
    plant_time_step: float = 1e-3  # s
    reference_period: float = 2.5  # s
    disturbance: str = "eq78"
    disturbance_scale: float = 1.0
    gain_margin: float = 1.5
    boundary_layer_factor: float = 2.0
    computed_torque_bandwidth: float = DEFAULT_COMPUTED_TORQUE_BANDWIDTH  # rad/s
    computed_torque_anti_windup: bool = True
    belbic: BelbicGains = field(default_factory=BelbicGains)

    def __post_init__(self):
        for name, lo, hi in (("duration", 0.01, 3600.0), ("uncertainty", 0.0, 0.5),
                             ("slope", 1e-6, 1e4), ("control_period", 1e-5, 0.1),
                             ("plant_time_step", 1e-5, 0.1), ("reference_period", 0.01, 1e3),
                             ("disturbance_scale", 0.0, 1e3), ("gain_margin", 1.0, 1e3),
                             ("boundary_layer_factor", 1.0, 1e3),
                             ("computed_torque_bandwidth", 1e-3, 1e4)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"LinkExampleConfig.{name} must be in [{lo:g}, {hi:g}] "
                                 f"(got {v!r})")


def link_spec() -> ArmSpec:
    return ArmSpec(modules=1, end_effector=None)


def reference_parameters(spec, period: float):
    """(center, amplitude) per joint from the spec's ranges and velocity limits."""
    chain = spec.chain()
    lo, hi, vmax = chain.lower_limits, chain.upper_limits, chain.velocity_limits
    omega = 2.0 * math.pi / period
    return 0.5 * (lo + hi), np.minimum((hi - lo) / 3.0, 0.95 * vmax / omega)


def reference_values(t, center, amplitude, period: float):
    """q_d, v_d, a_d at times t, shape t.shape + (n,)."""
    w = 2.0 * math.pi / period
    wt = w * np.asarray(t, dtype=float)[..., None]
    return (center - amplitude * np.cos(wt), amplitude * w * np.sin(wt),
            amplitude * w * w * np.cos(wt))


def _sample_times(config: LinkExampleConfig):
    h = config.control_period
    return np.arange(int(round(config.duration / h)) + 1) * h


def switching_gains(nominal_plant, center, amplitude, config: LinkExampleConfig):
    """K_j = margin * (max |T_d,j| + fraction * max |(f0 + M0 qdd_d)_j|) (module doc)."""
    t = _sample_times(config)[:: max(1, int(round(0.01 / config.control_period)))]
    n = nominal_plant.num_velocities()
    td = disturbance_profile_values(config.disturbance, t, n, config.seed, config.control_period)
    q, v, a = reference_values(t, center, amplitude, config.reference_period)
    ctx = nominal_plant.CreateDefaultContext()
    nominal = np.empty_like(q)
    for k in range(t.size):
        nominal_plant.SetPositions(ctx, q[k])
        nominal_plant.SetVelocities(ctx, v[k])
        nominal[k] = (nominal_plant.CalcMassMatrix(ctx) @ a[k] + nominal_plant.CalcBiasTerm(ctx)
                      - nominal_plant.CalcGravityGeneralizedForces(ctx))
    bound = (config.disturbance_scale * np.abs(td).max(axis=0)
             + config.uncertainty * np.abs(nominal).max(axis=0))
    return config.gain_margin * np.maximum(bound, 1e-9)


def boundary_layers(nominal_plant, q0, gains, config: LinkExampleConfig):
    ctx = nominal_plant.CreateDefaultContext()
    nominal_plant.SetPositions(ctx, q0)
    m = np.diag(nominal_plant.CalcMassMatrix(ctx))
    return config.boundary_layer_factor * config.control_period * gains / m


def quasi_sliding_band(setup: "LinkSetup") -> np.ndarray:
    """K_j h / (M0_jj alpha): the error band a sign switch can hold at period h.

    One tick of K_j sign(s) changes s by about K_j h / M0_jj; inside that band s carries
    no usable sign, and e = s / alpha is only known to within this width (joint units).
    """
    nominal = setup.arm.nominal_plant()
    ctx = nominal.CreateDefaultContext()
    nominal.SetPositions(ctx, setup.center)
    m = np.diag(nominal.CalcMassMatrix(ctx))
    cfg = setup.config
    return setup.gains * cfg.control_period / (m * cfg.slope)


def ct_saturation_free_bandwidth(setup: "LinkSetup") -> np.ndarray:
    """Per joint, the largest triple-pole bandwidth whose PID stays inside the effort limit
    at the benchmark's start (error A_j from rest at the range centre), with the gravity
    bias and the largest disturbance already spending part of the limit."""
    nominal = setup.arm.nominal_plant()
    ctx = nominal.CreateDefaultContext()
    nominal.SetPositions(ctx, setup.center)
    cfg = setup.config
    t = _sample_times(cfg)[:: max(1, int(round(0.01 / cfg.control_period)))]
    n = nominal.num_velocities()
    td = disturbance_profile_values(cfg.disturbance, t, n, cfg.seed, cfg.control_period)
    return saturation_free_bandwidth(
        np.diag(nominal.CalcMassMatrix(ctx)), nominal.CalcGravityGeneralizedForces(ctx),
        setup.amplitude, effort_limits_in_velocity_order(nominal),
        cfg.disturbance_scale * np.abs(td).max(axis=0))


def make_controller(name: str, nominal_plant, gains, phi, config: LinkExampleConfig):
    h = config.control_period
    if name == "smc":
        return SlidingModeController(nominal_plant, config.slope, gains, h)
    if name == "boundary_layer":
        return BoundaryLayerSmc(nominal_plant, config.slope, gains, phi, h)
    if name == "belbic_smc":
        return BelbicSmcController(nominal_plant, config.slope, gains, config.belbic, h, phi)
    if name == "computed_torque":
        kp, ki, kd = computed_torque_gains(h, config.computed_torque_bandwidth)
        return make_computed_torque_controller(nominal_plant, kp, ki, kd, h,
                                               anti_windup=config.computed_torque_anti_windup)
    raise ValueError(f"controller must be one of {', '.join(CONTROLLERS)} (got {name!r})")


@dataclass
class LinkSetup:
    """What every controller shares: the arm pair, reference, gains."""

    config: LinkExampleConfig
    arm: object
    center: np.ndarray
    amplitude: np.ndarray
    gains: np.ndarray
    boundary_layer: np.ndarray

    @classmethod
    def create(cls, config: LinkExampleConfig = LinkExampleConfig(), spec=None):
        arm = uncertain_arm(spec or link_spec(), config.uncertainty, config.seed)
        nominal = arm.nominal_plant()
        center, amplitude = reference_parameters(arm.nominal_spec, config.reference_period)
        gains = switching_gains(nominal, center, amplitude, config)
        phi = boundary_layers(nominal, center, gains, config)
        return cls(config, arm, center, amplitude, gains, phi)


def build_link_diagram(controller: str, setup: LinkSetup):
    """The closed loop of one controller; returns (diagram, loggers, plant)."""
    config = setup.config
    builder = DiagramBuilder()
    plant, _, _ = add_plant_and_scene_graph(builder, setup.arm.true_spec, config.plant_time_step)
    plant.Finalize()
    n = plant.num_velocities()
    nominal = setup.arm.nominal_plant()
    ctrl = builder.AddNamedSystem(controller, make_controller(
        controller, nominal, setup.gains, setup.boundary_layer, config))

    w = 2.0 * math.pi / config.reference_period
    sine = builder.AddNamedSystem("reference_sine", Sine(
        -setup.amplitude, np.full(n, w), np.full(n, math.pi / 2), True))  # -A cos(w t)
    offset = builder.AddNamedSystem("reference_center", ConstantVectorSource(setup.center))
    q_d = builder.AddNamedSystem("reference_position", Adder(2, n))
    builder.Connect(sine.get_output_port(0), q_d.get_input_port(0))
    builder.Connect(offset.get_output_port(), q_d.get_input_port(1))
    x_d = builder.AddNamedSystem("desired_state", Multiplexer([n, n]))
    builder.Connect(q_d.get_output_port(), x_d.get_input_port(0))
    builder.Connect(sine.get_output_port(1), x_d.get_input_port(1))

    builder.Connect(plant.get_state_output_port(), ctrl.GetInputPort("estimated_state"))
    builder.Connect(x_d.get_output_port(), ctrl.GetInputPort("desired_state"))
    builder.Connect(sine.get_output_port(2), ctrl.GetInputPort("desired_acceleration"))
    builder.Connect(ctrl.GetOutputPort("generalized_force"), plant.get_actuation_input_port())

    dist = builder.AddNamedSystem("disturbance", DisturbanceSource(
        config.disturbance, n, config.seed, config.control_period, config.disturbance_scale))
    builder.Connect(dist.get_output_port(), plant.get_applied_generalized_force_input_port())

    h = config.control_period
    loggers = {"state": LogVectorOutput(plant.get_state_output_port(), builder, h),
               "desired_state": LogVectorOutput(x_d.get_output_port(), builder, h),
               "generalized_force": LogVectorOutput(ctrl.GetOutputPort("generalized_force"),
                                                    builder, h)}
    if ctrl.HasOutputPort("robust_force"):
        loggers["robust_force"] = LogVectorOutput(ctrl.GetOutputPort("robust_force"), builder, h)
    if ctrl.HasOutputPort("belbic_state"):
        loggers["belbic_state"] = LogVectorOutput(ctrl.GetOutputPort("belbic_state"), builder, h)
    return builder.Build(), loggers, plant


def simulate_controller(controller: str, setup: LinkSetup, progress: bool = False) -> dict:
    """Run one controller; logs as arrays (t, q, v, q_d, v_d, u, robust) and wall time."""
    diagram, loggers, plant = build_link_diagram(controller, setup)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    plant.SetPositions(plant_context, setup.center)
    plant.SetVelocities(plant_context, np.zeros(plant.num_velocities()))
    start = time.perf_counter()
    simulator.Initialize()
    duration = setup.config.duration
    chunks = max(1, int(math.ceil(duration / 0.1)))
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=chunks, desc=LABELS.get(controller, controller), unit="0.1s",
                   file=sys.stderr, leave=False)
    for k in range(1, chunks + 1):
        simulator.AdvanceTo(min(duration, k * 0.1))
        if bar:
            bar.update()
    if bar:
        bar.close()
    wall = time.perf_counter() - start
    n = plant.num_velocities()
    logs = {k: lg.FindLog(context) for k, lg in loggers.items()}
    t = logs["state"].sample_times()
    x = logs["state"].data().T
    xd = logs["desired_state"].data().T
    out = {"t": t, "q": x[:, :n], "v": x[:, n:], "q_d": xd[:, :n], "v_d": xd[:, n:],
           "u": logs["generalized_force"].data().T, "wall_time_s": wall}
    if "robust_force" in logs:
        out["robust"] = logs["robust_force"].data().T
    if "belbic_state" in logs:
        out["belbic_state"] = logs["belbic_state"].data().T
    m = min(len(out["t"]), *(len(v) for k, v in out.items() if isinstance(v, np.ndarray)))
    return {k: (v[:m] if isinstance(v, np.ndarray) else v) for k, v in out.items()}


# --------------------------------------------------------------------------- verdict


def _third_rms(e):
    k = max(1, e.shape[0] // 3)
    return np.sqrt(np.mean(e[:k] ** 2, axis=0)), np.sqrt(np.mean(e[-k:] ** 2, axis=0))


def converging(result: dict, amplitude, tolerance: float = 0.05):
    """Per joint: the last third's RMS error is below half the first third's and below
    `tolerance` x the reference amplitude (the test of 'errors converge')."""
    first, last = _third_rms(result["q_d"] - result["q"])
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(first > 0, last / first, 0.0)
    return (ratio < 0.5) & (last < tolerance * np.asarray(amplitude)), ratio, last


def verdict(metrics: dict, results: dict, amplitude) -> dict:
    """The seed's claims, checked per joint from the numbers (docs/controllers.md)."""
    out = {}
    if "belbic_smc" in metrics and "smc" in metrics:
        b, s = metrics["belbic_smc"], metrics["smc"]
        less_tv = [x < y for x, y in zip(b["chattering_tv_per_s_per_joint"],
                                         s["chattering_tv_per_s_per_joint"])]
        less_hf = [x < y for x, y in zip(b["hf_power_fraction_per_joint"],
                                         s["hf_power_fraction_per_joint"])]
        out["belbic_chatters_less_than_smc_per_joint"] = [a and c for a, c in
                                                         zip(less_tv, less_hf)]
        out["belbic_chatters_less_than_smc"] = all(out["belbic_chatters_less_than_smc_per_joint"])
    conv = {}
    for name, r in results.items():
        ok, ratio, last = converging(r, amplitude)
        conv[name] = {"converges_per_joint": [bool(x) for x in ok],
                      "last_over_first_third_rms_per_joint": [float(x) for x in ratio]}
    out["convergence"] = conv
    if "belbic_smc" in conv and "smc" in conv:
        bj = conv["belbic_smc"]["converges_per_joint"]
        sj = conv["smc"]["converges_per_joint"]
        out["belbic_converges_and_smc_does_not_per_joint"] = [a and not c for a, c in
                                                            zip(bj, sj)]
        out["belbic_converges_and_smc_does_not"] = all(
            out["belbic_converges_and_smc_does_not_per_joint"])
    ranking = sorted(metrics, key=lambda k: metrics[k]["steady_rms_joint_error_rad"])
    out["ranking_by_steady_rms"] = ranking
    out["ranking_by_chattering_tv"] = sorted(metrics,
                                             key=lambda k: metrics[k]["chattering_tv_per_s"])
    return out


# --------------------------------------------------------------------------- output


def _atomic_write_text(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _atomic_savefig(fig, path: Path) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".png")
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def joint_units(spec):
    """(scale, position unit, force unit) per joint for what a person reads."""
    out = []
    for j in spec.chain().joints:
        if j.kind == "prismatic":
            out.append((1e3, "mm", "N"))
        else:
            out.append((180.0 / math.pi, "deg", "N m"))
    return out


def _grid(results, spec, title, ylabel_fmt, transform, path, names):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    joints = spec.chain().joints
    units = joint_units(spec)
    fig, axes = plt.subplots(len(joints), len(names), figsize=(3.6 * len(names), 2.4 * len(joints)),
                             sharex=True, squeeze=False)
    for c, name in enumerate(names):
        r = results[name]
        for j, joint in enumerate(joints):
            ax = axes[j, c]
            ax.plot(r["t"], transform(r, j, units[j]), lw=0.7)
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_title(LABELS.get(name, name), fontsize=10)
            if c == 0:
                ax.set_ylabel(ylabel_fmt.format(joint=joint.name, pos=units[j][1],
                                                force=units[j][2]), fontsize=8)
            if j == len(joints) - 1:
                ax.set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    _atomic_savefig(fig, path)
    plt.close(fig)


def write_figures(out: Path, results: dict, setup: LinkSetup) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spec = setup.arm.nominal_spec
    units = joint_units(spec)
    joints = spec.chain().joints
    any_r = next(iter(results.values()))
    paths = []
    fig, axes = plt.subplots(len(joints), 1, figsize=(7, 2.2 * len(joints)), sharex=True,
                             squeeze=False)
    reversals = np.arange(1, int(setup.config.duration / (setup.config.reference_period / 2)) + 1)
    for j, joint in enumerate(joints):
        ax = axes[j, 0]
        ax.plot(any_r["t"], any_r["q_d"][:, j] * units[j][0], "k", lw=1.2)
        for k in reversals * setup.config.reference_period / 2:
            if k < any_r["t"][-1]:
                ax.axvline(k, color="0.7", lw=0.6, ls="--")
        ax.set_ylabel(f"{joint.name}\nq_d ({units[j][1]})", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle("Fig. 15: reference trajectories (dashed: direction changes)")
    fig.tight_layout()
    paths.append(out / "fig15_reference.png")
    _atomic_savefig(fig, paths[-1])
    plt.close(fig)

    names = list(results)
    paths.append(out / "fig16_tracking_errors.png")
    _grid(results, spec, "Fig. 16: tracking error e = q_d - q", "{joint}\ne ({pos})",
          lambda r, j, u: (r["q_d"][:, j] - r["q"][:, j]) * u[0], paths[-1], names)
    paths.append(out / "fig17_control_inputs.png")
    _grid(results, spec, "Fig. 17: generalized force applied (saturated)",
          "{joint}\nu ({force})", lambda r, j, u: r["u"][:, j], paths[-1], names)
    robust = [n for n in names if "robust" in results[n]]
    if robust:
        paths.append(out / "fig17b_robust_terms.png")
        _grid(results, spec, "Robust terms: K_r sign(s), K_r sat(s/phi), u_p",
              "{joint}\nrobust ({force})", lambda r, j, u: r["robust"][:, j], paths[-1], robust)
    return paths


def _jsonable(x):
    """Per-joint parameters (numpy arrays, e.g. a BelbicGains.mu per joint) as lists."""
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"{type(x).__name__} is not JSON serialisable")


def _g(x) -> str:
    """A scalar or a per-joint list, compactly."""
    return "(" + ", ".join(f"{v:g}" for v in x) + ")" if isinstance(x, list) else f"{x:g}"


def _fmt(x) -> str:
    return f"{x:.3g}" if abs(x) >= 1e-3 or x == 0 else f"{x:.2e}"


def summary_markdown(report: dict, spec) -> str:
    joints = [j.name for j in spec.chain().joints]
    units = joint_units(spec)
    cfg = report["config"]
    lines = ["# Single-link benchmark (seed ch. VI, eq. 77-78)", "",
             f"Arm: {spec.modules} module, {len(joints)} joints ({', '.join(joints)}), "
             f"{cfg['uncertainty'] * 100:g} % length/mass uncertainty (seed {cfg['seed']}), "
             f"disturbance {cfg['disturbance']} x {cfg['disturbance_scale']:g}, slope "
             f"{cfg['slope']:g} 1/s, control period {cfg['control_period'] * 1e3:g} ms, "
             f"{cfg['duration']:g} s.", "",
             f"BELBIC reading: {_belbic_reading(cfg['belbic'])}; "
             f"mu {_g(cfg['belbic']['mu'])}, gamma {_g(cfg['belbic']['gamma'])}, delta "
             f"{_g(cfg['belbic']['delta'])}, rates {_g(cfg['belbic']['amygdala_rate'])} / "
             f"{_g(cfg['belbic']['orbitofrontal_rate'])}, G_A(0) "
             f"{_g(cfg['belbic']['initial_amygdala_weight'])}, bounds G_A <= "
             f"{_g(cfg['belbic']['weight_bound'])}, |G_OC| <= "
             f"{_g(cfg['belbic']['orbitofrontal_bound'])}.", "",
             "Computed torque: triple pole at "
             f"{min(cfg['computed_torque_bandwidth'], 0.1 / cfg['control_period']):g} rad/s "
             f"(kp, ki, kd = {', '.join(f'{x:.4g}' for x in report['computed_torque_gains_kp_ki_kd'])}), "
             f"{'with' if cfg['computed_torque_anti_windup'] else 'WITHOUT'} anti-windup; "
             "saturation-free bandwidth at the start per joint: " + ", ".join(
                 f"{x:.3g}" for x in report["computed_torque_saturation_free_bandwidth"])
             + " rad/s.", "",
             "Switching gain K_r = K_m per joint: " + ", ".join(
                 f"{g:.3g} {u[2]}" for g, u in zip(report["switching_gain"], units)) + ".",
             "Boundary layer phi per joint: " + ", ".join(
                 f"{p:.3g}" for p in report["boundary_layer"]) + " (units of s: m/s or rad/s).",
             "Quasi-sliding band K h / (M0_jj alpha) per joint (the error a sign switch can "
             "resolve at this control period): " + ", ".join(
                 f"{b * u[0]:.3g} {u[1]}" for b, u in zip(report["quasi_sliding_band"], units))
             + ".",
             "", "## Per joint", "",
             "Errors in mm (prismatic) or deg (revolute); TV = total variation of u per "
             "second; HF = share of u's power above "
             f"{next(iter(report['controllers'].values()))['hf_cutoff_hz']:g} Hz.", "",
             "| controller | joint | RMS error | max error | steady RMS (last third) | "
             "IAE | effort (int u^2 dt) | TV of u (/s) | HF fraction | du sign changes (/s) | "
             "converges |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    conv = report["verdict"]["convergence"]
    for name, m in report["controllers"].items():
        for j, joint in enumerate(joints):
            s, pu, fu = units[j]
            lines.append(
                f"| {LABELS.get(name, name)} | {joint} | "
                f"{_fmt(m['rms_joint_error_rad_per_joint'][j] * s)} {pu} | "
                f"{_fmt(m['max_joint_error_rad_per_joint'][j] * s)} {pu} | "
                f"{_fmt(m['steady_rms_joint_error_rad_per_joint'][j] * s)} {pu} | "
                f"{_fmt(m['iae_per_joint'][j] * s)} {pu} s | "
                f"{_fmt(m['control_effort_per_joint'][j])} {fu}^2 s | "
                f"{_fmt(m['chattering_tv_per_s_per_joint'][j])} {fu}/s | "
                f"{m['hf_power_fraction_per_joint'][j]:.3f} | "
                f"{_fmt(m['du_sign_changes_per_s_per_joint'][j])} | "
                f"{'yes' if conv[name]['converges_per_joint'][j] else 'no'} |")
    lines += ["", "## Wall time", ""]
    lines += [f"- {LABELS.get(n, n)}: {m['wall_time_s']:.2f} s" for n, m in
              report["controllers"].items()]
    v = report["verdict"]
    lines += ["", "## The seed's claims, checked", ""]
    if "belbic_chatters_less_than_smc" in v:
        per = v["belbic_chatters_less_than_smc_per_joint"]
        lines.append(
            f"- *BELBIC-SMC chatters less than sign SMC* (lower TV and HF fraction): "
            f"{'holds' if v['belbic_chatters_less_than_smc'] else 'does not hold'} "
            f"(per joint: {', '.join('yes' if x else 'no' for x in per)}).")
    if "belbic_converges_and_smc_does_not" in v:
        per = v["belbic_converges_and_smc_does_not_per_joint"]
        lines.append(
            f"- *BELBIC-SMC's errors converge while SMC's do not*: "
            f"{'holds' if v['belbic_converges_and_smc_does_not'] else 'does not hold'} "
            f"(per joint: {', '.join('yes' if x else 'no' for x in per)}). 'Converges' = "
            "last-third RMS < half the first third's and < 5 % of the reference amplitude.")
        bconv = conv["belbic_smc"]["converges_per_joint"]
        sconv = conv["smc"]["converges_per_joint"]
        if not v["belbic_converges_and_smc_does_not"]:
            parts = []
            if not all(bconv):
                parts.append("BELBIC-SMC does not converge on "
                             + ", ".join(j for j, ok in zip(joints, bconv) if not ok))
            if any(sconv):
                parts.append("sign SMC converges on "
                             + ", ".join(j for j, ok in zip(joints, sconv) if ok))
            lines.append("  Why it fails: " + "; ".join(parts) + ".")
    b = report["controllers"].get("belbic_smc")
    if b is not None and v.get("belbic_chatters_less_than_smc") and \
            cfg["belbic"]["integrand"] != "none" and \
            not all(conv["belbic_smc"]["converges_per_joint"]):
        peaks = b["robust_max_over_gain_per_joint"]
        lines.append("  But this is no merit where BELBIC-SMC does not track: its u_p peaks at "
                     + ", ".join(f"{100 * x:.2g} %" for x in peaks) + " of K_m per joint, "
                     + ("so its u is mostly the equivalent control alone." if max(peaks) < 0.5
                        else "a smooth term that does not regulate s to 0."))
    band = np.asarray(report["quasi_sliding_band"])
    wide = [joints[j] for j in np.flatnonzero(band > np.asarray(report["reference_amplitude"]))]
    if wide:
        lines.append(f"- Reason on {', '.join(wide)}: the quasi-sliding band K h / (M0_jj alpha) "
                     "exceeds the reference amplitude, so no switching law can hold these "
                     "joints at this control period (a scale problem of the model and eq. 78).")
    b = report["controllers"].get("belbic_smc")
    if b is not None and not v.get("belbic_chatters_less_than_smc", True):
        noisy = [f"{joints[j]} ({b['hf_power_fraction_per_joint'][j]:.2f})"
                 for j, ok in enumerate(v["belbic_chatters_less_than_smc_per_joint"]) if not ok]
        lines.append("- Reason BELBIC-SMC chatters on " + ", ".join(noisy) + " (HF fraction): "
                     "a large per-tick change of s makes the integral's increment throw it "
                     "across [-1, 1], so u_p itself switches between -K_m and +K_m.")
    if b is not None and not all(conv["belbic_smc"]["converges_per_joint"]):
        pinned = sum(abs(x) > 0.999 for x in b["belbic_final_integral"])
        rel = np.asarray(b["steady_rms_joint_error_rad_per_joint"]) / np.asarray(
            report["reference_amplitude"])
        held = "u_p / K_m" if cfg["belbic"]["integrand"] == "none" else "integrals"
        tail = (f" Final {held}: " + ", ".join(f"{x:.3g}" for x in b["belbic_final_integral"])
                + f" ({pinned} of {len(joints)} pinned at the +-1 clip); steady RMS error = "
                + ", ".join(f"{100 * x:.0f} %" for x in rel) + " of the start error A.")
        if cfg["belbic"]["integrand"] == "none":
            net = np.asarray(b["belbic_final_amygdala_weight"]) - np.asarray(
                b["belbic_final_orbitofrontal_weight"])
            lines.append(
                "- Where BELBIC-SMC (corrected reading) does not converge: it is a boundary "
                "layer of width phi / G, G = G_A - G_OC; final G " + ", ".join(
                    f"{x:.3g}" for x in net) + ", so s settles where the layer's slope holds "
                "the disturbance, as with the boundary-layer SMC, only nearer s = 0." + tail)
        elif cfg["belbic"]["integrand"] == "mo":
            lines.append(
                "- Reason BELBIC-SMC (reading \"mo\") does not converge: SI is a difference of "
                "s, so int(MO) dt telescopes to (G_A - G_OC) mu h_ref (s - s_anchor), clipped: "
                "a boundary layer centred on s_anchor (s_0, or where the integral last "
                "clipped), never on s = 0; a layer narrow enough to hold the disturbance clips "
                "during the start and re-anchors near s_0." + tail)
        else:
            lines.append(
                "- Reason BELBIC-SMC (eq. 68 as printed) does not converge: its integrand "
                "SI x MO = (G_A - G_OC) SI^2 has the sign of the net weight, never that of s, "
                "and SI is a difference of s, so u_p has no rest point at s = 0." + tail)
    lines.append("- Ranking by steady RMS error (total): " + ", ".join(
        LABELS.get(n, n) for n in v["ranking_by_steady_rms"]) + ".")
    lines.append("- Ranking by chattering (total TV of u): " + ", ".join(
        LABELS.get(n, n) for n in v["ranking_by_chattering_tv"]) + ".")
    lines += ["", "Why, and what the numbers mean: docs/controllers.md.", ""]
    return "\n".join(lines)


def _belbic_reading(b: dict) -> str:
    """One line naming the BELBIC reading of a config (its dict form)."""
    si = ("SI = mu s / phi" if b["sensory_input"] == "surface"
          else "SI = mu (s_r - s_r-1), s_-1 = "
          + ("s_0" if b["initial_previous_s"] == "first" else "0"))
    u_p = {"si_mo": "u_p = K_m int(SI x MO) dt (eq. 68 as printed)",
           "mo": "u_p = K_m int(MO) dt", "none": "u_p = K_m clip(MO)"}[b["integrand"]]
    name = ("as printed" if (b["sensory_input"], b["integrand"]) == ("difference", "si_mo")
            else "corrected, reading 12" if (b["sensory_input"], b["integrand"]) == (
                "surface", "none") else "mixed")
    return f"{name}: {si}, {u_p}"


def run_link_example(out_dir, config: LinkExampleConfig = LinkExampleConfig(),
                     controllers=CONTROLLERS, progress: bool = False, figures: bool = True) -> dict:
    """Run the benchmark; write metrics.json, summary.md and the figures into out_dir."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out_dir must be a directory (got the file {out})")
    for name in controllers:
        if name not in CONTROLLERS:
            raise ValueError(f"controller must be one of {', '.join(CONTROLLERS)} (got {name!r})")
    out.mkdir(parents=True, exist_ok=True)
    setup = LinkSetup.create(config)
    results, metrics = {}, {}
    freq = 1.0 / config.reference_period
    for name in controllers:
        r = simulate_controller(name, setup, progress=progress)
        results[name] = r
        m = tracking_metrics(r["t"], r["q"], r["q_d"], r["u"], freq)
        m["wall_time_s"] = r["wall_time_s"]
        if "robust" in r:  # how much of its switching gain the robust term actually uses
            m["robust_max_over_gain_per_joint"] = (np.abs(r["robust"]).max(axis=0)
                                                   / setup.gains).tolist()
        if "belbic_state" in r:
            b = r["belbic_state"]
            n = r["q"].shape[1]
            m["belbic_final_amygdala_weight"] = b[-1, :n].tolist()
            m["belbic_final_orbitofrontal_weight"] = b[-1, n:2 * n].tolist()
            m["belbic_final_integral"] = b[-1, 2 * n:3 * n].tolist()
        metrics[name] = m
    cfg = json.loads(json.dumps(dataclasses.asdict(config), default=_jsonable))
    report = {"config": cfg, "spec": repr(setup.arm.nominal_spec),
              "true_spec": repr(setup.arm.true_spec),
              "reference_center": setup.center.tolist(),
              "reference_amplitude": setup.amplitude.tolist(),
              "switching_gain": setup.gains.tolist(),
              "boundary_layer": setup.boundary_layer.tolist(),
              "quasi_sliding_band": quasi_sliding_band(setup).tolist(),
              "computed_torque_gains_kp_ki_kd": list(computed_torque_gains(
                  config.control_period, config.computed_torque_bandwidth)),
              "computed_torque_saturation_free_bandwidth": ct_saturation_free_bandwidth(
                  setup).tolist(),
              "controllers": metrics,
              "verdict": verdict(metrics, results, setup.amplitude)}
    if figures:
        report["figures"] = [p.name for p in write_figures(out, results, setup)]
    _atomic_write_text(out / "metrics.json", json.dumps(report, indent=2) + "\n")
    _atomic_write_text(out / "summary.md", summary_markdown(report, setup.arm.nominal_spec))
    report["results"] = results
    return report
