"""report.json's entries as types: each key keeps the name it has where it is computed.

Every entry is a TypedDict: the JSON written is the dict itself (`report.build_report` only makes it
JSON-safe), so a field named here is the key a reader finds in the file. Optional fields are NotRequired.
"""

from typing import NotRequired, TypedDict


class TrackingError(TypedDict):
    """`metrics.tracking_error`: mean |per-step velocity - command| over the scenario's tracking window."""

    vx_mps: float | None  # None without a complete step in the window
    vy_mps: float | None
    yaw_rate_radps: float | None  # each step's unwrapped yaw change / its duration against the commanded yaw rate
    num_steps: int
    window_s: float


class Symmetry(TypedDict):
    """`metrics.symmetry`: the left/right difference of the limit cycles, per joint and its mean."""

    per_joint: dict[str, float | None]
    mean: float | None
    num_step_pairs: int


class LimitCycle(TypedDict):
    """Where the limit cycles (Fig. 10) were taken."""

    scenario: str
    settle_s: float
    num_samples: int
    figure: NotRequired[str]  # limit_cycles.png


class ScenarioEntry(TypedDict):
    """One scenario's run (`suite.summarize`, `suite.score_scenario`): report["scenarios"][name]."""

    duration_s: float
    fell: bool
    survived_s: float
    tracking_error: TrackingError
    num_steps: int
    csv: NotRequired[str]  # with an output directory
    figure: NotRequired[str]
    video: NotRequired[str | None]  # with --video
    video_error: NotRequired[str]
    limit_cycle: NotRequired[LimitCycle]  # on the limit-cycle scenario
    symmetry: NotRequired[Symmetry]


class PushSearchEntry(TypedDict):
    """One direction's push search (`push_search.PushSearchResult.to_json`): report["push_search"][direction]."""

    max_force_N: float | None
    status: str  # 'found', 'low_fails' or 'high_survives'
    bracket_N: list[float | None]  # largest known survivable, smallest known fatal (None: none)
    num_calls: int
    history: list[list]  # [force_N, survived] per probe


class GaitFloquet(TypedDict):
    """The full-state stride map at one speed (`stability.gait_floquet`)."""

    speed: float
    eps: NotRequired[float]
    dimension: NotRequired[list[int]]  # [kq, kv, km]
    num_contacts: NotRequired[int]
    settle_strides: NotRequired[int]
    residual: NotRequired[float]  # |P(z*) - z*|, infinity norm
    residual_history: NotRequired[list[float]]
    residual_tol: NotRequired[float]
    converged: NotRequired[bool]
    refused: NotRequired[str]  # without a converged fixed point
    error: NotRequired[str]  # the gait fell
    multipliers: NotRequired[list[list[float]]]  # [[re, im], ...] by decreasing magnitude
    max_abs: NotRequired[float]
    stable: NotRequired[bool]
    step_check: NotRequired[dict]
    step_converged: NotRequired[bool]
    step_tol: NotRequired[float]
    constant_memory: NotRequired[list[str]]
    dominant_mode: NotRequired[list[dict]]


class StrideMapCheck(TypedDict):
    """The stride map fitted to small pushes at one speed (`stability.stride_map_check`)."""

    multipliers: NotRequired[list[list[float]]]
    max_abs: NotRequired[float]
    rank: NotRequired[int]
    num_pairs: NotRequired[int]
    fit_residual: NotRequired[float]
    measured_decay_per_stride: NotRequired[float | None]
    num_fell: NotRequired[int]
    error: NotRequired[str]


class FloquetEntry(TypedDict):
    """The Floquet analysis (`stability.analyze`): report["floquet"]. max_abs, stable, multipliers and
    residual are those of the `speed` entry of `speeds`."""

    method: str  # 'full_state'
    speed: float
    eps: float
    speeds: dict[str, GaitFloquet]  # by f"{speed:g}"
    max_abs: float | None
    stable: bool | None
    multipliers: list[list[float]] | None
    residual: float | None
    data_driven: dict[str, StrideMapCheck]
    figure: NotRequired[str]  # floquet.png


class RandomizedRun(TypedDict):
    values: dict[str, float]  # the drawn values of the model and the run
    fell: bool
    survived_s: float
    tracking_error: TrackingError


class RandomizedEntry(TypedDict):
    """One scenario on randomized models (`robustness.summarize_randomized`): report["randomized"][name]."""

    num_models: int
    seed: int
    ranges: dict
    survival_rate: float
    tracking_error_percentiles: dict
    runs: list[RandomizedRun]
    figure: NotRequired[str]


class ErrorEntry(TypedDict):
    """A task that failed: its one-line error in place of its entry."""

    error: str


class Report(TypedDict):
    """report.json (`report.build_report`), after the header's entries (checkpoint, metadata, eval, analyses,
    skipped, video_problem: those `cli` writes) and before `run` (how the suite ran)."""

    scenarios: dict[str, ScenarioEntry | ErrorEntry]
    max_push_N: dict[str, float | None] | None
    push_search: dict[str, PushSearchEntry | ErrorEntry] | None
    floquet: FloquetEntry | ErrorEntry | None
    floquet_max_abs: float | None  # floquet["max_abs"]
    floquet_multipliers: list[list[float]] | None  # floquet["multipliers"]
    limit_cycle: LimitCycle | None
    symmetry: Symmetry | None
    randomized: dict[str, RandomizedEntry | ErrorEntry] | None
    errors: dict[str, str]
    pending: list[str]
