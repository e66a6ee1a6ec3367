"""Evolution Strategies over a flat float32 parameter vector; knows nothing about robots.

    strategy, params = make_es(cfg.es, num_params)
    state = strategy.init(mean, params)
    generation = make_generation_fn(strategy, evaluate_fn, mesh=distributed.make_mesh())
    for key_generation in jax.random.split(key, num_generations):
        state, metrics = generation(key_generation, state, params)

Fitness is maximised; `shaping` holds the only sign flip.
"""

from hzd_mjx.es import distributed, shaping
from hzd_mjx.es.generation import (
    ask_generation,
    make_ask_tell_fns,
    make_generation_fn,
    make_multi_generation_fn,
    make_split_generation_fn,
    member_keys,
)
from hzd_mjx.es.openai_es import (
    ESParams,
    ESState,
    LegacyESState,
    OpenAIES,
    make_es,
    make_params,
    make_policy_es,
    make_schedule,
)
from hzd_mjx.es.shaping import centered_ranks, fitness_from_returns, loss_weights

__all__ = [
    "ESParams",
    "ESState",
    "LegacyESState",
    "OpenAIES",
    "ask_generation",
    "centered_ranks",
    "distributed",
    "fitness_from_returns",
    "loss_weights",
    "make_ask_tell_fns",
    "make_es",
    "make_generation_fn",
    "make_multi_generation_fn",
    "make_params",
    "make_policy_es",
    "make_schedule",
    "make_split_generation_fn",
    "member_keys",
    "shaping",
]
