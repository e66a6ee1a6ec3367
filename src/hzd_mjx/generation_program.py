"""One training generation of a policy population on a backend: episode keys, the members' fitness from
their rollouts, the generation program (fused on MJX, split around the host rollouts on native) and its
metrics.jsonl record."""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from hzd_mjx import curriculum, es
from hzd_mjx.config import Config
from hzd_mjx.es import distributed
from hzd_mjx.task import core


def episode_keys(keys: jax.Array, episodes: int) -> jax.Array:
    """(n, 2) member keys -> (n * episodes, 2): episode e of every member from fold_in(key, e).

    Members that share a key (an antithetic pair) share every episode's key too.
    """
    if episodes == 1:
        return keys
    folded = jax.vmap(lambda e: jax.vmap(lambda k: jax.random.fold_in(k, e))(keys))(jnp.arange(episodes))
    return folded.reshape(-1, keys.shape[-1])


def summarise(result, episodes: int) -> tuple[jax.Array, dict]:
    """Per-member fitness and aux from rollout results ordered (episode, member)."""
    returns = result.total_return.reshape(episodes, -1).T  # (n, E)
    aux = {
        "return": returns.mean(axis=1),
        "length_steps": result.length_steps.reshape(episodes, -1).mean(axis=0),
        "terms": result.terms.reshape(episodes, -1, result.terms.shape[-1]).mean(axis=0),
        "diverged": result.diverged.reshape(episodes, -1).any(axis=0),
    }
    return es.fitness_from_returns(returns), aux


def generation_record(metrics: dict, config: Config, wall_s: float, compile_s: float) -> dict[str, Any]:
    """One generation's metrics.jsonl record, as plain numbers: the strategy's scalars, the population's mean
    and max return, mean episode length (physics steps and s), divergences, samples (physics steps of living
    robots, all processes), wall_s (the generation alone), samples_per_s, compile_s and the mean reward terms.

    metrics: the generation program's metrics, with the whole population's rollout aux under 'eval' (`summarise`)."""
    metrics = dict(metrics)
    aux = jax.tree.map(np.asarray, metrics.pop("eval"))
    samples = float(aux["length_steps"].sum()) * config.es.episodes_per_member
    record: dict[str, Any] = {k: float(np.asarray(v)) for k, v in metrics.items()}
    record.update(
        generation=int(record["generation"]),
        mean_return=float(aux["return"].mean()),
        max_return=float(aux["return"].max()),
        mean_length_steps=float(aux["length_steps"].mean()),
        diverged=int(aux["diverged"].sum()),
        samples=samples,
        wall_s=wall_s,
        samples_per_s=samples / wall_s,
        compile_s=compile_s,
    )
    for name, value in zip(core.TASK_TERMS, aux["terms"].mean(axis=0)):
        record[f"reward/{name}"] = float(value)
    record["mean_episode_s"] = curriculum.mean_episode_s(record, config)
    return record


def make_generation_fn(config: Config, backend_name: str, backend, strategy: es.OpenAIES) -> Callable:
    """The generation program for `backend`: on MJX one fused jitted program (ask, rollouts, tell; split around
    the fitness gather on several processes), on native jitted ask and tell around the host rollouts.
    generation(key, state, params) -> (state, metrics with the rollouts' aux under 'eval')."""
    episodes = config.es.episodes_per_member
    if backend_name == "mjx":
        rollout_fn = backend.rollout_fn

        def evaluate_fn(keys, population):
            keys_all = episode_keys(keys, episodes)
            population_all = jnp.tile(population, (episodes, 1))
            return summarise(rollout_fn(population_all, keys_all), episodes)

        if jax.process_count() == 1:
            return es.make_generation_fn(strategy, evaluate_fn, mesh=distributed.make_mesh())
        return es.make_split_generation_fn(strategy, evaluate_fn, jit_evaluate=True)

    def host_evaluate(keys, population):
        keys_all = episode_keys(jnp.asarray(keys), episodes)
        population_all = np.tile(population, (episodes, 1))
        result = backend.evaluate(population_all, keys_all)
        fitness, aux = summarise(jax.tree.map(np.asarray, result), episodes)
        return np.asarray(fitness), jax.tree.map(np.asarray, aux)

    return es.make_split_generation_fn(strategy, host_evaluate, jit_evaluate=False)
