"""Scores of one run: survival, per-step velocity tracking, limit cycles and left/right symmetry.

Steps are delimited by changes of `Trajectory.stance`; the partial steps at either end of a run are
left out, and so is everything from a fall on.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from hzd_mjx.evaluate.schema import Symmetry, TrackingError
from hzd_mjx.evaluate.trajectory import Trajectory
from hzd_mjx.kernel import frames
from hzd_mjx.robot import names

# Joints drawn in the paper's Fig. 10.
LIMIT_CYCLE_JOINTS = ("hip-roll", "hip-pitch", "knee")
# Agility's left and right hip roll and yaw axes point the same way (joint ranges -15..22.5 deg on
# the left, -22.5..15 on the right), so a mirrored motion flips their sign; pitch and knee keep it.
MIRROR_SIGN = {"hip-roll": -1.0, "hip-yaw": -1.0, "hip-pitch": 1.0, "knee": 1.0}


def survived_s(traj: Trajectory, duration_s: float) -> float:
    """Time of the fall, or `duration_s` if the robot never fell."""
    fell = np.asarray(traj.fell, bool)
    return float(traj.t[np.argmax(fell)]) if fell.any() else float(duration_s)


def _before_fall(traj: Trajectory) -> Trajectory:
    fell = np.asarray(traj.fell, bool)
    return traj.until(float(traj.t[np.argmax(fell)])) if fell.any() else traj


def heading_velocity(traj: Trajectory) -> np.ndarray:
    """(T, 2) pelvis velocity in the heading frame (world xy rotated by -yaw), m/s."""
    yaw = np.ascontiguousarray(traj.rpy[:, 2], np.float64)
    out = np.empty((yaw.shape[0], 2))
    frames.heading_velocities(np.ascontiguousarray(traj.pelvis_vel, np.float64), yaw, out)
    return out


def step_bounds(traj: Trajectory) -> np.ndarray:
    """(K + 1,) sample indices where stance changes; step k spans [b[k], b[k + 1])."""
    return np.flatnonzero(np.diff(np.asarray(traj.stance)) != 0) + 1


@dataclasses.dataclass(frozen=True)
class StepVelocity:
    """Per-step averages of one run, K complete steps."""

    t_start: np.ndarray  # (K,) s
    t_end: np.ndarray  # (K,) s
    v: np.ndarray  # (K, 2) mean heading-frame vx, vy over the step, m/s
    cmd: np.ndarray  # (K, 3) mean command over the step: vx, vy m/s, yaw rate rad/s
    yaw_rate: np.ndarray  # (K,) mean yaw rate over the step: its unwrapped yaw change / its duration, rad/s
    stance: np.ndarray  # (K,) symmetry.LEFT (0) or symmetry.RIGHT (1)

    @property
    def t_mid(self) -> np.ndarray:
        return 0.5 * (self.t_start + self.t_end)


def per_step_velocity(traj: Trajectory) -> StepVelocity:
    """The pelvis velocity averaged over each complete walking step, as the paper does (Sec. III-C)."""
    traj = _before_fall(traj)
    bounds = step_bounds(traj)
    velocity = heading_velocity(traj)
    yaw = np.unwrap(np.asarray(traj.rpy[:, 2], float))
    rows = [(traj.t[a], traj.t[b], velocity[a:b].mean(0), traj.cmd[a:b].mean(0), traj.stance[a],
             (yaw[b] - yaw[a]) / (traj.t[b] - traj.t[a])) for a, b in zip(bounds[:-1], bounds[1:])]
    if not rows:
        return StepVelocity(np.zeros(0), np.zeros(0), np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0), np.zeros(0, int))
    t_start, t_end, v, cmd, stance, yaw_rate = zip(*rows)
    return StepVelocity(t_start=np.array(t_start), t_end=np.array(t_end), v=np.array(v), cmd=np.array(cmd),
                        yaw_rate=np.array(yaw_rate), stance=np.array(stance, int))


def tracking_error(traj: Trajectory, window_s: float, duration_s: float) -> TrackingError:
    """Mean absolute error of per-step vx, vy and yaw rate against the command, over steps whose middle lies
    in the last `window_s` seconds of the scenario (none after a fall).

    Returns {'vx_mps', 'vy_mps', 'yaw_rate_radps' (None without steps), 'num_steps', 'window_s'}.
    """
    steps = per_step_velocity(traj)
    keep = steps.t_mid >= duration_s - window_s
    error = np.abs(steps.v[keep] - steps.cmd[keep, :2])
    yaw_rate_error = np.abs(steps.yaw_rate[keep] - steps.cmd[keep, 2])
    have = bool(keep.any())
    return {
        "vx_mps": float(error[:, 0].mean()) if have else None,
        "vy_mps": float(error[:, 1].mean()) if have else None,
        "yaw_rate_radps": float(yaw_rate_error.mean()) if have else None,
        "num_steps": int(keep.sum()),
        "window_s": float(window_s),
    }


def _joint(side: str, joint: str) -> int:
    return names.JOINTS.index(f"{side}-{joint}")


def limit_cycle(traj: Trajectory, settle_s: float, joints: tuple[str, ...] = LIMIT_CYCLE_JOINTS) -> dict:
    """Joint angle and velocity after the transient (t >= settle_s, before any fall), for Fig. 10.

    Returns {joint: {'left': (q (N,), dq (N,)), 'right': (q, dq)}}.
    """
    traj = _before_fall(traj)
    keep = traj.t >= settle_s
    return {joint: {side: (traj.joint_q[keep, _joint(side, joint)], traj.joint_dq[keep, _joint(side, joint)])
                    for side in names.SIDES}
            for joint in joints}


def _resample_steps(traj: Trajectory, settle_s: float, num_points: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint q and dq of every complete step starting at or after settle_s, on a grid of the step's
    normalised time: (K, num_points, 14) each, and each step's stance (K,)."""
    bounds = step_bounds(traj)
    grid = np.linspace(0.0, 1.0, num_points, endpoint=False)
    q_steps, dq_steps, stances = [], [], []
    for a, b in zip(bounds[:-1], bounds[1:]):
        if traj.t[a] < settle_s:
            continue
        s = (traj.t[a:b] - traj.t[a]) / (traj.t[b] - traj.t[a])
        q_steps.append(np.stack([np.interp(grid, s, traj.joint_q[a:b, j]) for j in range(len(names.JOINTS))], -1))
        dq_steps.append(np.stack([np.interp(grid, s, traj.joint_dq[a:b, j]) for j in range(len(names.JOINTS))], -1))
        stances.append(traj.stance[a])
    shape = (len(q_steps), num_points, len(names.JOINTS))
    return np.reshape(q_steps, shape), np.reshape(dq_steps, shape), np.array(stances, int)


def symmetry(traj: Trajectory, settle_s: float, joints: tuple[str, ...] = LIMIT_CYCLE_JOINTS,
             num_points: int = 50) -> Symmetry:
    """Left/right symmetry of the gait after settle_s: 0 for a perfectly mirrored gait.

    Each complete step is resampled on its normalised time (num_points). For every pair of
    consecutive steps (k, k+1) and each leg, the leg's orbit in step k is compared with the other
    leg's orbit in step k+1, mirrored (hip roll and yaw sign-flipped), i.e. the right orbit shifted
    by one step. Per joint:
        score = sqrt((mean(q_err^2) / var(q) + mean(dq_err^2) / var(dq)) / 2)
    with var over all compared samples of both legs: the RMS difference in units of the orbit's own
    spread (about 1.4 for two unrelated orbits of the same size).

    Returns {'per_joint': {joint: score}, 'mean': mean score, 'num_step_pairs'}; scores are None
    with fewer than two steps.
    """
    traj = _before_fall(traj)
    q, dq, _ = _resample_steps(traj, settle_s, num_points)
    pairs = len(q) - 1
    per_joint: dict[str, float | None] = {}
    for joint in joints:
        if pairs < 1:
            per_joint[joint] = None
            continue
        sign = MIRROR_SIGN[joint]
        terms = []
        for values in (q, dq):
            first, second = [], []
            for leg, other in (("left", "right"), ("right", "left")):
                first.append(values[:-1, :, _joint(leg, joint)])
                second.append(sign * values[1:, :, _joint(other, joint)])
            first, second = np.concatenate(first), np.concatenate(second)
            spread = np.var(np.concatenate([first, second]))
            terms.append(np.mean((first - second) ** 2) / spread if spread > 0 else 0.0)
        per_joint[joint] = float(np.sqrt(np.mean(terms)))
    scores = [v for v in per_joint.values() if v is not None]
    return {"per_joint": per_joint, "mean": float(np.mean(scores)) if scores else None, "num_step_pairs": max(pairs, 0)}
