"""Where the goal comes from: the closed loop reads it on its `goal_pose` input port, and a
goal source drives that port. `TaskSequencer` plays a scenario's task sequence (one goal
is a sequence of one), moving on when a task has been held or has timed out;
`emrm live`'s slider source is another (`experiments.live`).

`sequence_step` is the sequencer's numeric core, a plain function of its state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import Value
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import LeafSystem

from emrm_drake.mechanics.lie import so3_log
from emrm_drake.systems.planner import MOTION_PERIOD

HOLD_SLACK = 1e-9  # s: sample times are sums of the period; a hold of exactly `hold` counts


def goal_transform(position, rpy) -> RigidTransform:
    """X_W_goal of a goal given as position (m) and Drake's roll-pitch-yaw (rad)."""
    return RigidTransform(RollPitchYaw(np.asarray(rpy, float)), np.asarray(position, float))


@dataclass(frozen=True)
class SequencedGoal:
    """One task as the sequencer judges it: the pose, the goal surface's radius (m), the
    orientation tolerance (rad, None: position only), the hold and the timeout (s, None:
    none)."""

    pose: RigidTransform
    tolerance: float
    orientation_tolerance: float | None
    hold: float
    timeout: float | None = None

    def inside(self, X_m: np.ndarray) -> bool:
        """Whether the measured tip pose X_m (4x4) is within the goal's tolerances."""
        X = self.pose.GetAsMatrix4()
        if math.dist(X_m[:3, 3], X[:3, 3]) > self.tolerance:
            return False
        if self.orientation_tolerance is None:
            return True
        return float(np.linalg.norm(so3_log(X[:3, :3] @ X_m[:3, :3].T))) <= \
            self.orientation_tolerance


def goal_vector(index: int, pose: RigidTransform) -> np.ndarray:
    """A goal source's `goal` output: [index, x, y, z, roll, pitch, yaw] (m, rad)."""
    return np.concatenate([[float(index)], pose.translation(),
                           RollPitchYaw(pose.rotation()).vector()])


# the sequencer's state, one vector: [index, inside_since (NaN: outside)] then, per task,
# its start time (NaN: not begun) and how it ended (0 pending or current, 1 held, -1
# timed out)
HELD, TIMED_OUT = 1.0, -1.0


def initial_sequence(count: int, t0: float = 0.0) -> np.ndarray:
    state = np.full(2 + 2 * count, np.nan)
    state[0] = 0.0
    state[2 + count:] = 0.0
    state[2] = t0
    return state


def sequence_step(state: np.ndarray, t: float, X_m: np.ndarray,
                  tasks: list[SequencedGoal]) -> np.ndarray:
    """The sequencer's state after judging the measured tip pose X_m (4x4) at time t: the
    current task is held once its tip has stayed inside for `hold` s, timed out once
    `timeout` s have passed since it began; either moves on to the next task, except from
    the last, which stays current to the end of the run."""
    s = state.copy()
    count = len(tasks)
    k = int(s[0])
    task = tasks[k]
    if task.inside(X_m):
        if math.isnan(s[1]):
            s[1] = t
    else:
        s[1] = np.nan
    if k == count - 1:
        return s
    held = not math.isnan(s[1]) and t - s[1] >= task.hold - HOLD_SLACK
    late = task.timeout is not None and t - s[2 + k] >= task.timeout - HOLD_SLACK
    if held or late:
        s[2 + count + k] = HELD if held else TIMED_OUT
        s[0], s[1] = k + 1, np.nan
        s[2 + k + 1] = t
    return s


class TaskSequencer(LeafSystem):
    """A goal source (period MOTION_PERIOD): `end_effector_pose` (the measured tip) in;
    `goal_pose` (the current task's RigidTransform), `goal` (`goal_vector`) and `task`
    (the state vector of `sequence_step`) out, all from its discrete state."""

    def __init__(self, tasks: list[SequencedGoal], period: float = MOTION_PERIOD):
        super().__init__()
        if not tasks:
            raise ValueError("TaskSequencer needs at least one task")
        self.tasks = list(tasks)
        self._poses = [task.pose for task in self.tasks]
        self._pose_in = self.DeclareAbstractInputPort("end_effector_pose",
                                                      Value(RigidTransform()))
        self._state = self.DeclareDiscreteState(initial_sequence(len(self.tasks)))
        if len(self.tasks) > 1:  # one goal: nothing to move on to, no update to pay for
            self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareAbstractOutputPort(
            "goal_pose", lambda: Value(RigidTransform()), self._calc_goal,
            prerequisites_of_calc={self.discrete_state_ticket(self._state)})
        self.DeclareVectorOutputPort(
            "goal", 7, self._calc_goal_vector,
            prerequisites_of_calc={self.discrete_state_ticket(self._state)})
        self.DeclareStateOutputPort("task", self._state)
        self._vectors = [goal_vector(k, task.pose) for k, task in enumerate(self.tasks)]

    def _update(self, context, discrete_state):
        state = context.get_discrete_state(self._state).value()
        discrete_state.set_value(self._state, sequence_step(
            state, context.get_time(), self._pose_in.Eval(context).GetAsMatrix4(), self.tasks))

    def _calc_goal(self, context, output):
        k = int(context.get_discrete_state(self._state).value()[0])
        output.set_value(self._poses[k])

    def _calc_goal_vector(self, context, output):
        output.SetFromVector(self._vectors[int(context.get_discrete_state(
            self._state).value()[0])])

    def sequence(self, context) -> np.ndarray:
        """The sequencer's state in the root `context`."""
        return self.GetMyContextFromRoot(context).get_discrete_state(self._state).value().copy()
