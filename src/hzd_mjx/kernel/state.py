"""The kernel's packed rows: each a flat float64 or int64 vector with named fields, laid out from one list.

One robot's controller state and rollout totals (`ControllerState` and `core.Carry` of the JAX task) are a
float row (`FLOAT`) and an int row (`INT`); its working memory for one tick is a scratch row (`SCRATCH`); a
recorded tick is a `RECORD` row.
Every offset comes from the field lists below, through `Fields`; compiled code reads the frozen tables
`F` and `I` (a field's first column: `row[F.avg_velocity + 1]`), `F_COLUMNS` and `W` (a field's columns:
`row[F_COLUMNS.step_start_q]`, `w[W.alpha]`); `R` and `R_COLUMNS` likewise for a recorded tick. The float
and int fields carry the names of the JAX structs' fields (`backends.native_rows` relies on it).
"""

from __future__ import annotations

import collections

from hzd_mjx.config import RewardConfig
from hzd_mjx.hzd import bezier, params, policy, symmetry

_PAIR = 2  # (vx, vy) or (pitch, roll)
_XYZ = 3


class Fields:
    """Named fields of a packed row, contiguous, in list order.

    fields: ((name, size), ...). `at`: a namedtuple of each field's first column; `columns`: a namedtuple of
    each field's slice; `size`: the row's length. Both namedtuples are constants numba freezes.
    """

    def __init__(self, kind: str, fields: tuple[tuple[str, int], ...]):
        self.fields = tuple(fields)
        names = [name for name, _ in self.fields]
        starts = [0]
        for _, size in self.fields:
            starts.append(starts[-1] + size)
        self.size = starts[-1]
        self.at = collections.namedtuple(f"{kind}At", names)(*starts[:-1])
        self.columns = collections.namedtuple(f"{kind}Columns", names)(
            *(slice(start, stop) for start, stop in zip(starts[:-1], starts[1:])))

    def __getitem__(self, name: str) -> slice:
        return getattr(self.columns, name)


FLOAT = Fields("Float", (
    ("step_start_time_s", 1),  # s, t^- of Eq. (3), on the float32 tick clock
    ("step_start_q", symmetry.NUM_MOTORS),  # rad, motor joints at the step's start less the turn offsets (alpha[0], Eq. 12)
    ("step_mirror_q", symmetry.NUM_MOTORS),  # rad, the posture whose role swap ends the step (alpha[5])
    ("velocity_sum", _PAIR),  # m/s, heading-frame (vx, vy) summed over this step's ticks
    ("error_sum", _PAIR),  # m/s, (v - command) summed likewise
    ("num_samples", 1),  # ticks summed in this step
    ("avg_velocity", _PAIR),  # m/s, mean (vx, vy) over the last completed step
    ("avg_error", _PAIR),  # m/s, mean (v - command) over the last completed step
    ("avg_velocity_prev", _PAIR),  # m/s, the step before's
    ("mid_velocity", _PAIR),  # m/s, v[k] of Eqs. (4, 5)
    ("mid_velocity_prev", _PAIR),  # m/s, v[k-1]
    ("foot_offset", _PAIR),  # rad, [swing hip pitch, swing hip roll], Eqs. (4, 5)
    ("heading_d", 1),  # rad, the commanded heading (the yaw rate's integral, unwrapped), float32 as the JAX tick's
    ("turn_delta", 1),  # rad, this step's turn, fixed at the swap
    ("total", 1),  # the rollout's summed reward
    ("terms", len(RewardConfig.TERMS + RewardConfig.STEP_TERMS)),  # its summed terms, core.TASK_TERMS order
))
INT = Fields("Int", (
    ("stance", 1),  # symmetry.LEFT or symmetry.RIGHT
    ("step_count", 1),  # leg swaps so far
    ("mid_captured", 1),  # 0/1: v[k] taken in this step
    ("alive", 1),  # 0/1: not fallen, not diverged
    ("num_ticks", 1),  # ticks survived
    ("diverged", 1),  # 0/1: the physics went non-finite or reset itself
))
SCRATCH = Fields("Scratch", (
    # observation.robot_state: the robot as task/observation.py reads it.
    ("joint_q", 2 * len(symmetry.LEG_JOINTS)), ("joint_dq", 2 * len(symmetry.LEG_JOINTS)),
    ("foot_pos", 2 * _XYZ), ("com_pos", _XYZ),  # m, world frame: left then right foot (x, y, z); (x, y, z)
    # frames and the command.
    ("rpy", _XYZ), ("rates", _XYZ), ("velocity", _PAIR), ("command", _XYZ),  # command: vx, vy m/s, yaw rate rad/s
    # controller: motor joints, the step's Bezier coefficients, the policy, the targets.
    ("q", symmetry.NUM_MOTORS), ("dq", symmetry.NUM_MOTORS),
    ("start_q", symmetry.NUM_MOTORS),  # a new step's start posture: q less the turn offsets at tau = 0
    ("start_role", symmetry.NUM_ROLE), ("mirror_role", symmetry.NUM_ROLE), ("end_role", symmetry.NUM_ROLE),
    ("alpha", symmetry.NUM_ROLE * bezier.NUM_COEFFS),  # (8, 6) row-major: role r's coefficient k at 6 r + k
    ("noise", policy.NUM_INPUTS),  # the raw inputs' observation noise (`kernel.noise`), zeros without
    ("inputs", policy.NUM_INPUTS), ("outputs", params.NUM_OUTPUTS),
    ("tau_powers", bezier.NUM_COEFFS), ("rest_powers", bezier.NUM_COEFFS),  # tau**k, (1 - tau)**k
    ("role_q", symmetry.NUM_ROLE), ("role_dq", symmetry.NUM_ROLE),
    ("q_des", symmetry.NUM_MOTORS), ("dq_des", symmetry.NUM_MOTORS), ("kp", symmetry.NUM_MOTORS),
    ("kd", symmetry.NUM_MOTORS), ("tau_ff", symmetry.NUM_MOTORS),  # hzd.types.PDTargets
    # core: the PD torque, the push, the reward terms.
    ("torque", symmetry.NUM_MOTORS), ("force", _XYZ),
    ("terms", len(RewardConfig.TERMS + RewardConfig.STEP_TERMS)),
))
# One robot's `hzd_mjx.types.RobotState` as a row (the export's input; `observation.robot_of_row`).
ROBOT = Fields("Robot", (
    ("pelvis_pos", _XYZ), ("pelvis_quat", 4), ("pelvis_linvel", _XYZ), ("pelvis_angvel", _XYZ),
    ("joint_q", 2 * len(symmetry.LEG_JOINTS)), ("joint_dq", 2 * len(symmetry.LEG_JOINTS)),
    ("foot_pos", 2 * _XYZ), ("com_pos", _XYZ),  # (2, 3) and (3,) of RobotState, flattened
))
# A recording's per-tick row (`backends.native_loops.Recording.ticks`).
RECORD = Fields("Record", (
    ("alive", 1),  # 0/1
    ("stance", 1),  # symmetry.LEFT or RIGHT, after the tick's swap
    ("step_start_time_s", 1),  # s, float32 clock
    ("force", _XYZ),  # N, the pelvis push applied
    ("command", _XYZ),  # (vx, vy) m/s, yaw rate rad/s
))

F, F_COLUMNS = FLOAT.at, FLOAT.columns
I = INT.at  # noqa: E741 (the int row's table, beside F)
W = SCRATCH.columns
ROBOT_COLUMNS = ROBOT.columns
R, R_COLUMNS = RECORD.at, RECORD.columns
