"""Benchmark: `emrm live`'s loop in real time, for arms of 2, 3, 4 and 6 modules.

    .venv/bin/python bench/live.py [--modules 2 3 4 6] [--seconds 6] [--out runs/bench/live]

Per arm, one live session (`experiments.live.LiveSession`, the real clock, paced at real-time
rate 1) of `--seconds` simulated seconds, its goal moved by the sliders halfway: the case
study itself for 2 modules, `scenario.hyper_redundant_scenario(N)` under eq. 79 for more
(the case study carried over to N modules, lift_margin 2). Reports, per arm,
  * the achieved real-time rate (simulated s per wall s, sleeping included: 1.00 when the
    machine keeps up, less when the pacer had to slow the clock);
  * the capability (simulated s per busy wall s: what the loop could do unpaced), the
    headroom the real-time rate leaves;
  * the slowest 0.05 s chunk's real-time rate (a stall a person would see).
Writes <out>.json.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from emrm_drake.experiments.live import CHUNK, SLIDERS, LiveSession  # noqa: E402
from emrm_drake.experiments.scenario import (hyper_redundant_scenario, load_scenario,  # noqa: E402
                                             scenario_path)
from emrm_drake.runtime.files import write_json  # noqa: E402
from emrm_drake.runtime.replay import make_meshcat  # noqa: E402


def session_rates(modules: int, seconds: float) -> dict:
    scenario = (load_scenario(scenario_path("case_study")) if modules == 2 else
                hyper_redundant_scenario(modules, disturbance="eq79"))
    meshcat = make_meshcat()
    session = LiveSession(scenario, meshcat)
    goal = scenario.goal.position
    busy, worst, wall0 = 0.0, float("inf"), time.monotonic()
    while session.context.get_time() < seconds - 1e-9:
        if abs(session.context.get_time() - seconds / 2) < CHUNK / 2:  # a new goal, 10 mm over
            for (label, k, scale), v in zip(SLIDERS[:3], [goal[0] - 0.01, goal[1], goal[2]]):
                meshcat.SetSliderValue(label, v * scale)
        start = time.monotonic()
        t0 = session.context.get_time()
        session.simulator.AdvanceTo(t0 + CHUNK)
        spent = time.monotonic() - start
        busy += spent
        worst = min(worst, CHUNK / spent)
        session.pacer.wait(session.context.get_time())
    wall = time.monotonic() - wall0
    return {"modules": modules, "dof": len(scenario.q0()), "simulated_s": seconds,
            "achieved_rate": seconds / wall, "capability_rate": seconds / busy,
            "slowest_chunk_rate": worst, "note": session.pacer.note}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--modules", type=int, nargs="+", default=[2, 3, 4, 6])
    parser.add_argument("--seconds", type=float, default=6.0)
    parser.add_argument("--out", type=Path, default=Path("runs/bench/live"))
    args = parser.parse_args()
    rows = []
    print(f"{'modules':>7} {'DOF':>4} {'achieved x real time':>21} {'capability':>11} "
          f"{'slowest chunk':>14}")
    for n in args.modules:
        r = session_rates(n, args.seconds)
        rows.append(r)
        print(f"{n:>7} {r['dof']:>4} {r['achieved_rate']:>21.2f} {r['capability_rate']:>11.2f} "
              f"{r['slowest_chunk_rate']:>14.2f}  {r['note']}", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_json(args.out.with_suffix(".json"), {"cores": os.cpu_count(), "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
