"""OpenAI-ES (Salimans et al. 2017) with antithetic pairs, centred ranks and optax AdamW.

evosax's split: `OpenAIES` holds fixed settings (sizes, the sigma and learning-rate schedules, Adam's
constants; static under jit), `ESParams` the traced hyperparameters, `ESState` what evolves (each
schedule's count: generations since it last restarted). All methods are pure, and all but
`from_legacy` jittable; fitness is maximised (see `es.shaping` for the one sign flip).

    strategy, params = make_es(cfg.es, num_params)
    state = strategy.init(mean, params)
    population, state = strategy.ask(key, state, params)      # (N, P)
    state, metrics = strategy.tell(population, fitness, state, params)
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax
from flax import struct

from hzd_mjx.config import ESConfig
from hzd_mjx.es import shaping


@struct.dataclass
class ESParams:
    """Traced hyperparameters (change them without recompiling)."""

    weight_decay: jax.Array  # () decoupled (AdamW) weight decay, per unit learning rate
    noise_scale: jax.Array  # (P,) or () per-parameter multiplier of sigma (1 everywhere by default)


@struct.dataclass
class ESState:
    """What evolves from one generation to the next."""

    mean: jax.Array  # (P,) float32 centre of the search distribution: the policy parameters
    # optax.inject_hyperparams(adamw) state: count, hyperparams {learning_rate, weight_decay} of the last
    # step, inner_state (Adam's count, mu (P,), nu (P,))
    opt_state: optax.OptState
    sigma_count: jax.Array  # () int32 generations since the sigma schedule (re)started; ask uses sigma_schedule(sigma_count)
    learning_rate_count: jax.Array  # () int32 generations since the learning-rate schedule (re)started
    generation: jax.Array  # () int32, generations told so far
    best_fitness: jax.Array  # () best member fitness seen so far (-inf before the first tell)
    best_member: jax.Array  # (P,) the member that scored best_fitness (the mean before any tell)


@struct.dataclass
class LegacyESState:
    """An older checkpoint layout of the ES state: the schedules' values where ESState has their counts.
    `OpenAIES.from_legacy` converts it."""

    mean: jax.Array  # (P,)
    opt_state: optax.OptState  # optax.adamw's state: (ScaleByAdamState(count, mu, nu), EmptyState(), EmptyState())
    sigma: jax.Array  # () noise std the next ask uses
    learning_rate: jax.Array  # () step size the next tell uses
    generation: jax.Array  # () int32
    best_fitness: jax.Array  # ()
    best_member: jax.Array  # (P,)


def make_schedule(init_value: float, decay: float, end_value: float) -> optax.Schedule:
    """value(count) = max(init_value * decay ** count, end_value) (optax.exponential_decay); decay in (0, 1],
    count: () int32 generations since the schedule started."""
    return optax.exponential_decay(init_value, transition_steps=1, decay_rate=decay, end_value=end_value if decay < 1 else None)


def _count_reaching(schedule: optax.Schedule, value: jax.Array, max_count: jax.Array) -> jax.Array:
    """The first count in [0, max_count] whose schedule value is nearest `value`: () int32."""
    counts = jnp.arange(int(max_count) + 1, dtype=jnp.int32)
    return jnp.argmin(jnp.abs(schedule(counts) - value)).astype(jnp.int32)


@dataclasses.dataclass(frozen=True)
class OpenAIES:
    """Fixed settings of OpenAI-ES. Members i and i + N/2 are mean + sigma eps_i and mean - sigma eps_i."""

    num_params: int  # P, length of the flat parameter vector
    population_size: int  # N, even
    sigma_schedule: optax.Schedule  # count -> noise std (parameter units), e.g. `make_schedule`
    learning_rate_schedule: optax.Schedule  # count -> AdamW step size
    adam_b1: float = 0.9
    adam_b2: float = 0.999
    adam_eps: float = 1e-8

    def __post_init__(self) -> None:
        if self.num_params < 1:
            raise ValueError(f"OpenAIES: num_params must be >= 1, got {self.num_params}")
        if self.population_size < 2 or self.population_size % 2:
            raise ValueError(f"OpenAIES: population_size must be an even number >= 2, got {self.population_size}")

    def optimizer(self, learning_rate: jax.Array, weight_decay: jax.Array) -> optax.GradientTransformation:
        """optax AdamW under optax.inject_hyperparams: learning_rate and weight_decay live in its state's
        hyperparams (set by `tell` every step), Adam's constants are fixed."""
        adamw = optax.inject_hyperparams(optax.adamw, static_args=("b1", "b2", "eps", "eps_root"))
        return adamw(learning_rate, b1=self.adam_b1, b2=self.adam_b2, eps=self.adam_eps, weight_decay=weight_decay)

    def init(self, mean: jax.Array, params: ESParams) -> ESState:
        """mean: (P,) initial parameter vector -> the state before the first generation."""
        mean = jnp.asarray(mean, jnp.float32)
        if mean.shape != (self.num_params,):
            raise ValueError(f"OpenAIES.init: expected mean of shape ({self.num_params},), got {mean.shape}")
        zero = jnp.zeros((), jnp.int32)
        return ESState(
            mean=mean,
            opt_state=self.optimizer(self.learning_rate_schedule(zero), params.weight_decay).init(mean),
            sigma_count=zero,
            learning_rate_count=zero,
            generation=zero,
            best_fitness=jnp.full((), -jnp.inf, jnp.float32),
            best_member=mean,
        )

    def sigma(self, state: ESState) -> jax.Array:
        """() the noise std the next ask uses."""
        return self.sigma_schedule(state.sigma_count)

    def learning_rate(self, state: ESState) -> jax.Array:
        """() the step size the next tell uses."""
        return self.learning_rate_schedule(state.learning_rate_count)

    def restart(self, state: ESState, sigma: bool = False, learning_rate: bool = False) -> ESState:
        """The state with the chosen schedules back at count 0 (their initial values); nothing else changes."""
        zero = jnp.zeros((), jnp.int32)
        return state.replace(sigma_count=zero if sigma else state.sigma_count,
                             learning_rate_count=zero if learning_rate else state.learning_rate_count)

    def from_legacy(self, legacy: LegacyESState, params: ESParams) -> ESState:
        """A LegacyESState -> the ESState that goes on from it: the same mean, Adam moments and best member, each
        schedule's count the first in [0, generation] whose value is nearest the stored one (0 for a constant).
        Host code (the count range depends on the generation), not jittable."""
        opt_state = self.optimizer(legacy.learning_rate, params.weight_decay).init(legacy.mean)
        opt_state = opt_state._replace(count=legacy.opt_state[0].count, inner_state=legacy.opt_state)
        return ESState(
            mean=legacy.mean,
            opt_state=opt_state,
            sigma_count=_count_reaching(self.sigma_schedule, legacy.sigma, legacy.generation),
            learning_rate_count=_count_reaching(self.learning_rate_schedule, legacy.learning_rate, legacy.generation),
            generation=legacy.generation,
            best_fitness=legacy.best_fitness,
            best_member=legacy.best_member,
        )

    def legacy_template(self) -> LegacyESState:
        """A LegacyESState of this strategy's shapes, to restore an older checkpoint into."""
        mean = jnp.zeros((self.num_params,), jnp.float32)
        scalar = jnp.zeros((), jnp.float32)
        return LegacyESState(mean=mean, opt_state=optax.adamw(0.0).init(mean), sigma=scalar, learning_rate=scalar,
                             generation=jnp.zeros((), jnp.int32), best_fitness=scalar, best_member=mean)

    def ask(self, key: jax.Array, state: ESState, params: ESParams) -> tuple[jax.Array, ESState]:
        """Samples the antithetic population (N, P) around state.mean; the state is returned unchanged."""
        eps = jax.random.normal(key, (self.population_size // 2, self.num_params), jnp.float32)
        eps = jnp.concatenate([eps, -eps], axis=0)
        return state.mean + (self.sigma(state) * params.noise_scale) * eps, state

    def tell(self, population: jax.Array, fitness: jax.Array, state: ESState, params: ESParams) -> tuple[ESState, dict[str, jax.Array]]:
        """One AdamW step on the ES gradient estimate at the schedules' learning rate; the schedules advance.

        population: (N, P) exactly as returned by `ask` for this state. fitness: (N,), maximised.
        Returns the new state and scalar metrics (fitness statistics, sigma and learning rate used,
        gradient and update norms).
        """
        n, p = self.population_size, self.num_params
        if population.shape != (n, p):
            raise ValueError(f"OpenAIES.tell: expected population of shape ({n}, {p}), got {population.shape}")
        if fitness.shape != (n,):
            raise ValueError(f"OpenAIES.tell: expected fitness of shape ({n},), got {fitness.shape}")
        fitness = jnp.asarray(fitness, jnp.float32)
        sigma_used, learning_rate = self.sigma(state), self.learning_rate(state)
        sigma = sigma_used * params.noise_scale  # () or (P,): each parameter's noise std
        eps = (population - state.mean) / sigma
        # Salimans et al. (2017): g_j = (1 / (N sigma_j)) sum_i w_i eps_ij, here of the loss -fitness.
        grad = shaping.loss_weights(fitness) @ eps / (n * sigma)
        hyperparams = {**state.opt_state.hyperparams, "learning_rate": learning_rate, "weight_decay": params.weight_decay}
        updates, opt_state = self.optimizer(learning_rate, params.weight_decay).update(
            grad, state.opt_state._replace(hyperparams=hyperparams), state.mean)
        mean = optax.apply_updates(state.mean, updates)

        finite = jnp.isfinite(fitness)
        safe = jnp.where(finite, fitness, -jnp.inf)
        best = jnp.argmax(safe)
        improved = safe[best] > state.best_fitness
        num_finite = jnp.maximum(jnp.sum(finite), 1)
        fitness_mean = jnp.sum(jnp.where(finite, fitness, 0.0)) / num_finite
        fitness_var = jnp.sum(jnp.where(finite, (fitness - fitness_mean) ** 2, 0.0)) / num_finite
        new_state = state.replace(
            mean=mean,
            opt_state=opt_state,
            sigma_count=state.sigma_count + 1,
            learning_rate_count=state.learning_rate_count + 1,
            generation=state.generation + 1,
            best_fitness=jnp.where(improved, safe[best], state.best_fitness),
            best_member=jnp.where(improved, population[best], state.best_member),
        )
        metrics = {
            "generation": new_state.generation,
            "fitness_mean": fitness_mean,
            "fitness_std": jnp.sqrt(fitness_var),
            "fitness_max": jnp.max(safe),
            "fitness_min": jnp.min(jnp.where(finite, fitness, jnp.inf)),
            "num_nonfinite": n - jnp.sum(finite),
            "best_fitness": new_state.best_fitness,
            "sigma": sigma_used,
            "learning_rate": learning_rate,
            "grad_norm": jnp.linalg.norm(grad),
            "update_norm": jnp.linalg.norm(updates),
            "mean_norm": jnp.linalg.norm(mean),
        }
        return new_state, metrics


def make_params(cfg: ESConfig, noise_scale: jax.Array | None = None) -> ESParams:
    """The traced hyperparameters of an ESConfig; noise_scale (P,) multiplies sigma per parameter
    (e.g. `policy.noise_scale`), None for 1 everywhere."""
    f32 = lambda value: jnp.asarray(value, jnp.float32)  # noqa: E731
    return ESParams(weight_decay=f32(cfg.weight_decay), noise_scale=f32(1.0 if noise_scale is None else noise_scale))


def make_es(cfg: ESConfig, num_params: int, noise_scale: jax.Array | None = None) -> tuple[OpenAIES, ESParams]:
    """An OpenAI-ES over a flat (num_params,) vector, configured by `cfg` (validated first).

    noise_scale: optional (num_params,) per-parameter multiplier of sigma.
    """
    cfg.check()
    if noise_scale is not None and jnp.shape(noise_scale) != (num_params,):
        raise ValueError(f"make_es: noise_scale must have shape ({num_params},), got {jnp.shape(noise_scale)}")
    strategy = OpenAIES(num_params=num_params, population_size=cfg.population_size,
                        sigma_schedule=make_schedule(cfg.sigma, cfg.sigma_decay, cfg.sigma_min),
                        learning_rate_schedule=make_schedule(cfg.learning_rate, cfg.learning_rate_decay, cfg.learning_rate_min))
    return strategy, make_params(cfg, noise_scale)


def make_policy_es(cfg: ESConfig, policy) -> tuple[OpenAIES, ESParams]:
    """`make_es` over a policy's flat parameters (`policy.num_params`), with the per-parameter noise scale
    that `cfg.output_bias_sigma_scale` asks of it (`policy.noise_scale`)."""
    return make_es(cfg, policy.num_params, policy.noise_scale(cfg.output_bias_sigma_scale))
