"""`emrm live`: the case study as a station a person commands, in real time.

The diagram is the case study's (`case_study.build_case_study`: the true, perturbed arm
with its disturbance and IR sensors, the planner, the OCA-IK and the controller) with
one goal source swapped in, `SliderGoal`, which reads six Meshcat sliders (goal x, y, z
in mm, roll, pitch, yaw in degrees) and refuses a goal the arm cannot take. `LiveSession`
advances it at real-time rate 1 (`Pacer`, whose clock is injected so the pacing is tested
without timing), answers the Stop, Reset and Record buttons and keeps a one-line readout.
Meshcat listens on 127.0.0.1 only.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
from pydrake.common.value import Value
from pydrake.geometry import Rgba, Sphere
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import LeafSystem

from emrm_drake.experiments.case_study import (CaseStudy, _replay_scene, build_case_study,
                                               check_geometry, draw_goal, evaluate)
from emrm_drake.experiments.scenario import MAX_DURATION, Scenario, goal_refusal
from emrm_drake.runtime.files import TEMPORARY_MARK, run_directory, save_npz, write_json
from emrm_drake.runtime.simulation import make_simulator
from emrm_drake.systems.goals import goal_transform, goal_vector
from emrm_drake.systems.planner import MOTION_PERIOD

# (label, index into [x, y, z, roll, pitch, yaw], scale from SI to the slider's unit)
SLIDERS = (("goal x [mm]", 0, 1e3), ("goal y [mm]", 1, 1e3), ("goal z [mm]", 2, 1e3),
           ("goal roll [deg]", 3, 180 / math.pi), ("goal pitch [deg]", 4, 180 / math.pi),
           ("goal yaw [deg]", 5, 180 / math.pi))
BUTTONS = ("Stop", "Reset", "Record")
SLIDER_PERIOD = 0.05  # s of simulated time between two readings of the sliders
CHUNK = 0.05  # s of simulated time advanced between two looks at the clock and buttons
MAX_SESSION = MAX_DURATION  # s of simulated time: the logs grow with the session
REFUSED = Rgba(0.9, 0.1, 0.1, 0.6)


class SliderGoal(LeafSystem):
    """A goal source on Meshcat's sliders (`SLIDERS`, added here at the scenario's goal).

    Every SLIDER_PERIOD it reads them; when they have moved, the six values are a new
    goal unless `refusal(position)` (a reason, or None) refuses it: then the goal in
    force stays, the refused point is drawn red and `on_refusal(reason)` is called. Its
    state: [index, goal (x, y, z m, roll, pitch, yaw rad), refused (0/1), the sliders as
    last read (their units)]. Outputs `goal_pose`, `goal` (`goals.goal_vector`) and
    `refused`; the input `end_effector_pose` is unused (the sequencer's interface).
    `on_goal(X)` is called with each goal taken (the first at construction)."""

    def __init__(self, meshcat, goal: RigidTransform, refusal, *, ranges, on_refusal=None,
                 on_goal=None, period: float = SLIDER_PERIOD):
        super().__init__()
        self._meshcat, self._refusal, self._on_refusal = meshcat, refusal, on_refusal
        self._on_goal = on_goal or (lambda X: None)
        self._on_goal(goal)
        si = np.concatenate([goal.translation(), RollPitchYaw(goal.rotation()).vector()])
        readings = []
        for (label, k, scale), (lo, hi) in zip(SLIDERS, ranges):
            step = 1.0
            readings.append(meshcat.AddSlider(label, lo, hi, step, si[k] * scale))
        self.initial_readings = np.array(readings)
        self._state = self.DeclareDiscreteState(np.concatenate([[0.0], si, [0.0], readings]))
        self.DeclareAbstractInputPort("end_effector_pose", Value(RigidTransform()))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        ticket = {self.discrete_state_ticket(self._state)}
        self.DeclareAbstractOutputPort("goal_pose", lambda: Value(RigidTransform()),
                                       self._calc_pose, prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("goal", 7, lambda c, o: o.SetFromVector(
            goal_vector(int(self._value(c)[0]), self._pose(c))), prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("refused", 1, lambda c, o: o.SetFromVector(
            self._value(c)[7:8]), prerequisites_of_calc=ticket)

    def _value(self, context) -> np.ndarray:
        return context.get_discrete_state(self._state).value()

    def _pose(self, context) -> RigidTransform:
        v = self._value(context)
        return goal_transform(v[1:4], v[4:7])

    def _calc_pose(self, context, output):
        output.set_value(self._pose(context))

    def redraw(self, root_context) -> None:
        """Draw the goal in force again (`on_goal`)."""
        self._on_goal(self._pose(self.GetMyContextFromRoot(root_context)))

    def readings(self) -> np.ndarray:
        return np.array([self._meshcat.GetSliderValue(label) for label, _, _ in SLIDERS])

    def _update(self, context, discrete_state):
        state = self._value(context).copy()
        readings = self.readings()
        if np.array_equal(readings, state[8:14]):
            return
        state[8:14] = readings
        si = np.array([readings[k] / scale for (_, k, scale) in SLIDERS])
        reason = self._refusal(si[:3])
        if reason is None:
            state[0] += 1.0
            state[1:7] = si
            state[7] = 0.0
            self._meshcat.SetProperty("/goal_refused", "visible", False)
            self._on_goal(goal_transform(si[:3], si[3:]))
        else:
            state[7] = 1.0
            self._meshcat.SetObject("/goal_refused", Sphere(0.004), REFUSED)
            self._meshcat.SetTransform("/goal_refused", RigidTransform(si[:3]))
            self._meshcat.SetProperty("/goal_refused", "visible", True)
            if self._on_refusal is not None:
                self._on_refusal(reason)
        discrete_state.set_value(self._state, state)


class Pacer:
    """Real-time pacing with an injected clock: `wait(sim_time)` sleeps until wall time
    catches up with `sim_time / rate`. What the machine can do is measured apart from
    the sleeping: simulated seconds per busy wall second over the last `window` s. When
    the loop falls behind by more than `slack` s, the clock is slowed to that (never
    below `min_rate`) and `note` says so; once the machine could go 1.2 times faster
    than the clock, the rate recovers, up to `target`. The first chunk after a (re)start
    is not judged: it carries one-time costs (numba compiling the cores on an empty cache,
    Drake's first queries), and the pacing anchors at its end."""

    def __init__(self, target: float = 1.0, *, clock=time.monotonic, sleep=time.sleep,
                 slack: float = 0.25, window: float = 2.0, min_rate: float = 0.01):
        self.target, self.rate = float(target), float(target)
        self.clock, self.sleep = clock, sleep
        self.slack, self.window, self.min_rate = slack, window, min_rate
        self.note = ""
        self.restart(0.0)

    def restart(self, sim_time: float) -> None:
        """Anchor the pacing at `sim_time` now (at the start, and after a Reset)."""
        now = self.clock()
        self._wall0, self._sim0 = now, float(sim_time)
        self._last = (now, float(sim_time))  # the end of the last wait
        self._history = [(now, float(sim_time))]  # (wall, sim) at each wait, sleep included
        self._busy = []  # (wall at the wait, busy wall s, simulated s) per chunk
        self._warming = True  # the next wait ends the first chunk

    def achieved(self) -> float:
        """Simulated seconds per wall second over the last `window` s, sleep included."""
        (w0, s0), (w1, s1) = self._history[0], self._history[-1]
        return (s1 - s0) / (w1 - w0) if w1 > w0 else self.rate

    def capability(self) -> float:
        """Simulated seconds per busy wall second over the last `window` s."""
        busy = sum(b for _, b, _ in self._busy)
        return sum(s for _, _, s in self._busy) / busy if busy > 0 else math.inf

    def wait(self, sim_time: float) -> None:
        if self._warming:
            self.restart(sim_time)
            self._warming = False
            return
        now = self.clock()
        self._busy.append((now, now - self._last[0], sim_time - self._last[1]))
        self._history.append((now, sim_time))
        for series in (self._busy, self._history):
            while len(series) > 2 and now - series[0][0] > self.window:
                series.pop(0)
        due = self._wall0 + (sim_time - self._sim0) / self.rate
        if due > now:
            self.sleep(due - now)
            if self.rate < self.target and self.capability() >= 1.2 * self.rate:
                self._rebase(sim_time, min(self.target, self.capability() / 1.2))
        elif now - due > self.slack:  # behind: slow the clock to what the machine does
            self._rebase(sim_time, max(self.min_rate, min(self.target, self.capability())))
        self._last = (self.clock(), float(sim_time))

    def _rebase(self, sim_time: float, rate: float) -> None:
        self.rate = rate
        self._wall0, self._sim0 = self.clock(), float(sim_time)
        self.note = (f"cannot keep up: running at {rate:.2f}x real time" if rate < self.target
                     else "")


def live_scenario(scenario: Scenario) -> Scenario:
    """The scenario as a live session runs it: its goal (the first task) alone. The
    session runs past its `duration` (up to MAX_SESSION s), which still sets what the
    gains are designed for and the disturbance's period (`LiveSession`): eq. 79 grows
    with time, and past a few seconds overpowers the actuators it was printed for."""
    return dataclasses.replace(scenario, tasks=[]).validate()


class LiveSession:
    """The live loop (module doc). `step()` advances one CHUNK, paced; `run()` loops until
    Stop, Ctrl-C or MAX_SESSION; `reset()` and `record(out_dir)` are what the buttons do.
    `print_line(text, final)` shows the readout (a terminal rewrites one line)."""

    def __init__(self, scenario: Scenario, meshcat, out_dir=None, *, controller=None,
                 clock=time.monotonic, sleep=time.sleep, print_line=None):
        if controller is not None:
            scenario = dataclasses.replace(scenario, controller=controller)
        self.scenario = live_scenario(scenario)
        self.disturbance_period = self.scenario.duration
        self.meshcat, self.out_dir = meshcat, out_dir
        self.print_line = print_line or (lambda text, final=False: None)
        self.messages = []
        spec = self.scenario.spec()
        reach = spec.max_length * 1e3
        ranges = [(-reach, reach), (-reach, reach), (0.0, reach)] + [(-180.0, 180.0)] * 3
        obstacles = self.scenario.obstacles

        def refusal(position):
            reason = goal_refusal(spec, obstacles, position, reach=True)
            return None if reason is None else f"goal {_mm(position)} refused: it {reason}"

        def source(builder, case):
            return builder.AddNamedSystem("slider_goal", SliderGoal(
                meshcat, goal_transform(self.scenario.goal.position, self.scenario.goal.rpy),
                refusal, ranges=ranges, on_refusal=self._refused,
                on_goal=lambda X: draw_goal(meshcat, "/goal", X, self.scenario.goal_tolerance,
                                            0.1 * spec.max_length)))

        self.case: CaseStudy = build_case_study(self.scenario, meshcat, source,
                                                disturbance_period=self.disturbance_period)
        check_geometry(self.case)
        self.goals: SliderGoal = self.case.goal_source
        self.simulator = make_simulator(self.case.diagram, self.scenario.time_step)
        self.context = self.simulator.get_mutable_context()
        self._initial = self.context.Clone()
        for name in BUTTONS:
            meshcat.AddButton(name)
        from emrm_drake.experiments.teleop import frame_arm

        frame_arm(meshcat, self.scenario)
        self._clicks = {name: 0 for name in BUTTONS}
        self.pacer = Pacer(1.0, clock=clock, sleep=sleep)
        self.clock = clock
        self._start()

    # ------------------------------------------------------------------ the loop
    def _start(self) -> None:
        self.simulator.Initialize()
        visualizer = self.case.station.visualizer
        visualizer.DeleteRecording()
        visualizer.StartRecording(set_transforms_while_recording=True)
        self._wall0 = self.clock()
        self.pacer.restart(self.context.get_time())

    def _refused(self, reason: str) -> None:
        self.messages.append(reason)
        self.print_line(reason, True)

    def clicked(self, name: str) -> bool:
        """Whether button `name` was clicked since the last look."""
        clicks = self.meshcat.GetButtonClicks(name)
        new, self._clicks[name] = clicks > self._clicks[name], clicks
        return new

    def step(self) -> bool:
        """One CHUNK of simulated time, paced, and the buttons; False once stopped."""
        if self.clicked("Stop"):
            return False
        if self.clicked("Reset"):
            self.reset()
        if self.clicked("Record") and self.out_dir is not None:
            path = self.record(self.out_dir)
            self.print_line(f"recorded the session so far: {path}", True)
        t = self.context.get_time()
        if t >= MAX_SESSION - 1e-9:
            self.print_line(f"the session reached its {MAX_SESSION:g} s limit: Reset to go on",
                            True)
            return False
        self.simulator.AdvanceTo(min(t + CHUNK, MAX_SESSION))
        self.pacer.wait(self.context.get_time())
        return True

    def run(self) -> None:
        last, note = -math.inf, ""
        try:
            while self.step():
                now = self.clock()
                if self.pacer.note != note:  # slowed or recovered: said on its own line
                    note = self.pacer.note
                    self.print_line(note or "keeping up with real time again", True)
                if now - last >= 0.25:
                    self.print_line(self.readout())
                    last = now
        except KeyboardInterrupt:
            pass
        self.print_line(self.readout(), True)

    def reset(self) -> None:
        """Back to the start state: the arm, the goal and its sliders, the logs."""
        self.context.SetTimeStateAndParametersFrom(self._initial)
        for sink, _ in self.case.logs.values():
            sink.FindMutableLog(self.context).Clear()
        for (label, _, _), value in zip(SLIDERS, self.goals.initial_readings):
            self.meshcat.SetSliderValue(label, value)
        self.meshcat.SetProperty("/goal_refused", "visible", False)
        self._start()

    # ------------------------------------------------------------------ readouts
    def status(self) -> dict:
        """What the readout shows, in SI: time, achieved rate, tip error, clearance, and
        the planner's state (the field planning or stalled; a guided mode on its plan or
        fallen back to the field)."""
        c = self.context
        station = self.case.station
        X = station.diagram.GetOutputPort("end_effector_pose").Eval(
            station.diagram.GetMyContextFromRoot(c))
        goal = self.goals.GetOutputPort("goal_pose").Eval(self.goals.GetMyContextFromRoot(c))
        sensed = self.case.ik.GetOutputPort("clearance").Eval(
            self.case.ik.GetMyContextFromRoot(c))
        planner = self.case.planner
        stalled = (planner.GetOutputPort("status").Eval(planner.GetMyContextFromRoot(c))[0] > 0.5
                   if planner is not None else False)
        following = (bool(planner.GetOutputPort("following_plan").Eval(
                         planner.GetMyContextFromRoot(c))[0])
                     if planner is not None and planner.HasOutputPort("following_plan")
                     else None)  # a guided mode: on its plan, or fallen back to the field
        refused = self.goals.GetOutputPort("refused").Eval(self.goals.GetMyContextFromRoot(c))[0]
        return {"time_s": c.get_time(), "rate": self.pacer.achieved(),
                "tip_error_m": float(np.linalg.norm(X.translation() - goal.translation())),
                "clearance_m": float(np.min(sensed)), "stalled": bool(stalled),
                "following_plan": following,
                "refused": bool(refused > 0.5), "note": self.pacer.note}

    def readout(self) -> str:
        s = self.status()
        if self.case.planner is None:  # Drake's planners: the plan made at the start
            planner = f"{self.case.scenario.planning} plan"
        elif s["following_plan"] is not None and s["following_plan"]:
            planner = "following the plan"
        else:
            planner = "field " + ("stalled" if s["stalled"] else "planning") + \
                (", off the plan" if s["following_plan"] is not None else "")
        if s["refused"]:
            planner += ", last goal refused"
        clearance = self.case.scenario.sensor_range
        seen = ("nothing within " if s["clearance_m"] >= clearance - 1e-12 else "") + \
            f"{min(s['clearance_m'], clearance) * 1e3:.1f} mm"
        text = (f"t {s['time_s']:6.2f} s | {s['rate']:.2f}x real time | tip error "
                f"{s['tip_error_m'] * 1e3:6.1f} mm | nearest obstacle {seen} | {planner}")
        return text + (f" | {s['note']}" if s["note"] else "")

    def record(self, out_dir) -> Path:
        """The session so far: DIR/replay.html, DIR/metrics.json and DIR/log.npz, written as
        one unit (`runtime.files.run_directory`)."""
        from emrm_drake.runtime.replay import write_replay

        wall = self.clock() - self._wall0
        metrics, arrays = evaluate(self.case, self.context, wall)
        metrics["live_refusals"] = list(self.messages)
        visualizer = self.case.station.visualizer
        recording = visualizer.get_mutable_recording()
        recording.set_autoplay(True)
        visualizer.PublishRecording()
        self.meshcat.Delete("/goal")  # the live marker: the replay draws every goal
        self.meshcat.Delete("/goal_refused")
        title, caption = _replay_scene(self.meshcat, self.case.scenario, arrays, recording)
        try:
            with run_directory(out_dir) as tmp:
                write_replay(self.meshcat, tmp / "replay.html", title, caption)
                save_npz(tmp / "log.npz", **arrays)
                metrics["files"] = sorted([p.name for p in tmp.iterdir()
                                           if p.name != TEMPORARY_MARK] + ["metrics.json"])
                write_json(tmp / "metrics.json", metrics)
        finally:  # the live view again: no replay playing, the goal in force back
            from pydrake.geometry import MeshcatAnimation

            self.meshcat.SetAnimation(MeshcatAnimation())
            self.meshcat.Delete("/paths")
            self.meshcat.Delete("/goals")
            self.goals.redraw(self.context)
        return Path(out_dir) / "replay.html"


def _mm(position) -> str:
    p = np.asarray(position, float) * 1e3
    return f"({p[0]:.0f}, {p[1]:.0f}, {p[2]:.0f}) mm"
