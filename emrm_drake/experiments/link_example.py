"""The dissertation's single-link benchmark (ch. VI, eq. 77-78, Fig. 15-17) on Drake.

The benchmark is a scenario like any other (`models/scenarios/link_example.yaml`): one
3-DOF module without end-effector, its lengths and masses perturbed by up to 10 %, the
eq. 78 disturbances, sliding slope 5, and the `joint_sine` reference; this module runs
the four controllers on the same plant, disturbance and reference through the one closed
loop (`case_study.build_case_study`) and the one gain design (`control_design`), then
checks the dissertation's claims and draws its figures. Choices (docs/controllers.md):

* Reference (the dissertation's Fig. 15 is only a picture): `scenario.JointSine`, period 2.5 s,
  so every joint is at rest at t = 0 and reverses at t = 1.25, 2.5, 3.75, 5, 6.25 s. The
  plant starts at rest at the range centre, A_j away from q_d(0), so 'errors converge'
  is a real question (the dissertation's Fig. 16 starts with an error too).
* Switching gain and boundary layer: `control_design` (K_j = 1.5 (D_j + 0.1 F_j), F along
  the reference; phi_j = 2 h K_j / M0_jj).
* Computed torque: a triple pole at 20 rad/s, below the saturation-free bandwidth of
  every joint at the benchmark's start (`ct_saturation_free_bandwidth`: about 25, 22 and
  34 rad/s), with the anti-windup integral of `make_computed_torque_controller` as a guard.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from emrm_drake.experiments.case_study import build_case_study, simulate
from emrm_drake.experiments.control_design import controller_params, design_times
from emrm_drake.experiments.scenario import Scenario
from emrm_drake.runtime.files import (check_run_directory, run_directory, save_figure,
                                      write_json, write_text)
from emrm_drake.systems.controllers import (CONVENTIONAL, DISSERTATION, controller_names, effort_limits_in_velocity_order,
                                            get_controller, label)
from emrm_drake.systems.controllers.computed_torque import saturation_free_bandwidth
from emrm_drake.systems.disturbances import disturbance_bound


def quasi_sliding_band(case) -> np.ndarray:
    """K_j h / (M0_jj alpha): the error band a sign switch can hold at period h.

    One tick of K_j sign(s) changes s by about K_j h / M0_jj; inside that band s carries
    no usable sign, and e = s / alpha is only known to within this width (joint units).
    """
    s = case.scenario
    nominal = case.station.arm.nominal_plant()
    ctx = nominal.CreateDefaultContext()
    nominal.SetPositions(ctx, case.reference["center"])
    m = np.diag(nominal.CalcMassMatrix(ctx))
    return case.design.switching_gain * s.control.period / (m * s.sliding_slope)


def ct_saturation_free_bandwidth(case) -> np.ndarray:
    """Per joint, the largest triple-pole bandwidth whose PID stays inside the effort limit
    at the benchmark's start (error A_j from rest at the range centre), with the gravity
    bias and the largest disturbance already spending part of the limit."""
    s = case.scenario
    nominal = case.station.arm.nominal_plant()
    ctx = nominal.CreateDefaultContext()
    nominal.SetPositions(ctx, case.reference["center"])
    n = nominal.num_velocities()
    return saturation_free_bandwidth(
        np.diag(nominal.CalcMassMatrix(ctx)), nominal.CalcGravityGeneralizedForces(ctx),
        case.reference["amplitude"], effort_limits_in_velocity_order(nominal),
        s.disturbance_scale * disturbance_bound(s.disturbance, design_times(s), n))


def simulate_controller(scenario: Scenario, controller: str, progress: bool = False):
    """Run one controller on the benchmark: (case, metrics, arrays)."""
    case = build_case_study(dataclasses.replace(scenario, controller=controller))
    metrics, arrays = simulate(case, progress=progress)
    return case, metrics, arrays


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
    """The dissertation's claims, checked per joint from the numbers (docs/controllers.md)."""
    out = {}
    if DISSERTATION in metrics and CONVENTIONAL in metrics:
        b, s = metrics[DISSERTATION], metrics[CONVENTIONAL]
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
    if DISSERTATION in conv and CONVENTIONAL in conv:
        bj = conv[DISSERTATION]["converges_per_joint"]
        sj = conv[CONVENTIONAL]["converges_per_joint"]
        out["belbic_converges_and_smc_does_not_per_joint"] = [a and not c for a, c in
                                                            zip(bj, sj)]
        out["belbic_converges_and_smc_does_not"] = all(
            out["belbic_converges_and_smc_does_not_per_joint"])
    for kind, key in (("extensions", "steady_rms_error_extensions_m"),
                      ("revolutes", "steady_rms_error_revolutes_rad")):
        if all(metrics[k][key] is not None for k in metrics):  # one unit per ranking
            out[f"ranking_by_steady_rms_{kind}"] = sorted(metrics, key=lambda k: metrics[k][key])
    out["ranking_by_chattering_tv"] = sorted(metrics,
                                             key=lambda k: metrics[k]["chattering_tv_per_s"])
    return out


# --------------------------------------------------------------------------- output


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
    joints = spec.chain().joints
    units = joint_units(spec)
    fig = Figure(figsize=(3.6 * len(names), 2.4 * len(joints)))
    axes = fig.subplots(len(joints), len(names), sharex=True, squeeze=False)
    for c, name in enumerate(names):
        r = results[name]
        for j, joint in enumerate(joints):
            ax = axes[j, c]
            ax.plot(r["t"], transform(r, j, units[j]), lw=0.7)
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_title(label(name), fontsize=10)
            if c == 0:
                ax.set_ylabel(ylabel_fmt.format(joint=joint.name, pos=units[j][1],
                                                force=units[j][2]), fontsize=8)
            if j == len(joints) - 1:
                ax.set_xlabel("time [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110, bbox_inches=None)


def write_figures(out: Path, results: dict, scenario: Scenario) -> list[Path]:
    spec = scenario.spec()
    units = joint_units(spec)
    joints = spec.chain().joints
    period = scenario.joint_sine.period
    any_r = next(iter(results.values()))
    fig = Figure(figsize=(7, 2.2 * len(joints)))
    axes = fig.subplots(len(joints), 1, sharex=True, squeeze=False)
    reversals = np.arange(1, int(scenario.duration / (period / 2)) + 1) * period / 2
    for j, joint in enumerate(joints):
        ax = axes[j, 0]
        ax.plot(any_r["t"], any_r["q_d"][:, j] * units[j][0], "k", lw=1.2)
        for k in reversals:
            if k < any_r["t"][-1]:
                ax.axvline(k, color="0.7", lw=0.6, ls="--")
        ax.set_ylabel(f"{joint.name}\nq_d [{units[j][1]}]", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle("Fig. 15: reference trajectories (dashed: direction changes)")
    fig.tight_layout()
    paths = [save_figure(fig, out / "fig15_reference.png", dpi=110, bbox_inches=None)]
    names = list(results)
    paths.append(_grid(results, spec, "Fig. 16: tracking error e = q_d - q", "{joint}\ne [{pos}]",
                       lambda r, j, u: (r["q_d"][:, j] - r["q"][:, j]) * u[0],
                       out / "fig16_tracking_errors.png", names))
    paths.append(_grid(results, spec, "Fig. 17: generalized force applied (saturated)",
                       "{joint}\nu [{force}]", lambda r, j, u: r["tau"][:, j],
                       out / "fig17_control_inputs.png", names))
    robust = [n for n in names if "robust" in results[n]]
    if robust:
        paths.append(_grid(results, spec, "Robust terms: K_r sign(s), K_r sat(s/phi), u_p",
                           "{joint}\nrobust [{force}]", lambda r, j, u: r["robust"][:, j],
                           out / "fig17b_robust_terms.png", robust))
    return paths


def _fmt(x) -> str:
    return f"{x:.3g}" if abs(x) >= 1e-3 or x == 0 else f"{x:.2e}"


def summary_markdown(report: dict, spec) -> str:
    joints = [j.name for j in spec.chain().joints]
    units = joint_units(spec)
    cfg = report["scenario"]
    ctl = cfg["control"]
    learning = ctl[get_controller(DISSERTATION).key()]  # the dissertation's controller's block
    lines = ["# Single-link benchmark (the dissertation's ch. VI, eq. 77-78)", "",
             f"Arm: {spec.modules} module, {len(joints)} joints ({', '.join(joints)}), "
             f"{cfg['uncertainty'] * 100:g} % length/mass uncertainty (seed {cfg['seed']}), "
             f"disturbance {cfg['disturbance']} x {cfg['disturbance_scale']:g}, slope "
             f"{cfg['sliding_slope']:g} 1/s, control period {ctl['period'] * 1e3:g} ms, "
             f"{cfg['duration']:g} s.", "",
             *[f"- {label(name)}: {text}." for name, text in report["designs"].items()
               if text], "",
             "Computed torque's saturation-free bandwidth at the start per joint: " + ", ".join(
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
                f"| {label(name)} | {joint} | "
                f"{_fmt(m['rms_joint_error_per_joint'][j] * s)} {pu} | "
                f"{_fmt(m['max_joint_error_per_joint'][j] * s)} {pu} | "
                f"{_fmt(m['steady_rms_joint_error_per_joint'][j] * s)} {pu} | "
                f"{_fmt(m['iae_per_joint'][j] * s)} {pu} s | "
                f"{_fmt(m['control_effort_per_joint'][j])} {fu}^2 s | "
                f"{_fmt(m['chattering_tv_per_s_per_joint'][j])} {fu}/s | "
                f"{m['hf_power_fraction_per_joint'][j] * 100:.1f} % | "
                f"{_fmt(m['du_sign_changes_per_s_per_joint'][j])} | "
                f"{'yes' if conv[name]['converges_per_joint'][j] else 'no'} |")
    lines += ["", "## Wall time", ""]
    lines += [f"- {label(n)}: {m['wall_time_s']:.2f} s" for n, m in
              report["controllers"].items()]
    v = report["verdict"]
    lines += ["", "## The dissertation's claims, checked", ""]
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
        bconv = conv[DISSERTATION]["converges_per_joint"]
        sconv = conv[CONVENTIONAL]["converges_per_joint"]
        if not v["belbic_converges_and_smc_does_not"]:
            parts = []
            if not all(bconv):
                parts.append("BELBIC-SMC does not converge on "
                             + ", ".join(j for j, ok in zip(joints, bconv) if not ok))
            if any(sconv):
                parts.append("sign SMC converges on "
                             + ", ".join(j for j, ok in zip(joints, sconv) if ok))
            lines.append("  Why it fails: " + "; ".join(parts) + ".")
    b = report["controllers"].get(DISSERTATION)
    if b is not None and v.get("belbic_chatters_less_than_smc") and \
            learning["integrand"] != "none" and \
            not all(conv[DISSERTATION]["converges_per_joint"]):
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
    b = report["controllers"].get(DISSERTATION)
    if b is not None and not v.get("belbic_chatters_less_than_smc", True):
        noisy = [f"{joints[j]} ({b['hf_power_fraction_per_joint'][j] * 100:.0f} %)"
                 for j, ok in enumerate(v["belbic_chatters_less_than_smc_per_joint"]) if not ok]
        lines.append("- Reason BELBIC-SMC chatters on " + ", ".join(noisy) + " (HF fraction): "
                     "a large per-tick change of s makes the integral's increment throw it "
                     "across [-1, 1], so u_p itself switches between -K_m and +K_m.")
    if b is not None and not all(conv[DISSERTATION]["converges_per_joint"]):
        pinned = sum(abs(x) > 0.999 for x in b["belbic_final_integral"])
        rel = np.asarray(b["steady_rms_joint_error_per_joint"]) / np.asarray(
            report["reference_amplitude"])
        held = "u_p / K_m" if learning["integrand"] == "none" else "integrals"
        tail = (f" Final {held}: " + ", ".join(f"{x:.3g}" for x in b["belbic_final_integral"])
                + f" ({pinned} of {len(joints)} pinned at the +-1 clip); steady RMS error = "
                + ", ".join(f"{100 * x:.0f} %" for x in rel) + " of the start error A.")
        if learning["integrand"] == "none":
            net = np.asarray(b["belbic_final_amygdala_weight"]) - np.asarray(
                b["belbic_final_orbitofrontal_weight"])
            lines.append(
                "- Where BELBIC-SMC (corrected reading) does not converge: it is a boundary "
                "layer of width phi / G, G = G_A - G_OC; final G " + ", ".join(
                    f"{x:.3g}" for x in net) + ", so s settles where the layer's slope holds "
                "the disturbance, as with the boundary-layer SMC, only nearer s = 0." + tail)
        elif learning["integrand"] == "mo":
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
    for kind in ("extensions", "revolutes"):
        if f"ranking_by_steady_rms_{kind}" in v:
            lines.append(f"- Ranking by steady RMS error ({kind}): " + ", ".join(
                label(n) for n in v[f"ranking_by_steady_rms_{kind}"]) + ".")
    lines.append("- Ranking by chattering (total TV of u): " + ", ".join(
        label(n) for n in v["ranking_by_chattering_tv"]) + ".")
    lines += ["", "Why, and what the numbers mean: docs/controllers.md.", ""]
    return "\n".join(lines)


def run_link_example(out_dir, scenario: Scenario, controllers=None,
                     progress: bool = False, figures: bool = True) -> dict:
    """Run the benchmark `scenario` (a `joint_sine` one) with each controller; write
    metrics.json, summary.md and the figures into out_dir. Returns the report, with the
    per-controller arrays under "results"."""
    if scenario.joint_sine is None:
        raise ValueError("the single-link benchmark needs a joint_sine scenario "
                         "(models/scenarios/link_example.yaml)")
    out = check_run_directory(out_dir)
    controllers = controller_names() if controllers is None else tuple(controllers)
    for name in controllers:
        get_controller(name)  # a one-line ValueError naming the registered ones
    results, metrics, designs, case = {}, {}, {}, None
    for name in controllers:
        case, m, arrays = simulate_controller(scenario, name, progress)
        results[name] = {**arrays, "wall_time_s": m["wall_time_s"]}
        metrics[name] = m
        designs[name] = get_controller(name).describe(
            case.design.gains, controller_params(case.scenario))
    s = scenario
    scenario_fields = {**dataclasses.asdict(s), "obstacles": [o.as_dict() for o in s.obstacles]}
    report = {"scenario": scenario_fields, "spec": repr(case.station.arm.nominal_spec),
              "true_spec": repr(case.station.arm.true_spec),
              "reference_center": case.reference["center"].tolist(),
              "reference_amplitude": case.reference["amplitude"].tolist(),
              "switching_gain": case.design.switching_gain.tolist(),
              "boundary_layer": case.design.boundary_layer.tolist(),
              "disturbance_bound": case.design.disturbance_bound.tolist(),
              "nominal_force_bound": case.design.nominal_force_bound.tolist(),
              "quasi_sliding_band": quasi_sliding_band(case).tolist(),
              "designs": designs,
              "computed_torque_saturation_free_bandwidth": ct_saturation_free_bandwidth(
                  case).tolist(),
              "controllers": metrics,
              "verdict": verdict(metrics, results, case.reference["amplitude"])}
    with run_directory(out) as work:  # the figures, the metrics and the summary: one unit
        if figures:
            report["figures"] = [p.name for p in write_figures(work, results, s)]
        write_json(work / "metrics.json", report)
        write_text(work / "summary.md", summary_markdown(report, case.station.arm.nominal_spec))
    report["results"] = results
    return report
