"""The ES training loop: backend + policy + OpenAI-ES, generations, metrics, checkpoints.

    trainer = Trainer(config, run_dir)          # builds backend, policy, ES; restores with resume=True
    trainer.run()                                # trains to config.train.num_generations

With `train.stages` the run moves through its stages (`curriculum`): at a change the stage's resolved
config (`config.stage_config`) replaces the current one, the backend is rebuilt where the physics, task or
policy settings changed, the ES state (mean, optimizer moments) is kept, and the sigma or learning-rate
schedule whose keys the stage sets restarts (`restart_schedules`). With `train.gate_every` the paper's gate
suite runs on the checkpoints in a second process (`gates`), keeping the best as RUN_DIR/best/.

On the MJX backend one generation (ask -> rollouts -> tell) is ONE jitted program; on the native
backend the same jitted ask and tell run around the threaded native rollouts. Several processes
(`es.distributed.initialize`) each evaluate their contiguous share of the population and all run the
identical update. The host only wraps whole generations: progress, logging, checkpoints.
"""

from __future__ import annotations

import dataclasses
import functools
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
from hzd_mjx.generation_program import generation_record, make_generation_fn
from hzd_mjx.hzd.policy import make_policy
from hzd_mjx.rundir import CONFIG_FILE, METRICS_FILE


def initial_mean(config: Config, policy, key: jax.Array, say: Callable[[str], None]) -> jax.Array:
    """The ES mean a run starts from: a fresh initialisation from key, or train.init_params' checkpoint mean."""
    path = config.train.init_params
    if not path:
        return policy.init(key)
    mean, _, metadata = checkpoint_lib.load_params(path)
    if mean.shape != (policy.num_params,):
        raise config_lib.ConfigError(f"config: train.init_params: {path} holds {mean.shape[0]} parameters, "
                                     f"the policy has {policy.num_params}")
    say(f"warm start from {path} (generation {metadata['generation']})")
    return jnp.asarray(mean)


SCHEDULE_KEYS = {"sigma": ("sigma", "sigma_decay", "sigma_min"),
                 "learning_rate": ("learning_rate", "learning_rate_decay", "learning_rate_min")}


def restart_schedules(es_state: es.ESState, strategy: es.OpenAIES, wanted: config_lib.ESConfig, saved: dict,
                      force: set[str] | frozenset[str] = frozenset(), source: str = "in the checkpoint's config",
                      say: Callable[[str], None] = print) -> es.ESState:
    """A resumed run carries each schedule's count (sigma's, the learning rate's) in the ES state. Where `wanted`
    (the config now, `strategy`'s) sets one of a schedule's keys (value, decay, floor: SCHEDULE_KEYS) to other
    than `saved` (the es section the state was trained under: an override), or a new stage sets one (`force`,
    keys without `es.`), that schedule restarts at count 0 of `wanted`'s schedule, and a line says so; otherwise
    it continues where it stood."""
    restart = {}
    for name, keys in SCHEDULE_KEYS.items():
        changed = [key for key in keys if key in force or (
            key in saved and not np.isclose(float(saved[key]), float(getattr(wanted, key)), rtol=1e-6, atol=0.0))]
        restart[name] = bool(changed)
        if changed:
            key, value = changed[0], float(getattr(wanted, changed[0]))
            was = f"{float(saved[key]):g} {source}" if key in saved else source
            old = dataclasses.replace(wanted, **{k: float(saved[k]) for k in keys if k in saved})
            had = es.make_schedule(*(getattr(old, k) for k in keys))(getattr(es_state, f"{name}_count"))
            say(f"es.{key}: {was}, now {value:g}: the schedule restarts at {float(getattr(wanted, name)):g} "
                f"(the state had {float(had):g})")
    return strategy.restart(es_state, **restart)


def legacy_layout(strategy: es.OpenAIES, params: es.ESParams, key: jax.Array) -> tuple[dict, Callable[[dict], dict]]:
    """(template, convert) of a training state whose ES state has the older layout (`es.LegacyESState`):
    convert(state) is the same state in the current layout (`OpenAIES.from_legacy`)."""
    template = {"es": strategy.legacy_template(), "key": key}
    return template, lambda state: {**state, "es": strategy.from_legacy(state["es"], params)}


def progress_fields(record: dict, stages, progress: curriculum.StageProgress,
                    runner: gates_lib.GateRunner | None) -> dict[str, str]:
    """The progress line's fields: generation, mean and best return, mean episode (s), samples/s, the stage
    and what ends it, the last gate's result and the best gate so far."""
    postfix = dict(gen=str(record["generation"]), mean=f"{record['mean_return']:.1f}", best=f"{record['best_fitness']:.1f}",
                   len=f"{record['mean_episode_s']:.2f}s", sps=f"{record['samples_per_s']:.0f}")
    if stages:
        stage = stages[progress.index]
        postfix["stage"] = f"{progress.index + 1}/{len(stages)} {stage.name} {curriculum.condition(stage, progress)}"
    if runner is not None:
        postfix["gate"] = runner.status()
        if runner.best is not None:
            postfix["gate_best"] = f"{runner.best['num_pass']}/{runner.best['num_total']} (gen {runner.best['generation']})"
    return postfix


class Trainer:
    """One training run in one run directory."""

    def __init__(self, config: Config, run_dir: str | pathlib.Path, resume: bool = False,
                 log_fn: Callable[[dict], None] | None = None, gate_runner: gates_lib.GateRunner | None = None,
                 print_fn: Callable[[str], None] = functools.partial(print, flush=True)):
        """Args:
          config: the run's base config (its train.stages, if any, are applied stage by stage; `self.config`
            is the current stage's).
          run_dir: the run directory (`train.check_run_dir` has checked it is this run's).
          resume: continue from run_dir's newest intact checkpoint.
          log_fn: called with every generation's metrics record (and `gate`, the gate status), or None.
          gate_runner: runs the gates when train.gate_every > 0 (default: a `gates.GateRunner` of run_dir).
          print_fn: every text line the run prints (stages, resumes, gates, stops) goes through it.
        """
        self.base_config = config
        self.stages = config.train.stages
        self.run_dir = pathlib.Path(run_dir)
        self.backend_name = resolve_backend(config.train.backend)
        self.is_writer = jax.process_index() == 0
        self.log_fn = log_fn
        self.gate_runner = gate_runner
        self.say = print_fn
        self.config: Config | None = None
        self.backend = None
        self.generation_fn = None
        self.progress = curriculum.StageProgress()
        self._configure(self.stage_config(0))

        key = jax.random.PRNGKey(config.train.seed)
        key_init, self.key = jax.random.split(key)
        mean = initial_mean(self.config, self.policy, key_init, self.say)
        self.state = {"es": self.strategy.init(mean, self.es_params), "key": self.key}
        if resume:
            self.state, saved_config, metadata = self.manager.restore_latest(
                template=self.state, num_params=self.policy.num_params, layouts=[legacy_layout(self.strategy, self.es_params, self.key)])
            self.key = self.state["key"]
            self.say(f"resumed from generation {metadata['generation']} in {self.run_dir}")
            if metadata.get("num_processes", jax.process_count()) != jax.process_count():
                self.say(distributed.describe_split(config.es.population_size, jax.process_count(), metadata["num_processes"]))
            self.progress = curriculum.from_metadata(metadata)
            if self.progress.index >= max(len(self.stages), 1):
                raise config_lib.ConfigError(f"config: --resume: the checkpoint is in stage {self.progress.index + 1}, "
                                             f"train.stages has {len(self.stages)}")
            if self.progress.index:
                self._configure(self.stage_config(self.progress.index))
            restarted = restart_schedules(self.state["es"], self.strategy, self.config.es, saved_config.get("es", {}), say=self.say)
            self.state = {**self.state, "es": restarted}
            if self.generation < config.train.num_generations:
                self._advance(self.generation)  # a stage that ended at the checkpoint moves on, as it did there
        if self.stages and not resume:
            self.say(curriculum.describe(self.stages, self.progress, 1))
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
        self.generation_fn = make_generation_fn(self.config, self.backend_name, self.backend, self.strategy)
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
            self.say(curriculum.describe(self.stages, progress, generation + 1, reason))
            schedule_keys = {f"es.{key}" for keys in SCHEDULE_KEYS.values() for key in keys}
            force = {key.split(".", 1)[1] for key in self.stage.override_keys if key in schedule_keys}
            restarted = restart_schedules(self.state["es"], self.strategy, self.config.es, config_lib.to_dict(previous)["es"], force,
                                          source=f"in stage {previous_stage.name!r}", say=self.say)
            self.state = {**self.state, "es": restarted}

    # -----------------------------------------------------------------------------------------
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
        record = generation_record(metrics, self.config, time.perf_counter() - start, compile_s)
        if self.stages:
            record.update(stage_index=self.progress.index, stage_name=self.stage.name)
            self.progress = curriculum.record_generation(self.stage, self.progress, record["mean_episode_s"])
        return record

    def save(self, record: dict | None = None) -> pathlib.Path | None:
        if not self.is_writer:
            return None
        es_state = self.state["es"]
        metadata = {"best_return": float(es_state.best_fitness), "backend": self.backend_name,
                    "num_processes": jax.process_count(), **curriculum.to_metadata(self.progress)}
        if record is not None:
            metadata["mean_return"] = record["mean_return"]
        return self.manager.save(self.generation, self.state, es_state.mean, config_lib.to_dict(self.config), metadata)

    def request_stop(self, *_: Any) -> None:
        if self._stop_requested:
            raise KeyboardInterrupt
        self._stop_requested = True
        self.say("\nstop requested: finishing this generation, then saving a checkpoint (again to abort)")

    def run(self, progress: bool = True) -> list[dict]:
        """Trains to config.train.num_generations through the stages, checkpointing every N, at gates, on
        SIGINT/SIGTERM and at the end; with train.stop_when: paper_suite it ends at the first gate that passes.

        Each generation: ask, evaluate, tell (`step`), record, checkpoint, gate; then the next stage if this one
        is over."""
        cfg = self.base_config.train
        if self.is_writer:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            config_lib.save_config(self.base_config, self.run_dir / CONFIG_FILE)
        # An ETA only where the run's length is known: a run that stops at a passing gate has none.
        output = _RunOutput(self.run_dir, self.log_fn, self.say, total=cfg.num_generations if cfg.stop_when == "never" else None,
                            initial=self.generation, writer=self.is_writer, bar=progress and self.is_writer)
        gating = _Gating.make(self, output) if self.is_writer else None
        previous = {sig: signal.signal(sig, self.request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
        records: list[dict] = []
        finished_cleanly = False
        try:
            while self.generation < cfg.num_generations and not _should_stop(self, gating):
                record = self.step()
                records.append(record)
                output.write(record)
                due = gating is not None and gating.due(record["generation"], self.config.train.gate_every)
                path = self.save(record) if due or self._checkpoint_due(record["generation"]) else None
                if gating is not None:
                    gating.after_generation(path if due else None, record["generation"])
                output.show(record, progress_fields(record, self.stages, self.progress, gating.runner if gating else None),
                            gating.runner.status() if gating else None)
                if self.generation < cfg.num_generations and not _should_stop(self, gating):
                    self._advance(self.generation)
            path = self.save(records[-1] if records else None)
            if gating is not None:
                gating.finish(path, self.generation, interrupted=self._stop_requested)
            finished_cleanly = True
        finally:
            if gating is not None and not finished_cleanly:
                gating.runner.finish(wait=False)
            output.close()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        return records

    def _checkpoint_due(self, generation: int) -> bool:
        return generation % self.config.train.checkpoint_every == 0 or self._stop_requested

    def _stopped(self, gating: "_Gating | None") -> bool:
        """Whether a gate ended the run (train.stop_when); the reason is `stop_reason`."""
        if gating is not None and gating.stop_reason is not None:
            self.stop_reason = gating.stop_reason
        return self.stop_reason is not None

def _should_stop(trainer: Trainer, gating: "_Gating | None") -> bool:
    """Whether the run ends now: a stop was asked (a signal) or a gate's stop rule ended it. With several
    processes all get the same answer from the same call, though a signal reaches one and only process 0
    gates, so they end at the same generation."""
    requested, gated = distributed.any_process(trainer._stop_requested, trainer._stopped(gating))
    if requested and not trainer._stop_requested:
        trainer._stop_requested = True
        trainer.say("stop requested on another process: saving a checkpoint and stopping with it")
    if gated and trainer.stop_reason is None:
        trainer.stop_reason = "process 0's gate ended the run (train.stop_when)"
    return requested or gated


class _Gating:
    """Gate orchestration for one run: when a gate is due, submitting checkpoints to the `gates.GateRunner`,
    printing and recording its results, and the stop rule (train.stop_when: paper_suite)."""

    def __init__(self, runner: gates_lib.GateRunner, output: "_RunOutput", stop_when: str):
        self.runner = runner
        self.output = output
        self.stop_when = stop_when
        self.stop_reason: str | None = None

    @classmethod
    def make(cls, trainer: Trainer, output: "_RunOutput") -> "_Gating | None":
        """The run's gating, or None when no stage gates."""
        stages = range(max(len(trainer.stages), 1))
        if not any(trainer.stage_config(i).train.gate_every > 0 for i in stages):
            return None
        cfg = trainer.base_config.train
        runner = trainer.gate_runner or gates_lib.GateRunner(trainer.run_dir, timeout_s=cfg.gate_timeout_s)
        return cls(runner, output, cfg.stop_when)

    def due(self, generation: int, gate_every: int) -> bool:
        """Whether `generation` is gated under the current stage's train.gate_every."""
        return gate_every > 0 and generation % gate_every == 0

    def after_generation(self, path: pathlib.Path | None, generation: int) -> None:
        """Submits the checkpoint at `path` (a gated generation), else collects the gates that finished."""
        self._results(self.runner.submit(path, generation) if path is not None else self.runner.poll())

    def finish(self, path: pathlib.Path | None, generation: int, interrupted: bool) -> None:
        """At the end: gates the final checkpoint unless the run stopped early, then waits for the gates
        (interrupted: the running gate is stopped instead), then prints how to evaluate best/."""
        if self.stop_reason is None and not interrupted and path is not None:
            self._results(self.runner.submit(path, generation))
        self._results(self.runner.finish(wait=not interrupted))
        line = gates_lib.describe_best(self.runner.run_dir, self.runner)
        if line:
            self.output.say(line)

    def _results(self, results: list[dict]) -> None:
        for result in results:
            if "error" in result:
                self.output.say(f"gate: generation {result['generation']}: failed to run ({result['error']}); training goes on")
                continue
            self.output.say(f"gate: generation {result['generation']}: {result['num_pass']}/{result['num_total']} pass"
                            f"{' (best so far)' if result.get('best') else ''}, {result['wall_s']:.0f} s")
            self.output.write_gate(result)
            if result["passed"] and self.stop_when == "paper_suite" and self.stop_reason is None:
                self.stop_reason = f"generation {result['generation']} passes the paper's gate suite"
                self.output.say(f"stop: {self.stop_reason} (train.stop_when: paper_suite)")


class _RunOutput:
    """What a run shows and records: metrics.jsonl and TensorBoard (the writing process only), the progress
    bar or the per-generation log function, and text lines (`say`)."""

    def __init__(self, run_dir: pathlib.Path, log_fn: Callable[[dict], None] | None, say: Callable[[str], None],
                 total: int | None, initial: int, writer: bool, bar: bool):
        self.metrics = _MetricsWriter(run_dir) if writer else None
        self.log_fn = log_fn
        self.say = say
        self.bar = _progress(total, initial, enabled=bar)

    def write(self, record: dict) -> None:
        if self.metrics is not None:
            self.metrics.write(record)

    def write_gate(self, result: dict) -> None:
        if self.metrics is not None:
            self.metrics.write_gate(result)

    def show(self, record: dict, postfix: dict[str, str], gate_status: str | None) -> None:
        if self.log_fn is not None:
            self.log_fn({**record, "gate": gate_status} if gate_status is not None else record)
        self.bar.update(1)
        self.bar.set_postfix(**postfix)

    def close(self) -> None:
        self.bar.close()
        if self.metrics is not None:
            self.metrics.close()


def _backend_settings(config: Config) -> tuple:
    """What a backend is built from, compared field by field (frozen dataclasses): a stage that changes any of
    it gets a new backend and a new generation program."""
    return (config.env, config.reward, config.controller, config.policy, config.es.population_size,
            config.es.episodes_per_member, config.train.num_threads)


class _MetricsWriter:
    """metrics.jsonl (one JSON object per generation) and TensorBoard scalars in run_dir/tensorboard.

    Both are written and flushed by `write` in the calling thread, so that a write error (a full disk) is raised
    there."""

    def __init__(self, run_dir: pathlib.Path):
        self.file = open(run_dir / METRICS_FILE, "a")
        try:
            from hzd_mjx.events import ScalarWriter

            self.tensorboard = ScalarWriter(run_dir / "tensorboard")
        except ImportError:  # pragma: no cover - tensorboardX is a dependency
            self.tensorboard = None

    def write(self, record: dict) -> None:
        self.file.write(json.dumps(record) + "\n")
        self.file.flush()
        if self.tensorboard is not None:
            for key, value in record.items():
                if key != "generation" and isinstance(value, (int, float)):
                    self.tensorboard.add_scalar(key, value, record["generation"])
            self.tensorboard.flush()

    def write_gate(self, result: dict) -> None:
        if self.tensorboard is not None:
            self.tensorboard.add_scalar("gate/num_pass", result["num_pass"], result["generation"])
            self.tensorboard.add_scalar("gate/passed", int(result["passed"]), result["generation"])
            self.tensorboard.flush()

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
