"""A generated scenario suite: many seeded scenarios of the case study's kind, to say how
often the pipeline works rather than that it works on four hand-made ones.

Each scenario (docs/planning.md, "The suite"):

* the goal pose is the nominal arm's forward kinematics at a joint configuration inside
  the limits (extensions in the middle 70 % of their stroke, bends within 70 % of their
  range), so the arm can reach it; the goal lies 40 to 160 mm from the straight start's
  tip, turned at most 1.2 rad from its orientation, and an arm whose every length is 5 %
  short (the uncertainty's worst case) still reaches its position at the goal
  orientation (`case_study.goal_reach_shortfall` below -5 mm);
* 1 to 4 obstacles of the three shapes, each placed near the straight tip path or near a
  link's swept path (beside a joint frame of the arm halfway to the goal configuration),
  none within 4 mm of the arm at the start or at the goal configuration, of the goal's
  tolerance ball grown by the tool's half-width, or of another obstacle;
* the standard 5 % uncertainty and eq. 79 disturbance, BELBIC-SMC with a sliding slope
  of 160 /s (the dissertation's 10 /s leaves long arms' light axial joints a steady
  error that a metre of arm turns into centimetres), and a duration from the distance
  and turn at the planner's speed limits plus 2 s to hold;
* the goal's orientation tolerance (5 deg by default), and a run seed of the file's own
  for its perturbed arm and its disturbance (`run_seed`), unless one is given for all.

The same (modules, index, seed) gives the same scenario on every machine: each draws from
its own `numpy.random.default_rng([seed, modules, index])`.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from emrm_drake.arm.spec import ArmSpec
from emrm_drake.mechanics.kinematics import forward_kinematics, joint_frame_poses
from emrm_drake.mechanics.lie import so3_log
from emrm_drake.systems.obstacles import SHAPES, Obstacle
from emrm_drake.systems.planner import PlannerParams
from emrm_drake.systems.controllers import DISSERTATION

MAX_SUITE_COUNT = 1000  # scenarios per module count
SUITE_MODULES = (2, 3, 4, 6)
# the shapes the generator draws from, named here: a shape added to the registry changes
# no generated suite
SUITE_SHAPES = ("sphere", "box", "cylinder")


@dataclass(frozen=True)
class SuiteParams:
    min_distance: float = 0.040  # m, goal from the start tip
    max_distance: float = 0.160
    max_turn: float = 1.2  # rad, goal orientation from the start's
    extension_band: tuple = (0.15, 0.85)  # of the stroke
    bend_fraction: float = 0.7  # of the bend range
    rotation_range: float = 0.6  # rad, each axial joint and the end-effector
    obstacles: tuple = (1, 4)
    clearance: float = 0.004  # m, obstacle to arm (start, goal), to each other
    reach_margin: float = 0.005  # m, the 5 %-short arm still reaches this far past the goal
    uncertainty: float = 0.05
    hold: float = 2.0  # s to hold the goal after the planned arrival
    lift_margin: float = 2.0  # extension effort >= this x the weight above (long arms)
    # 1/s. The 1 kHz sign law holds s one disturbance step off zero (s ~ -d h / J), so a
    # joint settles d h / (J lambda) off: 51 mrad on a 4-module arm's axial joints (J
    # 0.0094 kg m^2) under eq. 79's 4.8 N m at the dissertation's 10 /s, 3 mrad at 160 /s
    # (docs/planning.md, "Stiffer sliding surfaces for long arms")
    sliding_slope: float = 160.0
    # m^2/rad^2, the OCA-IK's orientation weight (1 rad weighs like 10 mm, the default 50):
    # where a link's obstacle task and the end-effector task conflict, the position
    # yields less (the goal surface is a position); docs/planning.md section 3
    rotation_weight: float = 1e-4
    tangent_release: str = "clear-path"  # the planner's rule (`PlannerParams`)
    # deg, the goal's orientation tolerance every file gives (goal.orientation_tolerance),
    # so every method is scored on the pose; None: position only (the development suite)
    orientation_tolerance: float | None = 5.0


def _short_arm(spec: ArmSpec, fraction: float) -> ArmSpec:
    """Every length `fraction` shorter (negative: longer): the uncertainty's worst case
    for reach (and, with the long arm, for what the straight start touches)."""
    k = 1.0 - fraction
    modules = tuple(dataclasses.replace(m, lower_length=m.lower_length * k,
                                        upper_length=m.upper_length * k)
                    for m in spec.module_specs)
    ee = spec.end_effector
    if ee is not None:
        ee = dataclasses.replace(ee, length=ee.length * k)
    return dataclasses.replace(spec, module_specs=modules, end_effector=ee)


def sample_goal(spec: ArmSpec, rng: np.random.Generator, p: SuiteParams, tries: int = 200):
    """(q_goal, goal 4x4) within the suite's bounds, or None after `tries` draws."""
    from pydrake.math import RigidTransform

    from emrm_drake.experiments.case_study import goal_reach_shortfall

    chain = spec.chain()
    short = _short_arm(spec, p.uncertainty)
    start = forward_kinematics(spec, np.zeros(chain.num_dof))
    for _ in range(tries):
        q = np.zeros(chain.num_dof)
        scaled = np.zeros(chain.num_dof, bool)
        for k, j in enumerate(chain.joints):
            if j.kind == "prismatic":
                q[k] = j.upper * rng.uniform(*p.extension_band)
            elif j.name.endswith("_bend"):
                q[k] = rng.choice((-1.0, 1.0)) * rng.uniform(0.15, 1.0) * p.bend_fraction * j.upper
                scaled[k] = True
            else:
                q[k] = rng.uniform(-p.rotation_range, p.rotation_range)
        target = rng.uniform(p.min_distance, p.max_distance)

        def distance(lam):
            x = np.where(scaled, lam * q, q)
            return float(np.linalg.norm(forward_kinematics(spec, x)[:3, 3] - start[:3, 3])), x

        d1, q1 = distance(1.0)
        if d1 < p.min_distance:
            continue
        lo, hi = 0.0, 1.0
        if d1 > target:  # bisect the bends' scale to the target distance
            for _ in range(30):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if distance(mid)[0] < target else (lo, mid)
            q1 = distance(hi)[1]
        X = forward_kinematics(spec, q1)
        d = float(np.linalg.norm(X[:3, 3] - start[:3, 3]))
        turn = float(np.linalg.norm(so3_log(X[:3, :3] @ start[:3, :3].T)))
        if not (p.min_distance <= d <= p.max_distance) or turn > p.max_turn:
            continue
        shortfall = goal_reach_shortfall(short, RigidTransform(X))
        if shortfall is not None and shortfall > -p.reach_margin:
            continue
        return q1, X
    return None


def _random_obstacle(name: str, rng: np.random.Generator) -> Obstacle:
    return SHAPES[str(rng.choice(SUITE_SHAPES))].random(name, rng)


def _unit_perpendicular(axis: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    v -= (v @ axis) * axis
    return v / np.linalg.norm(v)


class _ArmGeometry:
    """An arm's plant and SceneGraph alone, to sample its collision surfaces."""

    def __init__(self, spec):
        from pydrake.systems.framework import DiagramBuilder

        from emrm_drake.arm.plant import add_plant_and_scene_graph, arm_collision_geometries

        builder = DiagramBuilder()
        self.plant, self.scene_graph, _ = add_plant_and_scene_graph(builder, spec)
        self.plant.Finalize()
        self.arm_geometries = arm_collision_geometries(self.plant)
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()


def _arm_points(station, context, q) -> np.ndarray:
    """Points on the arm's collision surfaces at q (about 2 mm apart), world frame."""
    from pydrake.geometry import Box, Cylinder, Sphere

    plant, sg = station.plant, station.scene_graph
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), q)
    query = sg.get_query_output_port().Eval(sg.GetMyContextFromRoot(context))
    inspector = query.inspector()
    out = []
    for gid in station.arm_geometries:
        shape = inspector.GetShape(gid)
        X = query.GetPoseInWorld(gid)
        if isinstance(shape, Box):
            h = 0.5 * np.array([shape.width(), shape.depth(), shape.height()])
            axes = [np.linspace(-c, c, max(2, int(2 * c / 0.002) + 1)) for c in h]
            g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
            pts = g[np.any(np.isclose(np.abs(g), h), axis=1)]
        elif isinstance(shape, Cylinder):
            r, half = shape.radius(), 0.5 * shape.length()
            a = np.linspace(0, 2 * math.pi, max(8, int(2 * math.pi * r / 0.002)), endpoint=False)
            z = np.linspace(-half, half, max(2, int(2 * half / 0.002) + 1))
            A, Z = np.meshgrid(a, z)
            side = np.stack([r * np.cos(A), r * np.sin(A), Z], -1).reshape(-1, 3)
            rr = np.linspace(0, r, max(2, int(r / 0.002) + 1))
            R, A2 = np.meshgrid(rr, a)
            disc = np.stack([R * np.cos(A2), R * np.sin(A2), np.zeros_like(R)], -1).reshape(-1, 3)
            pts = np.vstack([side, disc + [0, 0, half], disc - [0, 0, half]])
        elif isinstance(shape, Sphere):
            k = max(50, int(4 * math.pi * shape.radius() ** 2 / 0.002 ** 2))
            i = np.arange(k) + 0.5
            phi, th = np.arccos(1 - 2 * i / k), math.pi * (1 + 5 ** 0.5) * i
            pts = shape.radius() * np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi),
                                             np.cos(phi)], -1)
        else:
            continue
        out.append(pts @ X.rotation().matrix().T + X.translation())
    return np.vstack(out)


def run_duration(start_tip, goal, hold: float, planner: PlannerParams | None = None) -> float:
    """s: the straight start's tip (m) to the `goal` pose (4x4) at the planner's speed
    limits, 30 % slack, then `hold` s to hold, rounded up to half a second."""
    planner = planner or PlannerParams()
    turn = float(np.linalg.norm(so3_log(np.asarray(goal)[:3, :3])))
    travel = max(np.linalg.norm(np.asarray(goal)[:3, 3] - start_tip) / planner.max_speed,
                 turn / planner.max_angular_speed)
    return math.ceil(2.0 * (1.3 * travel + hold)) / 2.0


def run_seed(modules: int, index: int, seed: int) -> int:
    """A file's own seed for its perturbed arm and its disturbance: drawn from a stream of
    its own, so it leaves the file's geometry as the suite's seed draws it."""
    from emrm_drake.experiments.scenario import MAX_SEED

    return int(np.random.default_rng([seed, modules, index, 1]).integers(1, MAX_SEED))


def suite_scenario(modules: int, index: int, seed: int,
                   params: SuiteParams | None = None, fixed_run_seed: int | None = None) -> dict:
    """The scenario fields of suite member (modules, index) for `seed` (module doc). Each
    file's `seed` (its perturbed arm and disturbance) is its own (`run_seed`), or
    `fixed_run_seed` for every file."""
    from emrm_drake.experiments.scenario import load_scenario, scenario_path

    p = params or SuiteParams()
    rng = np.random.default_rng([seed, modules, index])
    spec = ArmSpec(modules=modules)
    name = f"suite_m{modules}_{index:03d}"
    from emrm_drake.experiments.case_study import build_case_study, check_geometry
    from emrm_drake.experiments.scenario import ScenarioError
    from emrm_drake.runtime.simulation import release_diagram

    base = load_scenario(scenario_path("case_study"), name=name, modules=modules,
                         lift_margin=p.lift_margin if modules > 2 else 0.0, obstacles=[])
    arms = [_ArmGeometry(a) for a in (spec, _short_arm(spec, p.uncertainty),
                                      _short_arm(spec, -p.uncertainty))]
    zero = np.zeros(spec.num_dof)
    # the straight start of the nominal, the all-short and the all-long arm: whatever lengths
    # a seed draws, its straight arm lies between them
    start_points = np.vstack([_arm_points(a, a.context, zero) for a in arms])
    planner = PlannerParams()
    start_tip = forward_kinematics(spec, zero)[:3, 3]
    for attempt in range(50):
        sample = sample_goal(spec, rng, p)
        if sample is None:
            continue
        q_goal, X = sample
        goal = X[:3, 3]
        arm = np.vstack([start_points, _arm_points(arms[0], arms[0].context, q_goal)])
        halfway = joint_frame_poses(spec, 0.5 * q_goal)
        wanted = int(rng.integers(p.obstacles[0], p.obstacles[1] + 1))
        placed: list[Obstacle] = []
        for _ in range(100 * wanted):
            if len(placed) == wanted:
                break
            ob = _random_obstacle(f"obstacle{len(placed) + 1}", rng)
            size = ob.bounding_radius()
            if rng.uniform() < 0.5:  # near the straight tip path
                axis = (goal - start_tip) / np.linalg.norm(goal - start_tip)
                c = start_tip + rng.uniform(0.25, 0.75) * (goal - start_tip)
                c = c + _unit_perpendicular(axis, rng) * rng.uniform(0.0, size + 0.010)
            else:  # beside a link, halfway to the goal configuration
                frame = halfway[int(rng.integers(1, len(halfway)))]
                axis = frame[:3, 2]
                c = frame[:3, 3] + _unit_perpendicular(axis, rng) * (
                    0.0212 + size + rng.uniform(0.002, 0.012))
            ob = dataclasses.replace(ob, position=c.tolist())
            if float(ob.distance(arm)[0].min()) < p.clearance:
                continue
            if float(ob.distance(goal)[0]) < base.goal_tolerance + planner.clearance_margin + p.clearance:
                continue
            if any(np.linalg.norm(c - np.asarray(o.position)) < size + o.bounding_radius() + p.clearance
                   for o in placed):
                continue
            if c[2] - size < 0.03:  # above the base block
                continue
            placed.append(ob)
        if len(placed) < p.obstacles[0]:
            continue
        duration = run_duration(start_tip, X, p.hold, planner)
        from pydrake.math import RollPitchYaw, RotationMatrix

        rpy = RollPitchYaw(RotationMatrix(X[:3, :3])).vector()
        fields = {"name": name,
                "description": f"Suite: {modules}-module arm, {len(placed)} obstacle(s), goal "
                               f"{np.linalg.norm(goal - start_tip) * 1e3:.0f} mm away "
                               f"(seed {seed}, index {index})",
                "modules": modules, "lift_margin": p.lift_margin if modules > 2 else 0.0,
                "uncertainty": p.uncertainty,
                "seed": (run_seed(modules, index, seed) if fixed_run_seed is None
                         else fixed_run_seed),
                "goal": {"position": [round(float(v), 6) for v in goal],
                         "rpy": [round(float(v), 6) for v in rpy],
                         **({} if p.orientation_tolerance is None
                            else {"orientation_tolerance": p.orientation_tolerance})},
                "obstacles": [o.as_dict(digits=6) for o in placed],
                "disturbance": "eq79", "controller": DISSERTATION,
                "sliding_slope": p.sliding_slope, "duration": duration,
                "planner": {"tangent_release": p.tangent_release},
                "ik": {"rotation_weight": p.rotation_weight}}
        case = None
        try:  # Drake's exact distances, the true arm of the file's seed
            case = build_case_study(load_scenario(text=scenario_yaml(fields, "")))
            check_geometry(case)
        except ScenarioError:
            continue
        finally:
            if case is not None:  # built only to check: let it go
                release_diagram(case.diagram)
        return fields
    raise RuntimeError(f"suite: no valid scenario for {modules} modules, index {index} after "
                       "50 goals (loosen the suite's bounds)")


def scenario_yaml(fields: dict, header: str) -> str:
    """A scenario file: a comment header, then the fields in flow style per entry."""
    import yaml

    lines = [f"# {line}" for line in header.splitlines()]
    for key, value in fields.items():
        if key == "obstacles" and not value:
            lines.append("obstacles: []")
        elif key == "obstacles":
            lines.append("obstacles:")
            lines += [f"  - {yaml.safe_dump(o, default_flow_style=True, width=1000, sort_keys=False).strip()}"
                      for o in value]
        else:
            lines.append(yaml.safe_dump({key: value}, default_flow_style=True, sort_keys=False,
                                        width=1000).strip()[1:-1])
    return "\n".join(lines) + "\n"


def suite_files(modules=SUITE_MODULES, count: int = 30, seed: int = 0,
                params: SuiteParams | None = None, progress=False,
                fixed_run_seed: int | None = None) -> dict[str, str]:
    """{file name: YAML text} of the suite. Each loads (`load_scenario`) and starts clear
    of its obstacles (`case_study.check_geometry`), whatever lengths a seed draws; each
    has its own run seed unless `fixed_run_seed` gives one for all."""
    from emrm_drake.experiments.scenario import load_scenario
    from emrm_drake.runtime.simulation import Progress

    if isinstance(count, bool) or not 1 <= count <= MAX_SUITE_COUNT:
        raise ValueError(f"count must be an integer in 1..{MAX_SUITE_COUNT} (got {count})")
    files = {}
    bar = Progress(len(modules) * count, progress, "suite", "scenarios")
    for m in modules:
        for k in range(count):
            fields = suite_scenario(m, k, seed, params, fixed_run_seed)
            text = scenario_yaml(fields, f"emrm suite: {m} modules, index {k}, seed {seed}\n"
                                         f"{fields['description']}")
            load_scenario(text=text)  # loads as written (suite_scenario checked it starts clear)
            files[f"{fields['name']}.yaml"] = text
            bar.update(bar.done + 1)
    bar.close()
    return files


def write_suite_files(directory: Path, files: dict, modules, count: int, seed: int,
                      params: SuiteParams | None = None,
                      fixed_run_seed: int | None = None) -> None:
    from emrm_drake.runtime.files import write_json, write_text

    for name, text in files.items():
        write_text(Path(directory) / name, text)
    write_json(Path(directory) / "suite.json", {
        "modules": list(modules), "count": count, "seed": seed,
        "run_seeds": "per file" if fixed_run_seed is None else fixed_run_seed,
        "params": dataclasses.asdict(params or SuiteParams()), "files": sorted(files)})


def suite_command(manifest: dict, out) -> str | None:
    """The `emrm suite` that writes the suite a `suite.json` describes into `out`, or None
    where it was made with parameters the command line does not set."""
    params = dict(manifest.get("params", {}))
    tolerance = params.pop("orientation_tolerance", None)
    defaults = json.loads(json.dumps(dataclasses.asdict(SuiteParams())))  # as suite.json has it
    defaults.pop("orientation_tolerance")
    if params != defaults:
        return None
    words = ["emrm suite", "--modules", ",".join(map(str, manifest["modules"])),
             "--count", str(manifest["count"]), "--seed", str(manifest["seed"])]
    if manifest.get("run_seeds", "per file") != "per file":
        words += ["--run-seed", str(manifest["run_seeds"])]
    if tolerance != 5.0:
        words += ["--orientation-tolerance", f"{tolerance or 0:g}"]
    return " ".join(words + ["--out", str(out)])

