"""One simulated run of a scenario, as numpy arrays, and its CSV form."""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

from hzd_mjx.robot import names

CSV_COLUMNS = ("t", "cmd_vx", "cmd_vy", "cmd_yaw_rate", "cmd_heading", "x", "y", "z", "vx", "vy", "roll", "pitch", "yaw",
               "fx", "fy", "fz", "fell")
MIN_CSV_RATE_HZ = 100.0


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """A run sampled at the control rate (1 kHz) or a record rate; T samples, world frame.

    Joint arrays follow `robot.names.JOINTS`. `fell` is true from the fall on (a run that falls may
    end there). `stance` is the stance side, `hzd.symmetry.LEFT` (0) or `RIGHT` (1); `phase` is tau in [0, 1).
    """

    t: np.ndarray  # (T,) s
    cmd: np.ndarray  # (T, 3) commanded vx, vy, m/s (heading frame), yaw rate, rad/s
    pelvis_pos: np.ndarray  # (T, 3) m
    pelvis_vel: np.ndarray  # (T, 3) m/s
    rpy: np.ndarray  # (T, 3) roll, pitch, yaw, rad
    force: np.ndarray  # (T, 3) applied pelvis force, N
    fell: np.ndarray  # (T,) bool
    joint_q: np.ndarray  # (T, 14) rad
    joint_dq: np.ndarray  # (T, 14) rad/s
    stance: np.ndarray  # (T,) int
    phase: np.ndarray  # (T,)
    qpos: np.ndarray | None = None  # (T, nq), for video

    def __post_init__(self) -> None:
        count = len(self.t)
        shapes = {"t": (), "cmd": (3,), "pelvis_pos": (3,), "pelvis_vel": (3,), "rpy": (3,), "force": (3,), "fell": (),
                  "joint_q": (len(names.JOINTS),), "joint_dq": (len(names.JOINTS),), "stance": (), "phase": ()}
        for field, tail in shapes.items():
            shape = np.shape(getattr(self, field))
            if shape != (count, *tail):
                raise ValueError(f"Trajectory.{field}: expected shape {(count, *tail)}, got {shape}")
        if self.qpos is not None and (np.ndim(self.qpos) != 2 or len(self.qpos) != count):
            raise ValueError(f"Trajectory.qpos: expected shape ({count}, nq), got {np.shape(self.qpos)}")
        if count > 1 and not np.all(np.diff(self.t) > 0):
            raise ValueError("Trajectory.t: times must increase strictly")

    def __len__(self) -> int:
        return len(self.t)

    @property
    def dt(self) -> float:
        """Sample period, s (the median spacing)."""
        return float(np.median(np.diff(self.t))) if len(self.t) > 1 else 0.0

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.dt if self.dt > 0 else float("inf")

    def every(self, stride: int) -> Trajectory:
        """Every `stride`-th sample (the first kept), e.g. to record at a lower rate."""
        if stride < 1:
            raise ValueError(f"Trajectory.every: stride must be >= 1, got {stride}")
        return Trajectory(**{f.name: None if getattr(self, f.name) is None else getattr(self, f.name)[::stride]
                             for f in dataclasses.fields(self)})

    def until(self, t_end: float) -> Trajectory:
        """The samples with t < t_end."""
        keep = self.t < t_end
        return Trajectory(**{f.name: None if getattr(self, f.name) is None else getattr(self, f.name)[keep]
                             for f in dataclasses.fields(self)})


def commanded_heading(traj: Trajectory) -> np.ndarray:
    """(T,) rad: the commanded yaw rate integrated from the run's start (each sample's rate held until the next
    sample; the heading an episode that starts facing world +x is commanded to have)."""
    if len(traj) == 0:
        return np.zeros(0)
    held = traj.cmd[:-1, 2] * np.diff(traj.t)
    return np.concatenate([[traj.cmd[0, 2] * traj.t[0]], traj.cmd[0, 2] * traj.t[0] + np.cumsum(held)])


def csv_rows(traj: Trajectory, rate_hz: float = 200.0) -> np.ndarray:
    """The CSV table, (rows, 17) in CSV_COLUMNS order, at >= rate_hz (an integer stride of traj).

    The last sample is always kept, so a run that ends in a fall shows `fell` = 1 in its last row.
    """
    if rate_hz < MIN_CSV_RATE_HZ:
        raise ValueError(f"csv rate must be >= {MIN_CSV_RATE_HZ:g} Hz, got {rate_hz:g}")
    if len(traj) > 1 and traj.rate_hz < MIN_CSV_RATE_HZ * (1 - 1e-6):
        raise ValueError(f"csv: the trajectory is sampled at {traj.rate_hz:g} Hz; the CSV needs >= {MIN_CSV_RATE_HZ:g} Hz")
    stride = max(1, int(np.floor(traj.rate_hz / rate_hz + 1e-9))) if len(traj) > 1 else 1
    rows = np.arange(0, len(traj), stride)
    if len(traj) and rows[-1] != len(traj) - 1:
        rows = np.append(rows, len(traj) - 1)
    columns = [traj.t[rows], traj.cmd[rows], commanded_heading(traj)[rows], traj.pelvis_pos[rows],
               traj.pelvis_vel[rows, :2], traj.rpy[rows],
               traj.force[rows], traj.fell[rows].astype(float)]
    return np.column_stack(columns)


def write_csv(traj: Trajectory, path: str | pathlib.Path, rate_hz: float = 200.0) -> pathlib.Path:
    """Writes `CSV_COLUMNS`: t, cmd_vx, cmd_vy, cmd_yaw_rate, cmd_heading, x, y, z, vx, vy, roll, pitch, yaw, fx, fy,
    fz, fell (SI units; fell 0/1)."""
    rows = csv_rows(traj, rate_hz)
    path = pathlib.Path(path)
    formats = ["%.4f"] + ["%.6g"] * (len(CSV_COLUMNS) - 2) + ["%d"]
    np.savetxt(path, rows, delimiter=",", header=",".join(CSV_COLUMNS), comments="", fmt=formats)
    return path


def read_csv(path: str | pathlib.Path) -> dict[str, np.ndarray]:
    """Column name -> values, for checks and notebooks."""
    path = pathlib.Path(path)
    header = path.read_text().split("\n", 1)[0].strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {name: data[:, i] for i, name in enumerate(header)}
