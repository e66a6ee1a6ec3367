"""MJX backend for GPUs: a whole batch of rollouts as one XLA program.

One rollout = `lax.scan` over control ticks of [task tick -> `substeps` x `mjx.step`]; a population =
`vmap(rollout)`; the caller jits it (alone, or fused with ES ask/tell into one generation program).
Terminated rollouts are frozen (their state stops changing) and stop accumulating reward. With
`env.randomize.latency_s` the servo controls of a tick reach the actuators later (`task.latency`), within the
tick's physics steps; the observation noise is the task tick's (`task.noise`). With `env.randomize`'s model
quantities, the backend draws the native backend's pool of models (`robot.randomize.make_pool`, seeded by
train.seed) and keeps, stacked (K, ...), only the `mjx.Model` leaves that differ across it (`ModelPool`); each
episode steps the model of its key's slot (`task.episode.model_slot`), as on the native backend: batched model
fields under `vmap`, the rest shared.

Two things keep the controller's share of a tick small, neither changing a result: the policy's weights are
split into their layers once per rollout and flattened again inside the tick, which XLA folds with the
policy's own unravel (the dots read the weights in place instead of copying them out of the flat vector
every tick; as in the native backend), and a terminated rollout freezes only the fields `mjx.step` reads
as state (`STATE_FIELDS`), not every derived array of `mjx.Data`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

import mujoco
from hzd_mjx.mjx_import import mjx

from hzd_mjx.backends import common
from hzd_mjx.config import Config
from hzd_mjx.task import core, episode as episode_lib, latency


# The mjx.Data fields a step reads as state (the rest it recomputes from them): what a frozen rollout keeps.
STATE_FIELDS = ("time", "qpos", "qvel", "act", "qacc_warmstart", "ctrl", "qfrc_applied", "xfrc_applied", "eq_active",
                "mocap_pos", "mocap_quat", "userdata", "plugin_state", "history")


@dataclasses.dataclass(frozen=True)
class ModelPool:
    """A pool of K randomized models as one `mjx.Model` pytree: the nominal model's leaves, and (K, ...) stacks of
    the leaves that differ in some pool model (masses, inertias and what mj_setConst derives from them,
    friction, damping, gains, torque limits)."""

    treedef: Any
    leaves: tuple  # the nominal mjx.Model's leaves
    varying: dict[int, jax.Array]  # leaf index -> (K, *leaf shape)

    @classmethod
    def of(cls, nominal: mjx.Model, models: list[mujoco.MjModel]) -> "ModelPool":
        leaves, treedef = jax.tree.flatten(nominal)
        pool = [jax.tree.flatten(mjx.put_model(model))[0] for model in models]
        varying = {}
        for i, leaf in enumerate(leaves):
            stacked = np.stack([np.asarray(p[i]) for p in pool])
            if not np.all(stacked == np.asarray(leaf)[None]):
                varying[i] = jnp.asarray(stacked)
        return cls(treedef, tuple(leaves), varying)

    def model(self, slot: jax.Array) -> mjx.Model:
        """Pool model `slot` (() int; batched under vmap)."""
        leaves = list(self.leaves)
        for i, stacked in self.varying.items():
            leaves[i] = stacked[slot]
        return jax.tree.unflatten(self.treedef, leaves)


@dataclasses.dataclass
class MjxBackend:
    """Batched, jitted MJX rollouts. `rollout_fn` is pure: (thetas (N,P), keys (N,)) -> RolloutResult."""

    config: Config
    model: mujoco.MjModel | None = None

    def __post_init__(self) -> None:
        if self.model is None:
            self.model = common.make_training_model(self.config)
        self.index = common.ModelIndex.of(self.model)
        self.task = core.make_task(self.config, self.index.layout)
        self.mjx_model = mjx.put_model(self.model)
        # env.randomize's model quantities: the native backend's pool (same seed, same models), as batched fields.
        self.pool = common.make_pool(self.config, self.model)
        # The pool as batched mjx.Model fields (`ModelPool`: the varying leaves stacked); None without a pool.
        self.model_pool = ModelPool.of(self.mjx_model, [entry.model for entry in self.pool]) if self.pool else None
        self._evaluate = jax.jit(self.rollout_fn)
        self.num_diverged = 0

    def model_slots(self, keys: jax.Array) -> jax.Array:
        """(N,) int32: the pool model of each reset key's episode (`task.episode.model_slot`); zeros without a pool."""
        if self.model_pool is None:
            return jnp.zeros(keys.shape[0], jnp.int32)
        return common.batch_model_slots(keys, len(self.pool))

    def _model(self, slot: jax.Array | None) -> mjx.Model:
        return self.mjx_model if self.model_pool is None or slot is None else self.model_pool.model(slot)

    # -----------------------------------------------------------------------------------------
    def _robot(self, data: mjx.Data, tick: jax.Array):
        time_s = tick.astype(jnp.float32) * self.config.env.control_dt_s
        return common.robot_from_arrays(self.index, time_s, data.qpos, data.qvel, data.site_xpos, data.subtree_com)

    def initial_data(self, episode: episode_lib.Episode, model: mjx.Model | None = None) -> mjx.Data:
        model = self.mjx_model if model is None else model
        qpos = episode_lib.initial_qpos(jnp.asarray(self.index.standing_qpos, jnp.float32), self.index.layout, episode)
        data = mjx.make_data(model).replace(qpos=qpos)
        return mjx.forward(model, data)

    def single_rollout(self, theta: jax.Array, episode: episode_lib.Episode, num_ticks: int | None = None,
                       record: bool = False, slot: jax.Array | None = None):
        """ONE rollout: (theta (P,), episode) -> (RolloutResult, pelvis positions (T, 3) if record else None),
        on pool model `slot` (`model_slots`; None or no pool: the nominal model)."""
        env = self.config.env
        num_ticks = env.num_ticks if num_ticks is None else num_ticks
        task, model = self.task, self._model(slot)
        servo_ids = jnp.asarray(self.index.servo_ids)
        pelvis = self.index.layout.pelvis_body
        data = self.initial_data(episode, model)
        carry = task.start(theta, episode, self._robot(data, jnp.asarray(0)))
        layers = task.policy.unravel(theta)  # see the module docstring

        def physics_step(_, d):
            return mjx.step(model, d)

        def tick(state, tick_index):
            data, carry, history = state
            finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
            robot = self._robot(data, tick_index)
            carry, servo, force = task.tick(ravel_pytree(layers)[0], carry, robot, episode, finite)
            stepped = data.replace(ctrl=data.ctrl.at[servo_ids].set(servo),
                                   xfrc_applied=data.xfrc_applied.at[pelvis, :3].set(force))
            if history is None:
                stepped = jax.lax.fori_loop(0, env.substeps, physics_step, stepped)
            else:
                history = latency.record(history, servo)
                stepped = _delayed_steps(model, servo_ids, history, episode.latency_steps, env.substeps, stepped)
            frozen = {name: jax.tree.map(lambda new, old: jnp.where(carry.alive, new, old), getattr(stepped, name),
                                         getattr(data, name)) for name in STATE_FIELDS}
            data = stepped.replace(**frozen)
            return (data, carry, history), (robot.pelvis_pos if record else None)

        # With latency on, the controls of the last ticks (`task.latency`), zero before the first.
        history = jnp.zeros((latency.HISTORY, *servo_ids.shape)) if env.randomize.latency_enabled else None
        (_, carry, _), pelvis_path = jax.lax.scan(tick, (data, carry, history), jnp.arange(num_ticks))
        return task.result(carry), pelvis_path

    def rollout_fn(self, thetas: jax.Array, keys: jax.Array) -> core.RolloutResult:
        """Pure and jittable: N rollouts, member i from thetas[i] with reset key keys[i]."""
        episodes = common.batch_episodes(self.task, keys)
        results, _ = jax.vmap(lambda theta, episode, slot: self.single_rollout(theta, episode, slot=slot))(
            thetas, episodes, self.model_slots(keys))
        return results

    def evaluate(self, thetas: np.ndarray, keys: jax.Array) -> core.RolloutResult:
        """Host-side convenience: the jitted rollout_fn, results as numpy, with a warning on divergence."""
        result = jax.tree.map(np.asarray, self._evaluate(jnp.asarray(thetas, jnp.float32), keys))
        self.num_diverged = common.count_diverged("mjx", result, self.num_diverged, "NaN/inf")
        return result

    @functools.cached_property
    def record_fn(self):
        """jitted (thetas (N,P), episodes, num_ticks static, slots (N,) int or None) -> (results, pelvis positions
        (N, T, 3)); slots: each rollout's pool model (`model_slots`), None: the nominal model."""

        @functools.partial(jax.jit, static_argnums=2)
        def run(thetas, episodes, num_ticks, slots=None):
            if slots is None:
                return jax.vmap(lambda t, e: self.single_rollout(t, e, num_ticks, record=True))(thetas, episodes)
            return jax.vmap(lambda t, e, s: self.single_rollout(t, e, num_ticks, record=True, slot=s))(
                thetas, episodes, slots)

        return run


def _delayed_steps(model: mjx.Model, servo_ids: jax.Array, history: jax.Array, latency_steps: jax.Array,
                   substeps: int, data: mjx.Data) -> mjx.Data:
    """A tick's substeps physics steps with its servo controls delayed by latency_steps physics steps
    (`task.latency`): history (HISTORY, 3, 10) as `latency.record` left it at this tick."""
    early, late, split = latency.applied(history, latency_steps, substeps)

    def step(j, d):
        servo = jnp.where(j < split, early, late).astype(d.ctrl.dtype)
        return mjx.step(model, d.replace(ctrl=d.ctrl.at[servo_ids].set(servo)))

    return jax.lax.fori_loop(0, substeps, step, data)
