"""The ES training loop: backend + policy + OpenAI-ES, generations, metrics, checkpoints.

    trainer = Trainer(config, run_dir)          # builds backend, policy, ES; restores with resume=True
    trainer.run()                                # trains to config.train.num_generations

With `train.stages` the run moves through its stages (`curriculum`): at a change the stage's resolved
config (`config.stage_config`) replaces the current one, the backend is rebuilt where the physics, task or
policy settings changed, the ES state (mean, optimizer moments) is kept, and es.sigma / es.learning_rate
set by the stage restart their schedules. With `train.gate_every` the paper's gate suite runs on the
checkpoints in a second process (`gates`), keeping the best as RUN_DIR/best/.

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
from hzd_mjx import curriculum, es
from hzd_mjx import gates as gates_lib
from hzd_mjx.backends import make_backend, resolve_backend
from hzd_mjx.config import Config
from hzd_mjx.es import distributed
from hzd_mjx.hzd.policy import make_policy
from hzd_mjx.rundir import CONFIG_FILE, METRICS_FILE
from hzd_mjx.task import core

# Settings the backend is built from: a stage that changes any of them gets a new backend.
_BACKEND_SECTIONS = ("env", "reward", "controller", "policy")
_BACKEND_SETTINGS = ("es.population_size", "es.episodes_per_member", "train.num_threads", "train.native_tick")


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
                 log_fn: Callable[[dict], None] | None = None, gate_runner: gates_lib.GateRunner | None = None):
        """config: the run's base config (its train.stages, if any, are applied stage by stage; `self.config`
        is the current stage's). gate_runner: runs the gates when train.gate_every > 0 (default: a
        `gates.GateRunner` of run_dir)."""
        self.base_config = config
        self.stages = config.train.stages
        self.run_dir = pathlib.Path(run_dir)
        self.backend_name = resolve_backend(config.train.backend)
        self.is_writer = jax.process_index() == 0
        self.log_fn = log_fn
        self.gate_runner = gate_runner
        self.config: Config | None = None
        self.backend = None
        self.generation_fn = None
        self.progress = curriculum.StageProgress()
        self._configure(self.stage_config(0))

        key = jax.random.PRNGKey(config.train.seed)
        key_init, self.key = jax.random.split(key)
        mean = self._initial_mean(key_init)
        self.state = {"es": self.strategy.init(mean, self.es_params), "key": self.key}
        if resume:
            self.state, saved_config, metadata = self.manager.restore_latest(template=self.state, num_params=self.policy.num_params)
            self.key = self.state["key"]
            print(f"resumed from generation {metadata['generation']} in {self.run_dir}")
            self.progress = curriculum.from_metadata(metadata)
            if self.progress.index >= max(len(self.stages), 1):
                raise config_lib.ConfigError(f"config: --resume: the checkpoint is in stage {self.progress.index + 1}, "
                                             f"train.stages has {len(self.stages)}")
            if self.progress.index:
                self._configure(self.stage_config(self.progress.index))
            initial = self.strategy.init(self.state["es"].mean, self.es_params)  # the schedules as this config starts them
            restarted = self._restart_schedules(self.state["es"], initial, saved_config.get("es", {}))
            self.state = {**self.state, "es": restarted}
            if self.generation < config.train.num_generations:
                self._advance(self.generation)  # a stage that ended at the checkpoint moves on, as it did there
        if self.stages and not resume:
            print(curriculum.describe(self.stages, self.progress, 1))
        self._stop_requested = False
        self.stop_reason: str | None = None

    def stage_config(self, index: int) -> Config:
        """The resolved config of stage `index` (the base config when there are no stages)."""
        return config_lib.stage_config(self.base_config, index) if self.stages else self.base_config

    @property
    def stage(self) -> config_lib.StageConfig | None:
        return self.stages[self.progress.index] if self.stages else None

    def _configure(self, config: Config) -> None:
        """Makes `config` the current one: ES and checkpoint settings now, the backend (lazily) if its settings changed."""
        distributed.check_divisible(config.es.population_size, jax.local_device_count() if self.backend_name == "mjx" else 1,
                                    jax.process_count())
        previous, self.config = self.config, config
        if previous is None or _backend_settings(previous) != _backend_settings(config):
            self.backend = None
        self.generation_fn = None
        self.policy = make_policy(config.policy)
        self.strategy, self.es_params = es.make_policy_es(config.es, self.policy)
        self.manager = checkpoint_lib.CheckpointManager(self.run_dir, keep=config.train.keep_checkpoints)

    def _ensure_built(self, key: jax.Array) -> float:
        """Builds the backend and the generation program where they are missing; returns the seconds spent
        compiling a fused program (MJX: compiled ahead of its first call, so that no generation's wall time
        or samples/s includes it), 0.0 when nothing was compiled."""
        if self.backend is None:
            local_members = self.config.es.population_size // jax.process_count()
            self.backend = make_backend(self.config, self.backend_name, num_envs=local_members * self.config.es.episodes_per_member)
        if self.generation_fn is not None:
            return 0.0
        self.generation_fn = self._make_generation_fn()
        if not hasattr(self.generation_fn, "lower"):
            return 0.0
        start = time.perf_counter()
        self.generation_fn.lower(key, self.state["es"], self.es_params).compile()
        return time.perf_counter() - start

    def _advance(self, generation: int) -> None:
        """Moves on to the next stage(s) while the current one is over after `generation`."""
        while True:
            progress, reason = curriculum.next_stage(self.stages, self.progress, generation)
            if reason is None:
                return
            previous, previous_stage = self.config, self.stage
            self.progress = progress
            self._configure(self.stage_config(progress.index))
            print(curriculum.describe(self.stages, progress, generation + 1, reason), flush=True)
            initial = self.strategy.init(self.state["es"].mean, self.es_params)
            force = {key.split(".", 1)[1] for key in self.stage.override_keys if key in ("es.sigma", "es.learning_rate")}
            restarted = self._restart_schedules(self.state["es"], initial, config_lib.to_dict(previous)["es"], force,
                                                source=f"in stage {previous_stage.name!r}")
            self.state = {**self.state, "es": restarted}

    def _restart_schedules(self, es_state, initial, saved: dict, force: set[str] | frozenset[str] = frozenset(),
                           source: str = "in the checkpoint's config"):
        """A resumed run carries its sigma and learning rate in the ES state (they decay with it). Where the
        config now sets es.sigma or es.learning_rate to other than the checkpoint was trained under (an
        override), or a new stage sets them (`force`), that schedule restarts where a fresh run starts it
        (`initial`, the state `strategy.init` made from this config); otherwise it continues where it stood."""
        changes = {}
        for name in ("sigma", "learning_rate"):
            wanted = float(getattr(self.config.es, name))
            if name in force or (name in saved and not np.isclose(float(saved[name]), wanted, rtol=1e-6, atol=0.0)):
                changes[name] = getattr(initial, name)
                was = f"{float(saved[name]):g} {source}" if name in saved else source
                print(f"es.{name}: {was}, now {wanted:g}: the schedule "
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
        """Runs one generation; returns its metrics as plain numbers. `wall_s` and `samples_per_s` time the
        generation alone; `compile_s` is the time spent compiling its program first (0.0 when it was built already)."""
        generation = self.generation
        key = self.generation_key(generation)
        compile_s = self._ensure_built(key)
        start = time.perf_counter()
        es_state, metrics = self.generation_fn(key, self.state["es"], self.es_params)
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
            compile_s=compile_s,
        )
        for name, value in zip(core.TASK_TERMS, aux["terms"].mean(axis=0)):
            record[f"reward/{name}"] = float(value)
        record["mean_episode_s"] = curriculum.mean_episode_s(record, self.config)
        if self.stages:
            record.update(stage_index=self.progress.index, stage_name=self.stage.name)
            self.progress = curriculum.record_generation(self.stage, self.progress, record["mean_episode_s"])
        return record

    def save(self, record: dict | None = None) -> pathlib.Path | None:
        if not self.is_writer:
            return None
        es_state = self.state["es"]
        metadata = {"best_return": float(es_state.best_fitness), "backend": self.backend_name,
                    **curriculum.to_metadata(self.progress)}
        if record is not None:
            metadata["mean_return"] = record["mean_return"]
        return self.manager.save(self.generation, self.state, es_state.mean, config_lib.to_dict(self.config), metadata)

    def request_stop(self, *_: Any) -> None:
        if self._stop_requested:
            raise KeyboardInterrupt
        self._stop_requested = True
        print("\nstop requested: finishing this generation, then saving a checkpoint (again to abort)")

    def run(self, progress: bool = True) -> list[dict]:
        """Trains to config.train.num_generations through the stages, checkpointing every N, at gates, on
        SIGINT/SIGTERM and at the end; with train.stop_when: paper_suite it ends at the first gate that passes."""
        cfg = self.base_config.train
        records: list[dict] = []
        if self.is_writer:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            config_lib.save_config(self.base_config, self.run_dir / CONFIG_FILE)
        writer = _MetricsWriter(self.run_dir) if self.is_writer else None
        runner = None
        gating = any(self.stage_config(i).train.gate_every > 0 for i in range(max(len(self.stages), 1)))
        if self.is_writer and gating:
            runner = (self.gate_runner if self.gate_runner is not None
                      else gates_lib.GateRunner(self.run_dir, timeout_s=cfg.gate_timeout_s))
        previous = {sig: signal.signal(sig, self.request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
        # An ETA only where the run's length is known: a run that stops at a passing gate has none.
        total = cfg.num_generations if cfg.stop_when == "never" else None
        bar = _progress(total, self.generation, enabled=progress and self.is_writer)
        finished_cleanly = False
        try:
            while self.generation < cfg.num_generations and not self._stop_requested and self.stop_reason is None:
                record = self.step()
                records.append(record)
                if writer is not None:
                    writer.write(record)
                generation = record["generation"]
                gate_every = self.config.train.gate_every  # the current stage's
                gate_due = runner is not None and gate_every > 0 and generation % gate_every == 0
                path = None
                if generation % self.config.train.checkpoint_every == 0 or self._stop_requested or gate_due:
                    path = self.save(record)
                if gate_due and path is not None:
                    self._gate_results(runner.submit(path, generation), writer)
                elif runner is not None:
                    self._gate_results(runner.poll(), writer)
                if self.log_fn is not None:
                    self.log_fn({**record, "gate": runner.status()} if runner is not None else record)
                bar.update(1)
                bar.set_postfix(**self._postfix(record, runner))
                if self.generation < cfg.num_generations and not self._stop_requested and self.stop_reason is None:
                    self._advance(self.generation)
            path = self.save(records[-1] if records else None)
            if runner is not None:
                if self.stop_reason is None and not self._stop_requested and path is not None:
                    self._gate_results(runner.submit(path, self.generation), writer)
                # Interrupted (Ctrl-C, SIGTERM): the running gate is stopped, not waited for.
                self._gate_results(runner.finish(wait=not self._stop_requested), writer)
                line = gates_lib.describe_best(self.run_dir, runner)
                if line:
                    print(line)
            finished_cleanly = True
        finally:
            bar.close()
            if runner is not None and not finished_cleanly:
                runner.finish(wait=False)
            if writer is not None:
                writer.close()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        return records

    def _postfix(self, record: dict, runner: gates_lib.GateRunner | None) -> dict[str, str]:
        """The progress line's fields: generation, mean and best return, mean episode (s), samples/s, the stage
        and what ends it, the last gate's result and the best gate so far."""
        postfix = dict(gen=str(record["generation"]), mean=f"{record['mean_return']:.1f}", best=f"{record['best_fitness']:.1f}",
                       len=f"{record['mean_episode_s']:.2f}s", sps=f"{record['samples_per_s']:.0f}")
        if self.stages:
            postfix["stage"] = (f"{self.progress.index + 1}/{len(self.stages)} {self.stage.name} "
                                f"{curriculum.condition(self.stage, self.progress)}")
        if runner is not None:
            postfix["gate"] = runner.status()
            if runner.best is not None:
                postfix["gate_best"] = f"{runner.best['num_pass']}/{runner.best['num_total']} (gen {runner.best['generation']})"
        return postfix

    def _gate_results(self, results: list[dict], writer: "_MetricsWriter | None") -> None:
        """Prints each finished gate; with train.stop_when: paper_suite the first that passes ends the run."""
        for result in results:
            if "error" in result:
                print(f"gate: generation {result['generation']}: failed to run ({result['error']}); training goes on", flush=True)
                continue
            print(f"gate: generation {result['generation']}: {result['num_pass']}/{result['num_total']} pass"
                  f"{' (best so far)' if result.get('best') else ''}, {result['wall_s']:.0f} s", flush=True)
            if writer is not None:
                writer.write_gate(result)
            if result["passed"] and self.base_config.train.stop_when == "paper_suite" and self.stop_reason is None:
                self.stop_reason = f"generation {result['generation']} passes the paper's gate suite"
                print(f"stop: {self.stop_reason} (train.stop_when: paper_suite)", flush=True)


def _backend_settings(config: Config) -> tuple:
    data = config_lib.to_dict(config)
    return (tuple(repr(data[section]) for section in _BACKEND_SECTIONS)
            + tuple(repr(data[key.split(".")[0]][key.split(".")[1]]) for key in _BACKEND_SETTINGS))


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
                if key != "generation" and isinstance(value, (int, float)):
                    self.tensorboard.add_scalar(key, value, record["generation"])

    def write_gate(self, result: dict) -> None:
        if self.tensorboard is not None:
            self.tensorboard.add_scalar("gate/num_pass", result["num_pass"], result["generation"])
            self.tensorboard.add_scalar("gate/passed", int(result["passed"]), result["generation"])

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


def _progress(total: int | None, initial: int, enabled: bool):
    """A tqdm bar (generation, returns, episode length, samples/s; an ETA when total is known), or nothing."""
    if not enabled:
        return _NoProgress()
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, unit="gen", dynamic_ncols=True)
