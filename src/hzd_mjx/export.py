"""The policy and one controller tick for one robot without JAX: the numba kernel's controller.

For a real-time control computer, or any process that should not carry XLA: `kernel.controller.tick`, the
host twin of `hzd.controller.tick` that the native backend trains and evaluates with, called on one
robot's state. tests/test_export.py checks it against the JAX version.

    controller = export.make_controller(config, theta)      # theta: the policy's flat (5069,) vector
    state = controller.init_state(robot, command)           # robot: a RobotState of NumPy arrays; command (vx, vy, yaw_rate)
    state, targets = controller.tick(state, robot, command)  # once per control tick; targets: PDTargets

`State` is the kernel's packed controller state; `State.controller_state` reads it as the JAX
`ControllerState` and `state_of` packs one. A `Controller` holds its scratch row: use one per thread.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from hzd_mjx.backends import native_rows
from hzd_mjx.config import Config
from hzd_mjx.hzd import policy as policy_lib
from hzd_mjx.hzd.controller import ControllerState
from hzd_mjx.hzd.params import ALPHA_FREE, KD, KFP, KT, NUM_FREE_COEFFS, NUM_OUTPUTS, ControllerParams
from hzd_mjx.hzd.symmetry import NUM_ROLE
from hzd_mjx.kernel import controller as kernel_controller
from hzd_mjx.kernel import core, observation, params as kernel_params
from hzd_mjx.kernel import policy as kernel_policy
from hzd_mjx.kernel.state import FLOAT, INT, ROBOT, SCRATCH, W
from hzd_mjx.types import PDTargets, RobotState


class State(NamedTuple):
    """One robot's controller between ticks: the kernel's rows and the latest decoded policy outputs."""

    row: np.ndarray  # (FLOAT.size,) float64, `kernel.state.FLOAT`
    ist: np.ndarray  # (INT.size,) int64, `kernel.state.INT`
    params: np.ndarray  # (45,) float64, the decoded outputs (`hzd.params` layout)

    def controller_state(self) -> ControllerState:
        """The state as the JAX struct, of NumPy arrays and Python numbers."""
        values = native_rows.controller_values(self.row, self.ist)
        p = self.params
        return ControllerState(**values, params=ControllerParams(
            alpha_free=p[ALPHA_FREE].reshape(NUM_ROLE, NUM_FREE_COEFFS), kd=p[KD].copy(), kfp=p[KFP].copy(),
            kt=p[KT].copy()))


def state_of(controller_state: ControllerState) -> State:
    """A `ControllerState` (JAX or NumPy leaves) packed as the kernel's rows."""
    row, ist = native_rows.pack_controller(controller_state)
    p = controller_state.params
    params = np.concatenate([np.asarray(x, np.float64).reshape(-1) for x in (p.alpha_free, p.kd, p.kfp, p.kt)])
    return State(row, ist, params)


def robot_row(robot: RobotState) -> np.ndarray:
    """A RobotState packed as one float64 row (`kernel.state.ROBOT`)."""
    return np.concatenate([np.asarray(getattr(robot, name), np.float64).reshape(-1) for name, _ in ROBOT.fields])


@dataclasses.dataclass(frozen=True)
class Controller:
    """`hzd.controller` for one robot with fixed policy parameters, on the numba kernel. Build with
    `make_controller`."""

    spec: core.KernelSpec
    theta: np.ndarray  # (num_params,) float32
    scratch: np.ndarray  # (SCRATCH.size,) float64, the kernel's working row

    def network(self, inputs: np.ndarray) -> np.ndarray:
        """The policy network: normalised inputs (12,) -> outputs (45,) in (0, 1)."""
        tables, outputs = self.spec.tables, np.zeros(NUM_OUTPUTS)
        kernel_policy.apply(self.theta, np.asarray(inputs, np.float64), outputs, tables.layer_sizes,
                            tables.bias_offset, tables.kernel_offset)
        return outputs

    def init_state(self, robot: RobotState, command) -> State:
        """`hzd.controller.init_state`: right stance, a step beginning at robot.time_s, the commanded heading 0;
        command (3,): (vx, vy) m/s, yaw rate rad/s."""
        row, ist = np.zeros(FLOAT.size), np.zeros(INT.size, np.int64)
        kernel_controller.init_state(self.spec.config, row, ist,
                                     observation.robot_of_row(float(robot.time_s), robot_row(robot)),
                                     _command(command), self.scratch)
        params = np.full(NUM_OUTPUTS, 0.5)
        kernel_params.decode(params, self.spec.tables.output_low, self.spec.tables.output_span)
        return State(row, ist, params)

    def tick(self, state: State, robot: RobotState, command) -> tuple[State, PDTargets]:
        """`hzd.controller.tick`: advances the controller to robot.time_s (s) under command (3,) (vx, vy m/s, yaw
        rate rad/s); returns
        the new state (state itself is not changed) and the PD targets (float64)."""
        row, ist, w = state.row.copy(), state.ist.copy(), self.scratch
        kernel_controller.tick_robot(self.spec.config, self.spec.tables, self.theta, row, ist, robot_row(robot),
                                     float(robot.time_s), _command(command), w)
        targets = PDTargets(q_des=w[W.q_des].copy(), dq_des=w[W.dq_des].copy(), kp=w[W.kp].copy(),
                            kd=w[W.kd].copy(), tau_ff=w[W.tau_ff].copy())
        return State(row, ist, w[W.outputs].copy()), targets


def _command(command) -> np.ndarray:
    """A command as a (3,) float64 array; any other shape is an error."""
    command = np.asarray(command, np.float64)
    if command.shape != (3,):
        raise ValueError(f"export: expected a command (vx, vy, yaw_rate) of shape (3,), got {command.shape}")
    return command


def make_controller(config: Config, theta: np.ndarray) -> Controller:
    """The controller of `config` (controller, policy, env.control_dt_s) with policy parameters theta
    (num_params,)."""
    policy = policy_lib.make_policy(config.policy)
    theta = np.ascontiguousarray(theta, np.float32)
    if theta.shape != (policy.num_params,):
        raise ValueError(f"export: expected theta of shape ({policy.num_params},), got {theta.shape}")
    return Controller(core.controller_spec(config, policy), theta, np.zeros(SCRATCH.size))
