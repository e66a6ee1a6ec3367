"""OpenAI-ES (Salimans et al. 2017) with antithetic pairs, centred ranks and optax AdamW.

evosax's split: `OpenAIES` holds fixed settings (sizes, Adam's constants; hashable, static under
jit), `ESParams` the traced hyperparameters, `ESState` what evolves. All methods are pure and
jittable; fitness is maximised (see `es.shaping` for the one sign flip).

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

    sigma_init: jax.Array  # () noise std of the first generation, parameter units
    sigma_decay: jax.Array  # () sigma *= decay after every generation
    sigma_min: jax.Array  # () floor of the decayed sigma
    learning_rate_init: jax.Array  # () Adam step size of the first generation
    learning_rate_decay: jax.Array  # () learning_rate *= decay after every generation
    learning_rate_min: jax.Array  # () floor of the decayed learning rate
    weight_decay: jax.Array  # () decoupled (AdamW) weight decay, per unit learning rate
    noise_scale: jax.Array  # (P,) or () per-parameter multiplier of sigma (1 everywhere by default)


@struct.dataclass
class ESState:
    """What evolves from one generation to the next."""

    mean: jax.Array  # (P,) float32 centre of the search distribution: the policy parameters
    opt_state: optax.OptState  # AdamW moments (count, mu (P,), nu (P,))
    sigma: jax.Array  # () noise std used by the next ask
    learning_rate: jax.Array  # () step size used by the next tell
    generation: jax.Array  # () int32, generations told so far
    best_fitness: jax.Array  # () best member fitness seen so far (-inf before the first tell)
    best_member: jax.Array  # (P,) the member that scored best_fitness (the mean before any tell)


@dataclasses.dataclass(frozen=True)
class OpenAIES:
    """Fixed settings of OpenAI-ES. Members i and i + N/2 are mean + sigma eps_i and mean - sigma eps_i."""

    num_params: int  # P, length of the flat parameter vector
    population_size: int  # N, even
    adam_b1: float = 0.9
    adam_b2: float = 0.999
    adam_eps: float = 1e-8

    def __post_init__(self) -> None:
        if self.num_params < 1:
            raise ValueError(f"OpenAIES: num_params must be >= 1, got {self.num_params}")
        if self.population_size < 2 or self.population_size % 2:
            raise ValueError(f"OpenAIES: population_size must be an even number >= 2, got {self.population_size}")

    def optimizer(self, learning_rate: jax.Array, weight_decay: jax.Array) -> optax.GradientTransformation:
        """optax AdamW with this step's (traced) learning rate and weight decay."""
        return optax.adamw(learning_rate, b1=self.adam_b1, b2=self.adam_b2, eps=self.adam_eps, weight_decay=weight_decay)

    def init(self, mean: jax.Array, params: ESParams) -> ESState:
        """mean: (P,) initial parameter vector -> the state before the first generation."""
        mean = jnp.asarray(mean, jnp.float32)
        if mean.shape != (self.num_params,):
            raise ValueError(f"OpenAIES.init: expected mean of shape ({self.num_params},), got {mean.shape}")
        return ESState(
            mean=mean,
            opt_state=self.optimizer(params.learning_rate_init, params.weight_decay).init(mean),
            sigma=jnp.asarray(params.sigma_init, jnp.float32),
            learning_rate=jnp.asarray(params.learning_rate_init, jnp.float32),
            generation=jnp.zeros((), jnp.int32),
            best_fitness=jnp.full((), -jnp.inf, jnp.float32),
            best_member=mean,
        )

    def ask(self, key: jax.Array, state: ESState, params: ESParams) -> tuple[jax.Array, ESState]:
        """Samples the antithetic population (N, P) around state.mean; the state is returned unchanged."""
        eps = jax.random.normal(key, (self.population_size // 2, self.num_params), jnp.float32)
        eps = jnp.concatenate([eps, -eps], axis=0)
        return state.mean + (state.sigma * params.noise_scale) * eps, state

    def tell(self, population: jax.Array, fitness: jax.Array, state: ESState, params: ESParams) -> tuple[ESState, dict[str, jax.Array]]:
        """One AdamW step on the ES gradient estimate, then sigma and learning-rate decay.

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
        sigma = state.sigma * params.noise_scale  # () or (P,): each parameter's noise std
        eps = (population - state.mean) / sigma
        # Salimans et al. (2017): g_j = (1 / (N sigma_j)) sum_i w_i eps_ij, here of the loss -fitness.
        grad = shaping.loss_weights(fitness) @ eps / (n * sigma)
        optimizer = self.optimizer(state.learning_rate, params.weight_decay)
        updates, opt_state = optimizer.update(grad, state.opt_state, state.mean)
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
            sigma=jnp.maximum(state.sigma * params.sigma_decay, params.sigma_min),
            learning_rate=jnp.maximum(state.learning_rate * params.learning_rate_decay, params.learning_rate_min),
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
            "sigma": state.sigma,
            "learning_rate": state.learning_rate,
            "grad_norm": jnp.linalg.norm(grad),
            "update_norm": jnp.linalg.norm(updates),
            "mean_norm": jnp.linalg.norm(mean),
        }
        return new_state, metrics


def make_params(cfg: ESConfig, noise_scale: jax.Array | None = None) -> ESParams:
    """The traced hyperparameters of an ESConfig; noise_scale (P,) multiplies sigma per parameter
    (e.g. `policy.noise_scale`), None for 1 everywhere."""
    f32 = lambda value: jnp.asarray(value, jnp.float32)  # noqa: E731
    return ESParams(
        sigma_init=f32(cfg.sigma),
        sigma_decay=f32(cfg.sigma_decay),
        sigma_min=f32(cfg.sigma_min),
        learning_rate_init=f32(cfg.learning_rate),
        learning_rate_decay=f32(cfg.learning_rate_decay),
        learning_rate_min=f32(cfg.learning_rate_min),
        weight_decay=f32(cfg.weight_decay),
        noise_scale=f32(1.0 if noise_scale is None else noise_scale),
    )


def make_es(cfg: ESConfig, num_params: int, noise_scale: jax.Array | None = None) -> tuple[OpenAIES, ESParams]:
    """An OpenAI-ES over a flat (num_params,) vector, configured by `cfg` (validated first).

    noise_scale: optional (num_params,) per-parameter multiplier of sigma.
    """
    cfg.check()
    if noise_scale is not None and jnp.shape(noise_scale) != (num_params,):
        raise ValueError(f"make_es: noise_scale must have shape ({num_params},), got {jnp.shape(noise_scale)}")
    return OpenAIES(num_params=num_params, population_size=cfg.population_size), make_params(cfg, noise_scale)


def make_policy_es(cfg: ESConfig, policy) -> tuple[OpenAIES, ESParams]:
    """`make_es` over a policy's flat parameters (`policy.num_params`), with the per-parameter noise scale
    that `cfg.output_bias_sigma_scale` asks of it (`policy.noise_scale`)."""
    return make_es(cfg, policy.num_params, policy.noise_scale(cfg.output_bias_sigma_scale))
