"""The sections of `Config`: one frozen dataclass per top-level YAML key (env, reward, controller, policy, es,
train) and the stages of `train.stages` (`StageConfig`, `StageUntil`), each with its defaults and its checks.

Each section's `check(prefix)` validates its own values and raises `ConfigError` with a one-line message naming
the key (`prefix.field`). The checks across sections, the stages' resolved configs and the loading are
`hzd_mjx.config`'s, which re-exports every public name of this module.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from typing import Any

Range = tuple[float, float]


class ConfigError(ValueError):
    """A configuration key or value is wrong; the message names the key."""


def require(condition: bool, key: str, message: str) -> None:
    if not condition:
        raise ConfigError(f"config: {key}: {message}")


def _check_range(value: Range, key: str) -> None:
    require(len(value) == 2 and value[0] <= value[1], key, f"expected [low, high] with low <= high, got {list(value)}")


MAX_LATENCY_TICKS = 2  # env.randomize.latency_s is at most this many control ticks (`task.latency`)


@dataclasses.dataclass(frozen=True)
class RandomizeConfig:
    """Domain randomization (`env.randomize`), drawn once per episode: each field but num_models is a (low, high)
    range sampled uniformly, and low == high fixes the value (the defaults change nothing).

    The model's quantities (mass_scale, payload_kg, friction, damping_scale, strength_scale): the native backend
    (numba tick) draws `num_models` models from these ranges when it is built (`robot.randomize.make_pool`) and
    gives each episode one of them, chosen by the episode's key (`task.episode.model_slot`); the MJX backend
    draws the same pool and steps it as batched model fields (`backends.mjx.ModelPool`).
    The episode's own quantities, drawn from its key (`task.episode.sample_episode`), on both
    backends: latency_s, the control latency (`task.latency`: the servo controls of a tick reach the actuators
    latency_s later, in whole physics steps, at most `MAX_LATENCY_TICKS` control ticks; native: the numba tick's
    compiled rollouts only), and obs_noise_scale, Gaussian-like noise on the policy's 12 inputs, each tick, of
    standard deviation obs_noise_scale times `hzd.policy.INPUT_NOISE_STD` (`task.noise`). Both members of an
    antithetic pair get the same model, latency and noise.
    """

    mass_scale: Range = (1.0, 1.0)  # every link's mass and inertia times this
    payload_kg: Range = (0.0, 0.0)  # extra mass on the pelvis, kg, at its COM
    friction: Range | None = None  # the foot-floor sliding friction coefficient; None: the model's own
    damping_scale: Range = (1.0, 1.0)  # every joint's passive damping times this
    strength_scale: Range = (1.0, 1.0)  # the PD servos' torque and its limit times this
    latency_s: Range = (0.0, 0.0)  # control latency, s, rounded to whole physics steps
    obs_noise_scale: Range = (0.0, 0.0)  # observation noise, times hzd.policy.INPUT_NOISE_STD (1: Cassie's sensors)
    num_models: int = 16  # size of the native backend's pool of randomized models

    SCALES: typing.ClassVar[tuple[str, ...]] = ("mass_scale", "damping_scale", "strength_scale")

    def check(self, prefix: str = "env.randomize") -> None:
        for name in (*self.SCALES, "payload_kg", "latency_s", "obs_noise_scale"):
            _check_range(getattr(self, name), f"{prefix}.{name}")
        for name in self.SCALES:
            require(getattr(self, name)[0] > 0, f"{prefix}.{name}", f"scales must be > 0, got low {getattr(self, name)[0]}")
        require(self.payload_kg[0] >= 0, f"{prefix}.payload_kg", f"must be >= 0 kg, got low {self.payload_kg[0]}")
        require(self.latency_s[0] >= 0, f"{prefix}.latency_s", f"must be >= 0 s, got low {self.latency_s[0]}")
        require(self.obs_noise_scale[0] >= 0, f"{prefix}.obs_noise_scale", f"must be >= 0, got low {self.obs_noise_scale[0]}")
        if self.friction is not None:
            _check_range(self.friction, f"{prefix}.friction")
            require(self.friction[0] > 0, f"{prefix}.friction", f"must be > 0 (or null: the model's own), got low {self.friction[0]}")
        require(self.num_models >= 1, f"{prefix}.num_models", f"must be >= 1, got {self.num_models}")

    @property
    def models_enabled(self) -> bool:
        """Whether a model quantity is randomized (a range of width > 0, or a value other than the model's own)."""
        fixed = {"mass_scale": 1.0, "payload_kg": 0.0, "damping_scale": 1.0, "strength_scale": 1.0}
        return self.friction is not None or any(getattr(self, name) != (value, value) for name, value in fixed.items())

    @property
    def latency_enabled(self) -> bool:
        """Whether an episode can have control latency."""
        return self.latency_s[1] > 0

    @property
    def noise_enabled(self) -> bool:
        """Whether an episode can have observation noise."""
        return self.obs_noise_scale[1] > 0

    @property
    def enabled(self) -> bool:
        """Whether anything is randomized."""
        return self.models_enabled or self.latency_enabled or self.noise_enabled


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """The walking task (paper Section III-E) and the physics it runs on."""

    model_variant: str = "feet"  # collision model for training: 'feet' (foot blades only) or 'full'
    physics_dt_s: float = 0.0005  # paper: 2 kHz physics and PD
    control_dt_s: float = 0.001  # policy / controller tick; paper: 1 kHz
    episode_steps: int = 10000  # physics steps per episode; paper: 10000
    solver_iterations: int = 4  # Newton iterations (MJX cost grows with them)
    ls_iterations: int = 8  # line-search iterations
    # Commands (heading frame), sampled uniformly; paper: vx in [-0.5, 1.0], vy in [-0.3, 0.3].
    command_vx_range: Range = (-0.5, 1.0)
    command_vy_range: Range = (-0.3, 0.3)
    command_yaw_rate_range: Range = (0.0, 0.0)  # rad/s, + counter-clockwise from above; own random stream; 0: no turning
    command_resample_s: float = 0.0  # > 0: draw a new command every this many seconds
    # Each change after the first command comes up to this much earlier or later (uniform, s): the changes
    # then fall at every phase of the gait's step clock, not on a grid locked to it. < command_resample_s / 2.
    command_time_jitter_s: float = 0.0
    # Each component of a drawn command is 0 with command_zero_probability, at one end of its range (either,
    # equally likely) with command_edge_probability, else uniform: straight walking, pure side steps, standing,
    # the range's limits and full reversals between them, which uniform draws almost never give.
    command_zero_probability: float = 0.0
    command_edge_probability: float = 0.0
    # Reset near the standing pose.
    init_joint_noise_rad: float = 0.02
    init_height_noise_m: float = 0.01
    # Random pushes on the pelvis during training (none by default: the paper trains without).
    push_probability: float = 0.0
    push_force_range_N: Range = (0.0, 50.0)
    push_duration_s: float = 0.1
    push_time_range_s: Range = (1.0, 3.0)
    # Early termination, Eq. (15).
    max_abs_angle_rad: float = 0.5
    pelvis_height_range_m: Range = (0.75, 1.1)
    min_foot_distance_m: float = 0.05
    # Domain randomization of the physics, per episode (`RandomizeConfig`; off by default).
    randomize: RandomizeConfig = RandomizeConfig()

    def check(self, prefix: str = "env") -> None:
        require(self.model_variant in ("feet", "full"), f"{prefix}.model_variant", f"expected 'feet' or 'full', got {self.model_variant!r}")
        require(self.physics_dt_s > 0, f"{prefix}.physics_dt_s", "must be > 0")
        require(self.control_dt_s >= self.physics_dt_s, f"{prefix}.control_dt_s",
               f"must be >= {prefix}.physics_dt_s ({self.physics_dt_s:g})")
        ratio = self.control_dt_s / self.physics_dt_s
        require(math.isfinite(ratio) and abs(ratio - round(ratio)) < 1e-6, f"{prefix}.control_dt_s",
               f"must be a whole multiple of {prefix}.physics_dt_s ({self.physics_dt_s:g})")
        require(self.episode_steps > 0, f"{prefix}.episode_steps", "must be > 0")
        require(self.episode_steps % self.substeps == 0, f"{prefix}.episode_steps",
               f"must be a multiple of the {self.substeps} physics steps per control tick ({prefix}.control_dt_s / {prefix}.physics_dt_s)")
        require(self.solver_iterations >= 1, f"{prefix}.solver_iterations", "must be >= 1")
        require(self.ls_iterations >= 1, f"{prefix}.ls_iterations", "must be >= 1")
        for name in ("command_vx_range", "command_vy_range", "command_yaw_rate_range", "push_force_range_N", "push_time_range_s",
                     "pelvis_height_range_m"):
            _check_range(getattr(self, name), f"{prefix}.{name}")
        require(self.command_resample_s >= 0, f"{prefix}.command_resample_s", "must be >= 0")
        jitter = self.command_time_jitter_s
        require(jitter == 0 or 0 < jitter < self.command_resample_s / 2, f"{prefix}.command_time_jitter_s",
               f"must be >= 0 and below half of {prefix}.command_resample_s ({self.command_resample_s:g} s), "
               f"got {jitter!r}")
        for name in ("command_zero_probability", "command_edge_probability"):
            require(0.0 <= getattr(self, name) <= 1.0, f"{prefix}.{name}", f"must be in [0, 1], got {getattr(self, name)!r}")
        require(self.command_zero_probability + self.command_edge_probability <= 1.0, f"{prefix}.command_edge_probability",
               f"with {prefix}.command_zero_probability must sum to at most 1, got "
               f"{self.command_zero_probability:g} + {self.command_edge_probability:g}")
        require(0.0 <= self.push_probability <= 1.0, f"{prefix}.push_probability", "must be in [0, 1]")
        require(self.push_duration_s >= 0, f"{prefix}.push_duration_s", "must be >= 0")
        require(self.init_joint_noise_rad >= 0, f"{prefix}.init_joint_noise_rad", "must be >= 0")
        require(self.init_height_noise_m >= 0, f"{prefix}.init_height_noise_m", "must be >= 0")
        require(0 < self.max_abs_angle_rad <= math.pi, f"{prefix}.max_abs_angle_rad", f"must be in (0, pi], got {self.max_abs_angle_rad!r}")
        require(self.min_foot_distance_m >= 0, f"{prefix}.min_foot_distance_m", f"must be >= 0, got {self.min_foot_distance_m!r}")
        self.randomize.check(f"{prefix}.randomize")
        latency_limit = MAX_LATENCY_TICKS * self.control_dt_s
        require(self.randomize.latency_s[1] <= latency_limit * (1 + 1e-9), f"{prefix}.randomize.latency_s",
               f"must be at most {MAX_LATENCY_TICKS} control ticks ({latency_limit:g} s), got high {self.randomize.latency_s[1]}")

    @property
    def substeps(self) -> int:
        """Physics steps per control tick."""
        return int(round(self.control_dt_s / self.physics_dt_s))

    @property
    def num_ticks(self) -> int:
        """Control ticks per episode."""
        return self.episode_steps // self.substeps


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """Eqs. (13, 14): r = w^T r with 8 named terms. Each term lies in [0, 1] (exp(-scale * error^2))."""

    # Weights, one per term, in the paper's order.
    vx: float = 0.2
    vy: float = 0.15
    height: float = 0.1
    torque: float = 0.1
    com: float = 0.1
    orientation: float = 0.15
    angvel: float = 0.1
    foot_distance: float = 0.1
    # Error scales (1 / characteristic error^2) and targets.
    vx_scale: float = 10.0  # 1/(m/s)^2
    vy_scale: float = 10.0  # 1/(m/s)^2
    height_scale: float = 100.0  # 1/m^2
    height_target_m: float = 0.95  # the pelvis height the height term rewards
    torque_scale: float = 1e-4  # 1/(N m)^2, on the mean squared joint torque
    com_scale: float = 100.0  # 1/m^2, on the COM's horizontal distance from the feet's midpoint
    orientation_scale: float = 20.0  # 1/rad^2, on roll^2 + pitch^2 + yaw^2
    angvel_scale: float = 1.0  # 1/(rad/s)^2
    foot_distance_target_m: float = 0.27  # the lateral distance between the feet the foot_distance term rewards
    foot_distance_scale: float = 100.0  # 1/m^2
    alive_bonus: float = 0.0  # added every tick while not fallen
    # Beyond the paper (0 = off): per-step tracking, on the mean velocity error (actual - command) over the
    # controller's last completed step (`ControllerState.avg_error`, the quantity the evaluation scores),
    # exp(-step_velocity_scale * error^2) per component, held between swaps. HZD task only (`task.core`).
    step_vx: float = 0.0
    step_vy: float = 0.0
    step_velocity_scale: float = 10.0  # 1/(m/s)^2

    TERMS: typing.ClassVar[tuple[str, ...]] = ("vx", "vy", "height", "torque", "com", "orientation", "angvel", "foot_distance")
    STEP_TERMS: typing.ClassVar[tuple[str, ...]] = ("step_vx", "step_vy")

    def check(self, prefix: str = "reward") -> None:
        for field in dataclasses.fields(self):
            if (field.name.endswith("_scale") or field.name in self.TERMS + self.STEP_TERMS
                    or field.name == "alive_bonus"):
                require(getattr(self, field.name) >= 0, f"{prefix}.{field.name}", "must be >= 0")

    def weights(self) -> dict[str, float]:
        return {name: getattr(self, name) for name in self.TERMS}


STEP_END_POSTURES = ("measured", "nominal")
LATERAL_DERIVATIVES = ("mid_step", "step_means")


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """The HZD-inspired controller (Sections II-B, III) and the bounds of the policy's 45 outputs.

    Per-joint tuples follow the leg's motor joints (hip roll, hip yaw, hip pitch, knee, foot), shared by
    both legs. Bezier bounds follow the 8 roles (stance hip roll, yaw, pitch, knee, then swing hip roll,
    yaw, pitch, knee) in *role coordinates*: joint angles as if the right leg were the stance leg, so
    they must lie inside the right leg's range for stance roles and the left leg's for swing roles.
    """

    step_time_s: float = 0.35  # t_step in Eq. (3)
    touchdown_swap: bool = False  # swap legs at swing-foot touchdown (after tau > 0.5) instead of tau = 1
    touchdown_height_m: float = 0.02  # swing foot-blade point below this height = touchdown
    # What alpha[5] (impact invariance) mirrors: "measured", the posture measured at the step's start
    # (= alpha[0]); "nominal", the previous step's desired end posture (its alpha[5] plus the foot-placement
    # offsets), so that tracking errors at touchdown do not carry into the next steps' end postures.
    step_end_posture: str = "measured"
    # What the derivative term of Eq. (5) differences: "mid_step", v_y[k] - v_y[k-1] (mid-step means, as Eq. 4);
    # "step_means", the mean lateral velocities of the last two completed steps, which regulates the step
    # width until the per-step means stop alternating (hzd/controller.py explains).
    lateral_derivative: str = "mid_step"
    # With step_end_posture "nominal": the fraction of the carried end posture's step width (the part of the
    # two hip rolls the mirror keeps) removed at each leg swap, a leak toward zero width; the width then
    # settles where the foot-placement offsets balance the leak instead of integrating them from step to
    # step (hzd/controller.py). 0 = no leak.
    width_leak: float = 0.0
    # ... and the fraction of its sideways lean (the part of the two hip rolls the mirror flips) removed at each
    # swap, which damps a lean that alternates from step to step. 0 = no leak.
    lean_leak: float = 0.0
    # Joint-side PD stiffness, fixed (the policy sets the damping). N m / rad.
    kp: tuple[float, ...] = (400.0, 400.0, 400.0, 400.0, 100.0)
    # Eq. (10): bounds of the free Bezier coefficients alpha[1..4], rad, role order (see above).
    # Joint ranges (deg): right hip roll -22.5..15, left -15..22.5; yaw -22.5..22.5; hip pitch
    # -50..80; knee -164..-37.
    alpha_bounds_rad: tuple[Range, ...] = (
        (-0.15, 0.15),  # stance hip roll
        (-0.15, 0.15),  # stance hip yaw
        (0.1, 1.0),  # stance hip pitch
        (-1.6, -0.8),  # stance knee
        (-0.15, 0.25),  # swing hip roll
        (-0.15, 0.15),  # swing hip yaw
        (0.2, 1.2),  # swing hip pitch
        (-2.2, -0.9),  # swing knee
    )
    # Bounds of the policy's PD damping Kd, per leg motor joint, N m s / rad.
    kd_bounds: tuple[Range, ...] = ((2.0, 20.0), (2.0, 20.0), (2.0, 20.0), (2.0, 20.0), (0.5, 5.0))
    # Eqs. (4, 5): K_fp = [Kpx, Kdx, Kpy, Kdy], rad per m/s; >= 0 (positive gains stabilise).
    kfp_bounds: tuple[Range, ...] = ((0.0, 0.5), (0.0, 0.3), (0.0, 0.5), (0.0, 0.3))
    # Eqs. (6, 7): K_t = [Kp_roll N m/rad, Kd_roll N m s/rad, Kp_pitch N m/rad, Kd_pitch N m s/rad].
    kt_bounds: tuple[Range, ...] = ((0.0, 300.0), (0.0, 30.0), (0.0, 300.0), (0.0, 30.0))
    # Foot-placement offsets ramp in smoothly over this fraction of the step after tau = 0.5.
    foot_placement_ramp: float = 0.2
    # Eq. (8): level swing foot when q_foot = pelvis pitch - (hip pitch + knee + shin + tarsus) + this.
    # Derived from Cassie's geometry (toe-heel line level at that sum); a test checks it with FK.
    ankle_offset_rad: float = -0.8726646259971648  # -50 deg
    # Turning (hzd/controller.py): once per step the hip yaws turn the pelvis by the commanded yaw rate times
    # step_time_s plus this fraction of the heading error expected at the step's end. >= 0; 0 = feed-forward only.
    heading_gain: float = 0.0
    turn_max_rad: float = 0.3  # the most one step may turn the pelvis (the hip-yaw offsets' swing), rad; > 0

    def check(self, prefix: str = "controller") -> None:
        require(self.step_time_s > 0, f"{prefix}.step_time_s", "must be > 0")
        require(isinstance(self.touchdown_swap, bool), f"{prefix}.touchdown_swap", f"expected true/false, got {self.touchdown_swap!r}")
        require(self.touchdown_height_m > 0, f"{prefix}.touchdown_height_m", "must be > 0")
        require(self.step_end_posture in STEP_END_POSTURES, f"{prefix}.step_end_posture",
               f"expected one of {', '.join(STEP_END_POSTURES)}, got {self.step_end_posture!r}")
        require(self.lateral_derivative in LATERAL_DERIVATIVES, f"{prefix}.lateral_derivative",
               f"expected one of {', '.join(LATERAL_DERIVATIVES)}, got {self.lateral_derivative!r}")
        for name in ("width_leak", "lean_leak"):
            value = getattr(self, name)
            require(0.0 <= value < 1.0, f"{prefix}.{name}", f"must be in [0, 1), got {value!r}")
            require(value == 0.0 or self.step_end_posture == "nominal", f"{prefix}.{name}",
                   f"acts on the carried end posture, so it needs {prefix}.step_end_posture: nominal (got {self.step_end_posture!r})")
        require(len(self.kp) == 5, f"{prefix}.kp", f"expected 5 values (hip roll, hip yaw, hip pitch, knee, foot), got {len(self.kp)}")
        require(all(k >= 0 for k in self.kp), f"{prefix}.kp", "must be >= 0")
        for name, count in (("alpha_bounds_rad", 8), ("kd_bounds", 5), ("kfp_bounds", 4), ("kt_bounds", 4)):
            bounds = getattr(self, name)
            require(len(bounds) == count, f"{prefix}.{name}", f"expected {count} [low, high] pairs, got {len(bounds)}")
            for i, bound in enumerate(bounds):
                _check_range(bound, f"{prefix}.{name}[{i}]")
        for name in ("kd_bounds", "kfp_bounds", "kt_bounds"):
            for i, bound in enumerate(getattr(self, name)):
                require(bound[0] >= 0, f"{prefix}.{name}[{i}]", f"gains must be >= 0, got low {bound[0]}")
        require(0 < self.foot_placement_ramp <= 0.5, f"{prefix}.foot_placement_ramp", "must be in (0, 0.5]")
        require(abs(self.ankle_offset_rad) < 3.2, f"{prefix}.ankle_offset_rad", "must be an angle in rad, |value| < pi")
        require(math.isfinite(self.heading_gain) and self.heading_gain >= 0, f"{prefix}.heading_gain", "must be >= 0")
        require(math.isfinite(self.turn_max_rad) and self.turn_max_rad > 0, f"{prefix}.turn_max_rad", "must be > 0")


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """The 12 -> 32x4 -> 45 network (Section III-B) and the ranges that normalise its inputs.

    Each input x becomes (x - low) / (high - low) - 0.5, clipped to [-0.5, 0.5]. Velocities are in the
    pelvis heading frame; the desired and the step-averaged velocity share a range.
    """

    hidden_sizes: tuple[int, ...] = (32, 32, 32, 32)  # ReLU hidden layers; the paper's 4 x 32 give 5069 parameters
    final_layer_scale: float = 0.01  # init: last layer's weights times this, so outputs start near 0.5
    vx_range_mps: Range = (-1.0, 1.5)  # desired and step-averaged forward velocity
    vy_range_mps: Range = (-0.5, 0.5)  # desired and step-averaged lateral velocity
    error_vx_range_mps: Range = (-1.0, 1.0)  # step-averaged velocity error (actual - desired)
    error_vy_range_mps: Range = (-0.5, 0.5)  # step-averaged lateral velocity error
    roll_range_rad: Range = (-0.5, 0.5)  # pelvis ZYX Euler angles
    pitch_range_rad: Range = (-0.5, 0.5)  # pelvis pitch
    yaw_range_rad: Range = (-0.5, 0.5)  # heading error: pelvis yaw - commanded heading, wrapped
    roll_rate_range_radps: Range = (-3.0, 3.0)  # Euler angle rates
    pitch_rate_range_radps: Range = (-3.0, 3.0)  # pitch rate
    yaw_rate_range_radps: Range = (-3.0, 3.0)  # yaw rate - commanded yaw rate
    # Beyond the paper. True: in left stance the policy sees the mirrored robot (`policy.MIRROR_SIGNS`:
    # the lateral inputs' signs flipped), as its outputs are right-stance coefficients (Eq. 11), so that
    # the controller is mirror-symmetric as a whole. False (the paper's reading): the same inputs in both.
    mirror_observation: bool = False

    INPUT_RANGES: typing.ClassVar[tuple[str, ...]] = (
        "vx_range_mps", "vy_range_mps", "error_vx_range_mps", "error_vy_range_mps", "roll_range_rad", "pitch_range_rad",
        "yaw_range_rad", "roll_rate_range_radps", "pitch_rate_range_radps", "yaw_rate_range_radps",
    )

    def check(self, prefix: str = "policy") -> None:
        require(len(self.hidden_sizes) >= 1, f"{prefix}.hidden_sizes", "needs at least one hidden layer")
        require(all(h > 0 for h in self.hidden_sizes), f"{prefix}.hidden_sizes", "must be positive")
        require(self.final_layer_scale > 0, f"{prefix}.final_layer_scale", "must be > 0")
        for name in self.INPUT_RANGES:
            value = getattr(self, name)
            _check_range(value, f"{prefix}.{name}")
            require(value[0] < value[1], f"{prefix}.{name}", f"expected low < high, got {list(value)}")


@dataclasses.dataclass(frozen=True)
class ESConfig:
    """OpenAI-ES (Salimans et al. 2017) with antithetic pairs and centred ranks."""

    population_size: int = 64  # members per generation (pairs * 2); must divide over devices/processes
    sigma: float = 0.02  # the perturbations' standard deviation, in parameter units
    sigma_decay: float = 1.0  # sigma *= decay each generation
    sigma_min: float = 0.001  # sigma_decay stops here
    learning_rate: float = 0.01  # AdamW's step size on the ES gradient estimate
    learning_rate_decay: float = 1.0  # multiplicative per generation
    learning_rate_min: float = 0.0  # learning_rate_decay stops here
    weight_decay: float = 0.005  # AdamW's decoupled weight decay
    episodes_per_member: int = 1  # episodes averaged into each member's fitness (each from its own key)
    # sigma times this on the policy's final-layer biases: they set the controller's outputs directly
    # (at the start the hidden activations are near zero), so a larger noise there explores the
    # controller's bounds without shaking every weight.
    output_bias_sigma_scale: float = 1.0

    def check(self, prefix: str = "es") -> None:
        require(self.population_size >= 2 and self.population_size % 2 == 0, f"{prefix}.population_size",
               f"must be an even number >= 2, got {self.population_size}")
        require(self.sigma > 0, f"{prefix}.sigma", f"must be > 0, got {self.sigma}")
        require(0 < self.sigma_decay <= 1, f"{prefix}.sigma_decay", "must be in (0, 1]")
        require(0 <= self.sigma_min <= self.sigma, f"{prefix}.sigma_min",
               f"must be in [0, {prefix}.sigma] = [0, {self.sigma:g}], got {self.sigma_min:g}")
        require(self.learning_rate > 0, f"{prefix}.learning_rate", f"must be > 0, got {self.learning_rate}")
        require(0 < self.learning_rate_decay <= 1, f"{prefix}.learning_rate_decay", "must be in (0, 1]")
        require(0 <= self.learning_rate_min <= self.learning_rate, f"{prefix}.learning_rate_min",
               f"must be in [0, {prefix}.learning_rate] = [0, {self.learning_rate:g}], got {self.learning_rate_min:g}")
        require(self.weight_decay >= 0, f"{prefix}.weight_decay", "must be >= 0")
        require(self.episodes_per_member >= 1, f"{prefix}.episodes_per_member", "must be >= 1")
        require(self.output_bias_sigma_scale > 0, f"{prefix}.output_bias_sigma_scale", "must be > 0")


STOP_WHEN = ("never", "paper_suite")
# Settings a stage may not change: the run's identity (seed, length, stages, warm start, backend) and the
# parameter vector's shape, which the ES state carried from stage to stage has.
STAGE_FIXED_KEYS = ("train.stages", "train.seed", "train.num_generations", "train.init_params", "train.backend",
                    "train.stop_when", "policy.hidden_sizes")


@dataclasses.dataclass(frozen=True)
class StageUntil:
    """When a stage ends: after an absolute generation, or once the population's mean episode length was
    >= mean_episode_s for for_generations consecutive generations. Exactly one of the two is set."""

    generation: int = 0  # > 0: the stage ends after this generation (counted from the run's start)
    mean_episode_s: float = 0.0  # > 0: the stage ends once the mean episode length (s) reached this ...
    for_generations: int = 1  # ... for this many consecutive generations of the stage

    def check(self, where: str) -> None:
        require((self.generation > 0) != (self.mean_episode_s > 0), where,
               "until: expected either {generation: N} or {mean_episode_s: X, for_generations: K}")
        require(self.generation >= 0, f"{where}: until.generation", "must be >= 1")
        require(self.mean_episode_s >= 0, f"{where}: until.mean_episode_s", "must be > 0")
        require(self.for_generations >= 1, f"{where}: until.for_generations", "must be >= 1")
        require(self.mean_episode_s > 0 or self.for_generations == 1, f"{where}: until.for_generations",
               "goes with until.mean_episode_s")

    def to_dict(self) -> dict:
        if self.generation:
            return {"generation": self.generation}
        return {"mean_episode_s": self.mean_episode_s, "for_generations": self.for_generations}


@dataclasses.dataclass(frozen=True)
class StageConfig:
    """One stage of a run: `name`, when it ends (`until`; None = at train.num_generations, last stage only)
    and its overrides, flat `(dotted key, value)` pairs applied to the base config (lists as tuples)."""

    name: str
    until: StageUntil | None = None
    overrides: tuple[tuple[str, Any], ...] = ()

    @property
    def override_keys(self) -> frozenset[str]:
        return frozenset(key for key, _ in self.overrides)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """The host loop: backend, length, checkpoints."""

    backend: str = "auto"  # 'auto' (mjx on GPU, native on CPU), 'native' or 'mjx'
    num_generations: int = 300  # the run ends after this generation (or earlier: stop_when)
    seed: int = 0  # the run's PRNG seed: initial parameters, perturbations, episodes (--seed N)
    checkpoint_every: int = 10  # generations
    keep_checkpoints: int = 3  # the newest this many gen_NNNNNN/ are kept (best/ is never pruned)
    num_threads: int = 0  # native backend threads; 0 = all cores
    init_params: str = ""  # optional warm start: a checkpoint or run directory of this project
    # The stages of the run, in order (`StageConfig`); empty: one stage, the config as it is.
    stages: tuple[StageConfig, ...] = ()
    # > 0: every this many generations (at a checkpoint) the paper's gate suite runs (`gates`); a stage may set
    # its own (e.g. 0 while nothing can pass yet, then every few generations).
    gate_every: int = 0
    stop_when: str = "never"  # 'paper_suite': the run ends at the first gate that passes
    # > 0: the gate also runs `fixed_speed` on this many randomized models (`evaluate.robustness.EVAL_RANDOMIZE`,
    # seed gate_randomize_seed), which passes when at least gate_survival of them walk to the end (`gates`).
    gate_randomize: int = 0
    gate_randomize_seed: int = 1  # keep it apart from the evaluation's default seed (0), the held-out check
    gate_survival: float = 0.95  # fraction of the gate_randomize models that must walk to the end
    # A gate still running after this many seconds is stopped and recorded as failed (`gates.GateRunner`); the
    # training goes on. The longest gate measured took about 4 minutes on 2 cores (gates.jsonl's wall_s).
    gate_timeout_s: float = 1800.0

    def check(self, prefix: str = "train") -> None:
        require(self.backend in ("auto", "native", "mjx"), f"{prefix}.backend", f"expected auto, native or mjx, got {self.backend!r}")
        require(self.num_generations >= 1, f"{prefix}.num_generations", "must be >= 1")
        require(-2**63 <= self.seed < 2**63, f"{prefix}.seed", "must fit in a signed 64-bit integer (JAX's PRNG seed)")
        require(self.checkpoint_every >= 1, f"{prefix}.checkpoint_every", "must be >= 1")
        require(self.keep_checkpoints >= 1, f"{prefix}.keep_checkpoints", "must be >= 1")
        require(self.num_threads >= 0, f"{prefix}.num_threads", "must be >= 0")
        require(self.gate_every >= 0, f"{prefix}.gate_every", "must be >= 0 (0 = no gates)")
        require(self.gate_timeout_s > 0, f"{prefix}.gate_timeout_s", f"must be > 0 s, got {self.gate_timeout_s!r}")
        require(self.gate_randomize >= 0, f"{prefix}.gate_randomize", "must be >= 0 (0 = no randomized check)")
        require(0 <= self.gate_randomize_seed < 2**63, f"{prefix}.gate_randomize_seed", "must be in [0, 2^63)")
        require(0.0 < self.gate_survival <= 1.0, f"{prefix}.gate_survival", f"must be in (0, 1], got {self.gate_survival}")
        require(self.stop_when in STOP_WHEN, f"{prefix}.stop_when", f"expected one of {', '.join(STOP_WHEN)}, got {self.stop_when!r}")
        gated = self.gate_every > 0 or any(key == "train.gate_every" and isinstance(value, int) and value > 0
                                           for stage in self.stages for key, value in stage.overrides)
        require(self.stop_when == "never" or gated, f"{prefix}.stop_when",
               f"{self.stop_when} needs gates: set {prefix}.gate_every > 0 (or in a stage)")
        names = [stage.name for stage in self.stages]
        for i, stage in enumerate(self.stages):
            where = f"{prefix}.stages[{i}] {stage.name!r}"
            require(names.count(stage.name) == 1, where, "name: another stage has the same name")
            require(stage.until is not None or i == len(self.stages) - 1, where,
                   "until: only the last stage may leave it out (it then runs to train.num_generations)")
            if i > 0 and stage.until is not None and stage.until.generation:
                previous = [s.until.generation for s in self.stages[:i] if s.until.generation]
                last = previous[-1] if previous else 0
                require(stage.until.generation > last, where,
                       f"until.generation: {stage.until.generation} must be after the previous stage's {last}")
