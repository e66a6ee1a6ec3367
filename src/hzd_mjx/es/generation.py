"""One ES generation: ask -> evaluate -> tell, fused into one jitted program or split around a host call.

Both paths draw the same members and the same per-member keys from a generation key, so for the
same fitness they give the same new state:

    fused (jittable evaluate_fn, e.g. MJX):
        generation = make_generation_fn(strategy, evaluate_fn, mesh=distributed.make_mesh())
        state, metrics = generation(key, state, params)
    split (host evaluator, e.g. native MuJoCo; `make_split_generation_fn` also spans processes):
        ask_fn, tell_fn = make_ask_tell_fns(strategy)
        keys, population, state = ask_fn(key, state, params)
        fitness = my_host_evaluate(keys, population)
        state, metrics = tell_fn(population, fitness, state, params)

`evaluate_fn(keys (N, 2) uint32, population (N, P)) -> (fitness (N,), aux pytree)`: member i's
rollout (reset, command, pushes) must derive only from keys[i], so that both members of an
antithetic pair see the same conditions (common random numbers). With several episodes per
member (es.episodes_per_member), split keys[i] into that many and average the returns with
`shaping.fitness_from_returns`.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from hzd_mjx.es import distributed
from hzd_mjx.es.openai_es import ESParams, ESState, OpenAIES

EvaluateFn = Callable[[jax.Array, jax.Array], tuple[jax.Array, Any]]


def member_keys(key: jax.Array, population_size: int) -> jax.Array:
    """Per-member rollout keys (N, 2) uint32; members i and i + N/2 (an antithetic pair) share one.

    key: a generation's key (raw uint32 (2,) or typed); pass a fresh one every generation.
    """
    if population_size < 2 or population_size % 2:
        raise ValueError(f"member_keys: population_size must be an even number >= 2, got {population_size}")
    half = jax.random.split(key, population_size // 2)
    if jax.dtypes.issubdtype(half.dtype, jax.dtypes.prng_key):
        half = jax.random.key_data(half)
    return jnp.concatenate([half, half], axis=0)


def ask_generation(strategy: OpenAIES, key: jax.Array, state: ESState, params: ESParams) -> tuple[jax.Array, jax.Array, ESState]:
    """A generation key -> (member keys (N, 2), population (N, P), state). Shared by both paths."""
    key_ask, key_members = jax.random.split(key)
    population, state = strategy.ask(key_ask, state, params)
    return member_keys(key_members, strategy.population_size), population, state


def make_ask_tell_fns(strategy: OpenAIES) -> tuple[Callable, Callable]:
    """Jitted pieces for a host-side evaluator, with the fused path's maths.

    ask_fn(key, state, params) -> (keys (N, 2), population (N, P), state)
    tell_fn(population, fitness (N,), state, params) -> (state, metrics)
    """
    ask_fn = jax.jit(lambda key, state, params: ask_generation(strategy, key, state, params))
    tell_fn = jax.jit(strategy.tell)
    return ask_fn, tell_fn


def _generation_body(strategy: OpenAIES, evaluate_fn: EvaluateFn, mesh: Mesh | None) -> Callable:
    def generation(key: jax.Array, state: ESState, params: ESParams) -> tuple[ESState, dict]:
        keys, population, state = ask_generation(strategy, key, state, params)
        if mesh is not None:
            keys, population = distributed.shard_population((keys, population), mesh)
        fitness, aux = evaluate_fn(keys, population)
        state, metrics = strategy.tell(population, jnp.asarray(fitness, jnp.float32), state, params)
        return state, {**metrics, "eval": aux}

    return generation


def make_generation_fn(strategy: OpenAIES, evaluate_fn: EvaluateFn, mesh: Mesh | None = None) -> Callable:
    """One jitted generation: generation(key, state, params) -> (state, metrics).

    evaluate_fn: pure and jittable (see the module docstring). mesh: a 1-D mesh from
    `distributed.make_mesh()`; the population's leading axis is then sharded over its devices, so
    evaluate_fn runs data-parallel, and the state stays replicated. metrics: the strategy's
    scalars plus metrics['eval'] = evaluate_fn's aux.
    """
    body = _generation_body(strategy, evaluate_fn, mesh)
    return _jit_on_mesh(body, strategy, mesh)


def make_multi_generation_fn(strategy: OpenAIES, evaluate_fn: EvaluateFn, num_generations: int, mesh: Mesh | None = None) -> Callable:
    """num_generations fused generations in one jitted lax.scan.

    multi(key, state, params) -> (state, metrics stacked on a leading (num_generations,) axis);
    equal to calling `make_generation_fn`'s generation with each of jax.random.split(key, num_generations).
    """
    if num_generations < 1:
        raise ValueError(f"make_multi_generation_fn: num_generations must be >= 1, got {num_generations}")
    body = _generation_body(strategy, evaluate_fn, mesh)

    def multi(key: jax.Array, state: ESState, params: ESParams) -> tuple[ESState, dict]:
        def step(state: ESState, key_generation: jax.Array) -> tuple[ESState, dict]:
            return body(key_generation, state, params)

        return jax.lax.scan(step, state, jax.random.split(key, num_generations))

    return _jit_on_mesh(multi, strategy, mesh)


def _jit_on_mesh(fn: Callable, strategy: OpenAIES, mesh: Mesh | None) -> Callable:
    """jit(fn); with a mesh, the inputs are first replicated over it (a no-op once they are). Either way the
    result has jit's `lower(key, state, params)`, so a caller can compile ahead of the first call
    (`.lower(...).compile()`; the call then reuses that executable)."""
    if mesh is None:
        return jax.jit(fn)
    distributed.check_divisible(strategy.population_size, mesh.size, 1)
    replicated = distributed.replicated_sharding(mesh)
    jitted = jax.jit(fn, out_shardings=(replicated, None))
    run = lambda key, state, params: jitted(*jax.device_put((key, state, params), replicated))  # noqa: E731
    run.lower = lambda key, state, params: jitted.lower(*jax.device_put((key, state, params), replicated))
    return run


def make_split_generation_fn(strategy: OpenAIES, evaluate_fn: Callable, *, jit_evaluate: bool = True, mesh: Mesh | None = None) -> Callable:
    """A generation run as jitted ask -> this process's evaluate -> fitness gather -> jitted tell.

    generation(key, state, params) -> (state, metrics); same maths as
    `generation.make_generation_fn`, and the same result on any number of processes.
    evaluate_fn(keys (n, 2), population (n, P)) -> (fitness (n,), aux) sees only this process's
    n = N / num_processes members. jit_evaluate: True for a jittable evaluate_fn (sharded over
    `mesh`, default all local devices); False for a host evaluator, which then gets numpy arrays.
    metrics['eval'] is the whole population's aux, members in order (each process's share gathered), so
    every process records, and decides stage changes from, the same numbers.
    """
    ask_fn, tell_fn = make_ask_tell_fns(strategy)
    num_processes = jax.process_count()
    if jit_evaluate:
        mesh = distributed.make_mesh() if mesh is None else mesh
        distributed.check_divisible(strategy.population_size, mesh.size, num_processes)
        sharding = distributed.population_sharding(mesh)
        jitted_evaluate = jax.jit(evaluate_fn)
        evaluate = lambda keys, population: jitted_evaluate(*jax.device_put((keys, population), sharding))  # noqa: E731
    else:
        distributed.check_divisible(strategy.population_size, 1, num_processes)
        evaluate = lambda keys, population: evaluate_fn(np.asarray(keys), np.asarray(population))  # noqa: E731

    def generation(key: jax.Array, state: ESState, params: ESParams) -> tuple[ESState, dict]:
        keys, population, state = ask_fn(key, state, params)
        local_keys, local_population = distributed.process_slice((keys, population))
        local_fitness, aux = evaluate(local_keys, local_population)
        fitness = distributed.gather_members(np.asarray(local_fitness, np.float32))
        if num_processes > 1:
            aux = distributed.gather_members(jax.tree.map(np.asarray, aux))
        state, metrics = tell_fn(population, fitness, state, params)
        return state, {**metrics, "eval": aux}

    return generation
