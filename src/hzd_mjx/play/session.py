"""One robot driven tick by tick: the numba kernel that trains and evaluates, on one `mujoco.MjData`.

`Player` runs the loop `evaluate.runner.simulate` runs in one compiled call, but a tick at a time from
Python, so that a keyboard (or a viewer) can act between ticks: per control tick it applies the keys
(`play.keys`) to the rollout state's episode arrays, calls `native_loops.Kernel.tick` on the MjData's
arrays, adds the kernel's push force to an external perturbation (the viewer's mouse), and steps the
physics `substeps` times as the kernel's rollout does (mj_step2, then mj_step1). With no keys pressed it
gives `simulate`'s trajectory to the bit (tests/test_play.py).

The episode arrays hold the scenario's schedules plus NUM_KEY_PUSHES spare push rows. A velocity or turn key
overwrites the command of every row already started (so the new command holds until the scenario's next
change); a push key starts a spare push row at the tick's time. After a fall (or a reset key) the robot
restarts from the standing pose; the play clock goes on and the scenario's remaining schedule, shifted to
the restart, still applies, with the command in force kept.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable

import jax
import jax.numpy as jnp
import numpy as np

import mujoco

from hzd_mjx.backends import common
from hzd_mjx.backends import native_loops as kernel
from hzd_mjx.kernel.state import F, I
from hzd_mjx.config import Config
from hzd_mjx.evaluate.runner import Recording, make_trajectory
from hzd_mjx.evaluate.scenarios import Scenario
from hzd_mjx.evaluate.trajectory import Trajectory
from hzd_mjx.play import keys as keys_lib
from hzd_mjx.task import core, episode as episode_lib

NUM_KEY_PUSHES = 4  # push rows the keys cycle through (pushes that overlap add up)


class Player:
    """One Cassie under the trained controller, stepped one control tick at a time.

    theta: (P,) policy parameters; config: the evaluation config (`evaluate.suite.eval_config`); model: a
    Cassie model with the PD servos (None: the project's model for config.env); scenario: the schedules
    (commands, pushes) that play alongside the keys; record: keep every tick for `trajectory()`.
    """

    def __init__(self, theta: np.ndarray, config: Config, scenario: Scenario, model: mujoco.MjModel | None = None,
                 record: bool = False, record_qpos: bool = False):
        self.config, self.scenario = config, scenario
        self.model = model if model is not None else common.make_training_model(config)
        self.data = mujoco.MjData(self.model)
        self.index = common.ModelIndex.of(self.model)
        task = core.make_task(config, self.index.layout)
        self.kernel = kernel.Kernel(kernel.make_spec(task, self.index.servo_ids), 1)
        self.thetas = jnp.asarray(np.asarray(theta, np.float32)[None])
        index = self.index
        self._start = common.make_batch_start(task, index, config.env.control_dt_s)
        self._initial_qpos = jax.jit(lambda episodes: common.batch_initial_qpos(index, episodes))
        self.external_xfrc = np.zeros((self.model.nbody, 6))  # added to the kernel's push every tick (viewer)
        self._push_xfrc = np.zeros((1, self.model.nbody, 6))  # the kernel writes its push force here
        self.keys = keys_lib.KeyState(vx_range=tuple(config.env.command_vx_range),
                                      vy_range=tuple(config.env.command_vy_range))
        self.num_ticks = 0  # control ticks played (the play clock), across restarts
        self.num_falls = 0
        self.record, self.record_qpos = record, record_qpos
        self._rows: dict[str, list] = {k: [] for k in ("qpos", "qvel", "alive", "stance", "step_start", "cmd", "force")}
        first = scenario.commands[0]
        self._restart(0.0, (first.vx, first.vy, first.yaw_rate))

    # -----------------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        """The play clock, s (it goes on across restarts)."""
        return self.num_ticks * self.config.env.control_dt_s

    @property
    def command(self) -> tuple[float, float, float]:
        """The (vx, vy, yaw_rate) command in force at the next tick, m/s and rad/s."""
        cmd_t, cmd = self.state.episode[0][0], self.state.episode[1][0]
        row = kernel.command_segment(cmd_t, kernel.tick_time(self._tick, self.config.env.control_dt_s))
        return float(cmd[row, 0]), float(cmd[row, 1]), float(cmd[row, 2])

    @property
    def step_velocity(self) -> tuple[float, float]:
        """The measured velocity averaged over the last completed step (heading frame, m/s)."""
        row = self.state.fs[0]
        return float(row[F.avg_velocity]), float(row[F.avg_velocity + 1])

    # -----------------------------------------------------------------------------------------
    def _schedules(self, offset_s: float, command: tuple[float, float, float]) -> episode_lib.Episode:
        """The scenario's schedules from offset_s on, shifted to start at 0 with `command` in force, in
        fixed shapes (rows that never act pad them) so that the jitted start is compiled once."""
        s = self.scenario
        commands = [(0.0, *command)] + [(c.t - offset_s, c.vx, c.vy, c.yaw_rate) for c in s.commands
                                        if c.t > offset_s + 1e-9]
        commands += [(np.inf, *commands[-1][1:])] * (len(s.commands) - len(commands))
        pushes = [(p.t - offset_s, p.duration_s, *p.force_N) for p in s.pushes if p.t >= offset_s - 1e-9]
        pushes += [(np.inf, 0.0, 0.0, 0.0, 0.0)] * (max(1, len(s.pushes)) - len(pushes))
        if not s.pushes:
            pushes = []  # from_schedules adds its own zero row, as for the scenario in evaluation
        return episode_lib.from_schedules(np.array(commands), np.array(pushes).reshape(-1, 5))

    def _restart(self, offset_s: float, command: tuple[float, float, float]) -> None:
        """The robot at its standing start, the controller started, the schedules from offset_s on."""
        episodes = jax.tree.map(lambda x: x[None], self._schedules(offset_s, command))
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)  # as native_ffi.Simulations.reset
        d.qpos[:] = np.asarray(self._initial_qpos(episodes), np.float64)[0]
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        carry = self._start(self.thetas, episodes, d.qpos[None].copy(), d.qvel[None].copy(), d.site_xpos[None].copy(),
                            d.subtree_com[None].copy())
        state = self.kernel.start(self.thetas, carry, episodes)
        cmd_t, cmd, push_t, push_dur, push_f, *rest = state.episode
        spare = NUM_KEY_PUSHES
        state.episode = (cmd_t, cmd, np.concatenate([push_t, np.full((1, spare), np.inf)], axis=1),
                         np.concatenate([push_dur, np.zeros((1, spare))], axis=1),
                         np.concatenate([push_f, np.zeros((1, spare, 3))], axis=1), *rest)
        self.state, self._first_key_push, self._next_key_push = state, push_t.shape[1], 0
        self._tick, self._expected_time, self._offset_s = 0, 0.0, offset_s
        self._push_xfrc[:] = 0.0

    def _apply_keys(self, pressed: Iterable[str]) -> None:
        """The keys pressed since the last tick, in order, applied before this tick."""
        t = kernel.tick_time(self._tick, self.config.env.control_dt_s)
        in_force = self.command
        state = dataclasses.replace(self.keys, vx=in_force[0], vy=in_force[1], yaw_rate=in_force[2])
        for key in pressed:
            state = keys_lib.apply_key(key, state)
        wanted = (state.vx, state.vy, state.yaw_rate)
        if state.reset:
            state = dataclasses.replace(state, reset=False)
            self._restart(self.time_s, wanted)
            t, in_force = 0.0, wanted
        if wanted != in_force:
            cmd_t, cmd = self.state.episode[0][0], self.state.episode[1][0]
            cmd[cmd_t <= t] = wanted  # every started row: the one in force may be any of them
        if state.push_N is not None:
            _, _, push_t, push_dur, push_f, *_ = self.state.episode
            row = self._first_key_push + self._next_key_push
            push_t[0, row], push_dur[0, row], push_f[0, row] = t, keys_lib.PUSH_DURATION_S, state.push_N
            self._next_key_push = (self._next_key_push + 1) % NUM_KEY_PUSHES
            state = dataclasses.replace(state, push_N=None)
        self.keys = state

    def tick(self, pressed: Iterable[str] = ()) -> bool:
        """One control tick (keys, controller, push, `substeps` physics steps); a fall restarts the robot.
        Returns whether the robot was alive at this tick."""
        pressed = tuple(pressed)
        if pressed:
            self._apply_keys(pressed)
        m, d, env = self.model, self.data, self.config.env
        sim = kernel.Sim(d.qpos[None], d.qvel[None], d.site_xpos[None], d.subtree_com[None], d.ctrl[None],
                         self._push_xfrc)
        alive, _ = self.kernel.tick(self.state, self._tick, self._expected_time, sim, np.array([d.time]))
        np.add(self.external_xfrc, self._push_xfrc[0], out=d.xfrc_applied)
        alive = bool(alive[0])
        if self.record:
            self._record()
        self.num_ticks += 1
        if not alive:
            self.num_falls += 1
            self._restart(self.time_s, self.command)
            return False
        for _ in range(env.substeps):  # as native_loops' rollout steps: mj_step2, then mj_step1
            mujoco.mj_step2(m, d)
            mujoco.mj_step1(m, d)
        self._expected_time += env.substeps * env.physics_dt_s
        self._tick += 1
        return True

    def _record(self) -> None:
        rows, d, fs, ist = self._rows, self.data, self.state.fs[0], self.state.ist[0]
        rows["qpos"].append(d.qpos.copy())
        rows["qvel"].append(d.qvel.copy())
        rows["alive"].append(ist[I.alive] != 0)
        rows["stance"].append(ist[I.stance])
        rows["step_start"].append(fs[F.step_start_time_s] + self._offset_s)
        rows["cmd"].append(self.command)
        rows["force"].append(self._push_xfrc[0, self.index.layout.pelvis_body, :3].copy())

    def trajectory(self) -> Trajectory:
        """Every recorded tick at the play clock (evaluation's columns; `fell` is set from the first fall on)."""
        if not self.record:
            raise RuntimeError("play: the player was made with record=False")
        rows, count = self._rows, len(self._rows["alive"])
        t = np.arange(count) * self.config.env.control_dt_s
        qpos = np.array(rows["qpos"]).reshape(count, self.model.nq)
        qvel = np.array(rows["qvel"]).reshape(count, self.model.nv)
        recording = Recording(t=t, qpos=qpos, qvel=qvel, alive=np.array(rows["alive"], bool),
                              stance=np.array(rows["stance"]), step_start_s=np.array(rows["step_start"], float),
                              cmd=np.array(rows["cmd"], float), force=np.array(rows["force"], float))
        return make_trajectory(self.index.layout, self.config, recording, self.record_qpos)


def run_events(player: Player, num_ticks: int, events: Iterable[tuple[float, str]] = ()) -> None:
    """Plays num_ticks control ticks as fast as the machine goes, pressing each (t s, key name) event at the
    first tick at or after t on the play clock (events before the player's clock are not pressed)."""
    dt = player.config.env.control_dt_s
    pending: dict[int, list[str]] = {}
    for t, key in sorted(events, key=lambda e: e[0]):
        pending.setdefault(max(0, int(np.ceil(t / dt - 1e-9))), []).append(key)
    for _ in range(num_ticks):
        player.tick(pending.pop(player.num_ticks, ()))
