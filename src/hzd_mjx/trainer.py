"""The ES training loop: backend + policy + OpenAI-ES, generations, metrics, checkpoints.

    trainer = Trainer(config, run_dir)          # builds backend, policy, ES; restores with resume=True
    trainer.run()                                # trains to config.train.num_generations

On the MJX backend one generation (ask -> rollouts -> tell) is ONE jitted program; on the native
backend the same jitted ask and tell run around the threaded native rollouts. Several processes
(`es.distributed.initialize`) each evaluate their contiguous share of the population and all run the
identical update. The host only wraps whole generations: progress, logging, checkpoints.
"""

from __future__ import annotations

import json
import pathlib
import signal
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from hzd_mjx import checkpoint as checkpoint_lib
from hzd_mjx import config as config_lib
from hzd_mjx import es
from hzd_mjx.backends import make_backend, resolve_backend
from hzd_mjx.config import Config
from hzd_mjx.es import distributed
from hzd_mjx.task import core

METRICS_FILE = "metrics.jsonl"
CONFIG_FILE = "config.yaml"


def episode_keys(keys: jax.Array, episodes: int) -> jax.Array:
    """(n, 2) member keys -> (n * episodes, 2): episode e of every member from fold_in(key, e).

    Members that share a key (an antithetic pair) share every episode's key too.
    """
    if episodes == 1:
        return keys
    folded = jax.vmap(lambda e: jax.vmap(lambda k: jax.random.fold_in(k, e))(keys))(jnp.arange(episodes))
    return folded.reshape(-1, keys.shape[-1])


def _summarise(result, episodes: int) -> tuple[jax.Array, dict]:
    """Per-member fitness and aux from rollout results ordered (episode, member)."""
    returns = result.total_return.reshape(episodes, -1).T  # (n, E)
    aux = {
        "return": returns.mean(axis=1),
        "length_steps": result.length_steps.reshape(episodes, -1).mean(axis=0),
        "terms": result.terms.reshape(episodes, -1, result.terms.shape[-1]).mean(axis=0),
        "diverged": result.diverged.reshape(episodes, -1).any(axis=0),
    }
    return es.fitness_from_returns(returns), aux


class Trainer:
    """One training run in one run directory."""

    def __init__(self, config: Config, run_dir: str | pathlib.Path, resume: bool = False,
                 log_fn: Callable[[dict], None] | None = None):
        self.config = config
        self.run_dir = pathlib.Path(run_dir)
        self.backend_name = resolve_backend(config.train.backend)
        self.is_writer = jax.process_index() == 0
        self.log_fn = log_fn
        num_processes = jax.process_count()
        num_devices = jax.local_device_count() if self.backend_name == "mjx" else 1
        distributed.check_divisible(config.es.population_size, num_devices, num_processes)

        local_members = config.es.population_size // num_processes
        self.backend = make_backend(config, self.backend_name, num_envs=local_members * config.es.episodes_per_member)
        self.policy = self.backend.task.policy
        self.strategy, self.es_params = es.make_policy_es(config.es, self.policy)
        self.generation_fn = self._make_generation_fn()
        self.manager = checkpoint_lib.CheckpointManager(self.run_dir, keep=config.train.keep_checkpoints)

        key = jax.random.PRNGKey(config.train.seed)
        key_init, self.key = jax.random.split(key)
        mean = self._initial_mean(key_init)
        self.state = {"es": self.strategy.init(mean, self.es_params), "key": self.key}
        if resume:
            initial = self.state["es"]  # the schedules as this config starts them
            self.state, saved_config, metadata = self.manager.restore_latest(template=self.state, num_params=self.policy.num_params)
            self.key = self.state["key"]
            print(f"resumed from generation {metadata['generation']} in {self.run_dir}")
            restarted = self._restart_schedules(self.state["es"], initial, saved_config.get("es", {}))
            self.state = {**self.state, "es": restarted}
        self._stop_requested = False

    def _restart_schedules(self, es_state, initial, saved: dict):
        """A resumed run carries its sigma and learning rate in the ES state (they decay with it). Where the
        config now sets es.sigma or es.learning_rate to other than the checkpoint was trained under (an
        override), that schedule restarts where a fresh run starts it (`initial`, the state `strategy.init`
        made from this config); otherwise it continues where it stood."""
        changes = {}
        for name in ("sigma", "learning_rate"):
            wanted = float(getattr(self.config.es, name))
            if name in saved and not np.isclose(float(saved[name]), wanted, rtol=1e-6, atol=0.0):
                changes[name] = getattr(initial, name)
                print(f"es.{name}: {float(saved[name]):g} in the checkpoint's config, now {wanted:g}: the schedule "
                      f"restarts at {wanted:g} (the state had {float(getattr(es_state, name)):g})")
        return es_state.replace(**changes)

    # -----------------------------------------------------------------------------------------
    def _initial_mean(self, key: jax.Array) -> jax.Array:
        path = self.config.train.init_params
        if not path:
            return self.policy.init(key)
        mean, _, metadata = checkpoint_lib.load_params(path)
        if mean.shape != (self.policy.num_params,):
            raise config_lib.ConfigError(f"config: train.init_params: {path} holds {mean.shape[0]} parameters, "
                                         f"the policy has {self.policy.num_params}")
        print(f"warm start from {path} (generation {metadata['generation']})")
        return jnp.asarray(mean)

    def _make_generation_fn(self) -> Callable:
        episodes = self.config.es.episodes_per_member
        if self.backend_name == "mjx":
            rollout_fn = self.backend.rollout_fn

            def evaluate_fn(keys, population):
                keys_all = episode_keys(keys, episodes)
                population_all = jnp.tile(population, (episodes, 1))
                return _summarise(rollout_fn(population_all, keys_all), episodes)

            if jax.process_count() == 1:
                return es.make_generation_fn(self.strategy, evaluate_fn, mesh=distributed.make_mesh())
            return es.make_split_generation_fn(self.strategy, evaluate_fn, jit_evaluate=True)

        backend = self.backend

        def host_evaluate(keys, population):
            keys_all = episode_keys(jnp.asarray(keys), episodes)
            population_all = np.tile(population, (episodes, 1))
            result = backend.evaluate(population_all, keys_all)
            fitness, aux = _summarise(jax.tree.map(np.asarray, result), episodes)
            return np.asarray(fitness), jax.tree.map(np.asarray, aux)

        return es.make_split_generation_fn(self.strategy, host_evaluate, jit_evaluate=False)

    @property
    def generation(self) -> int:
        return int(self.state["es"].generation)

    def generation_key(self, generation: int) -> jax.Array:
        """Fresh, reproducible keys every generation: fold_in(run key, generation)."""
        return jax.random.fold_in(self.key, generation)

    def step(self) -> dict:
        """Runs one generation; returns its metrics as plain numbers."""
        start = time.perf_counter()
        generation = self.generation
        es_state, metrics = self.generation_fn(self.generation_key(generation), self.state["es"], self.es_params)
        jax.block_until_ready(es_state.mean)
        self.state = {"es": es_state, "key": self.key}
        wall_s = time.perf_counter() - start
        aux = jax.tree.map(np.asarray, metrics.pop("eval"))
        samples = float(aux["length_steps"].sum()) * self.config.es.episodes_per_member * jax.process_count()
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
        )
        for name, value in zip(core.TASK_TERMS, aux["terms"].mean(axis=0)):
            record[f"reward/{name}"] = float(value)
        return record

    def save(self, record: dict | None = None) -> pathlib.Path | None:
        if not self.is_writer:
            return None
        es_state = self.state["es"]
        metadata = {"best_return": float(es_state.best_fitness), "backend": self.backend_name}
        if record is not None:
            metadata["mean_return"] = record["mean_return"]
        return self.manager.save(self.generation, self.state, es_state.mean, config_lib.to_dict(self.config), metadata)

    def request_stop(self, *_: Any) -> None:
        if self._stop_requested:
            raise KeyboardInterrupt
        self._stop_requested = True
        print("\nstop requested: finishing this generation, then saving a checkpoint (again to abort)")

    def run(self, progress: bool = True) -> list[dict]:
        """Trains to config.train.num_generations, checkpointing every N, on SIGINT/SIGTERM and at the end."""
        cfg = self.config.train
        records: list[dict] = []
        if self.is_writer:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            config_lib.save_config(self.config, self.run_dir / CONFIG_FILE)
        writer = _MetricsWriter(self.run_dir) if self.is_writer else None
        previous = {sig: signal.signal(sig, self.request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
        bar = _progress(cfg.num_generations, self.generation, enabled=progress and self.is_writer)
        try:
            while self.generation < cfg.num_generations and not self._stop_requested:
                record = self.step()
                records.append(record)
                if writer is not None:
                    writer.write(record)
                if self.log_fn is not None:
                    self.log_fn(record)
                bar.update(1)
                bar.set_postfix(gen=record["generation"], mean=f"{record['mean_return']:.1f}",
                                best=f"{record['best_fitness']:.1f}", len=f"{record['mean_length_steps']:.0f}",
                                sps=f"{record['samples_per_s']:.0f}")
                if self.generation % cfg.checkpoint_every == 0 or self._stop_requested:
                    self.save(record)
            self.save(records[-1] if records else None)
        finally:
            bar.close()
            if writer is not None:
                writer.close()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        return records


class _MetricsWriter:
    """metrics.jsonl (one JSON object per generation) and TensorBoard scalars in run_dir/tensorboard."""

    def __init__(self, run_dir: pathlib.Path):
        self.file = open(run_dir / METRICS_FILE, "a")
        try:
            from tensorboardX import SummaryWriter

            self.tensorboard = SummaryWriter(str(run_dir / "tensorboard"))
        except ImportError:  # pragma: no cover - tensorboardX is a dependency
            self.tensorboard = None

    def write(self, record: dict) -> None:
        self.file.write(json.dumps(record) + "\n")
        self.file.flush()
        if self.tensorboard is not None:
            for key, value in record.items():
                if key != "generation":
                    self.tensorboard.add_scalar(key, value, record["generation"])

    def close(self) -> None:
        self.file.close()
        if self.tensorboard is not None:
            self.tensorboard.close()


class _NoProgress:
    def update(self, n: int) -> None:
        pass

    def set_postfix(self, **values: Any) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, initial: int, enabled: bool):
    """A tqdm bar (generation, returns, episode length, samples/s, ETA), or nothing."""
    if not enabled:
        return _NoProgress()
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, unit="gen", dynamic_ncols=True)


def read_metrics(run_dir: str | pathlib.Path) -> list[dict]:
    """The metrics records of a run directory, in generation order (later lines win on resume).

    Raises ValueError naming the file and line if a line is not a JSON record with a generation.
    """
    path = pathlib.Path(run_dir) / METRICS_FILE
    if not path.exists():
        return []
    by_generation = {}
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if line.strip():
            try:
                record = json.loads(line)
                by_generation[record["generation"]] = record
            except (ValueError, KeyError, TypeError):
                raise ValueError(f"{path}: line {number} is not a metrics record") from None
    return [by_generation[g] for g in sorted(by_generation)]
