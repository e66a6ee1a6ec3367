"""This project's ES beside two peer tools on the same walking task, machine and settings, in one process.

    python benchmarks/peers.py                                          # all peers, CPU sizes, seeds 0 1 2
    python benchmarks/peers.py --seeds 0 --generations 3 --json peers.json
    python benchmarks/peers.py --population 16 --episode-steps 400 --generations 5 --plot benchmarks/peers.png
    python benchmarks/peers.py --peers ours-native evosax-openai-es-native --population 64 --episode-steps 1000
    python benchmarks/peers.py --config smoke --population 16 --episode-steps 200 --sigma 0.05 --learning-rate 0.02
    python benchmarks/peers.py --peers ours-mjx brax-es-mjx --population 1024 --episode-steps 2000   # on a GPU

Peers (one JSON row per peer and seed):
  ours-mjx                  this project's `Trainer` on the MJX backend: one fused, jitted generation.
  ours-native               this project's `Trainer` on the native backend with the numba tick
                            (the numba kernel): jitted ask and tell around the native rollouts.
  evosax-openai-es-mjx      evosax's `Open_ES` (ask/tell) driving `MjxBackend.rollout_fn`, ask -> rollouts ->
                            tell jitted as one program.
  evosax-openai-es-native   evosax's `Open_ES` driving `NativeBackend.evaluate` (numba tick), jitted ask and
                            tell around the host rollouts.
  brax-es-mjx               brax's ES agent (`brax.training.agents.es.train`) on `task.brax_env.CassieWalkEnv`.

Shared settings: --population members per generation (brax: `population_size` = N / 2 noise pairs, i.e. N
rollouts), --episode-steps physics steps per rollout (brax: `episode_length` = the same number of control
ticks), --sigma, --learning-rate, --generations and --seeds. Ours and evosax also share the initial mean
(`policy.init` of the run key, as `Trainer` draws it), the generation keys (`Trainer.generation_key`), the
member keys (`es.member_keys`, antithetic pairs share an episode), centred-rank shaping, AdamW with the
config's weight decay and the sigma / learning-rate schedules: for the same seed their first generations
evaluate the same population. What brax ES cannot match is in each row's `notes`: it trains its own
torque-level MLP policy (not the HZD controller's parameters) with stochastic actions (tanh-squashed
Gaussian), draws its own reset keys (one per rollout, so the members of a pair see different episodes),
uses Adam without weight decay and its own gradient scale, and auto-resets fallen robots inside the episode.
The script sees each brax epoch through brax's progress_fn, which follows an evaluation: that evaluation runs
after every epoch, outside the epoch's timing, on a stub env of the task's sizes (so it costs no MJX compile),
and the script stops `train` after --generations epochs. --plot draws the mean return over the seeds against
cumulative live samples; a summary table (medians over the seeds, ours / peer ratios) is printed last.

Measured, per row: return_per_generation, the population's mean episode return in each generation (the
task's reward summed over control ticks; brax: `eval_scores_mean`, the same sum masked after the first
fall); samples_per_s, physics steps of live robots per second of wall time over the steady generations:
compile time is kept out of it, by leaving out the first generation and every generation up to the last one
in which JAX traced or compiled anything (`jax.monitoring` compile events, `jax_compile_s_per_generation`;
brax ES compiles its epoch twice, so its first two generations are left out); `steady_generations` says how
many were kept, and `compile_s` is the left-out generations' wall time beyond the steady mean.
padded_samples_per_s, where a peer also computes the steps of robots that fell (MJX freezes them, brax
auto-resets them): N x episode_steps per generation over the same time. wall_s: the whole run of the
row's seed; samples_per_generation: live physics steps. A peer's programs are built and compiled once and
reused over the seeds, except brax ES, whose `train` compiles afresh on every call (every seed).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time
from typing import Callable

from hzd_mjx.info import cpu_name

PEERS = ("ours-mjx", "ours-native", "brax-es-mjx", "evosax-openai-es-mjx", "evosax-openai-es-native")
ROW_KEYS = ("peer", "backend", "device", "seed", "population", "episode_steps", "generations", "samples_per_s",
            "padded_samples_per_s", "wall_s", "compile_s", "samples_per_generation", "return_per_generation",
            "notes")

EVOSAX_NOTES = ("evosax Open_ES (ask/tell), scalar std (no per-parameter noise scale), optax.adamw with the "
                "config's weight decay and learning-rate schedule; same initial mean, generation and member "
                "keys as ours")
BRAX_NOTES = ("brax ES trains its own MLP torque policy (41 obs -> 4x32 relu -> 10 tanh-Gaussian actions, "
              "sampled: its own action noise) instead of the HZD controller's parameters; population_size = "
              "N/2 noise pairs; its own reset keys (every rollout a fresh episode, pairs do not share one), "
              "not ours; centred ranks over all N rollouts, gradient sum_pairs (w+ - w-) eps / (N/2) without "
              "the 1/sigma; optax.adam without weight decay or schedules; fallen robots auto-reset and are "
              "stepped to the episode's end (padded); torques straight from the policy (no PD servos, "
              "brax_env's model); its final evaluation runs on a stub env (not measured)")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--peers", nargs="+", choices=PEERS, default=list(PEERS))
    parser.add_argument("--config", default="smoke", help="preset or YAML (default smoke)")
    parser.add_argument("--population", type=int, default=8, help="members per generation, even (default 8)")
    parser.add_argument("--episode-steps", type=int, default=200, help="physics steps per rollout (default 200)")
    parser.add_argument("--sigma", type=float, help="ES noise std (default: the preset's es.sigma)")
    parser.add_argument("--learning-rate", type=float, help="ES step size (default: the preset's es.learning_rate)")
    parser.add_argument("--generations", type=int, default=4, help="generations per run, >= 2 (default 4)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--threads", type=int, default=0, help="native threads (0: all cores)")
    parser.add_argument("--json", metavar="FILE", help="write the rows as a JSON list")
    parser.add_argument("--plot", metavar="PNG", help="draw the mean return against live samples, one line per peer")
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="config overrides, e.g. env.solver_iterations=2")
    args = parser.parse_args(argv)
    if args.generations < 2:
        parser.error("--generations must be >= 2 (the first generation compiles and is left out of the rates)")
    if args.population < 2 or args.population % 2:
        parser.error("--population must be an even number >= 2")
    return args


def make_config(args: argparse.Namespace, backend: str, seed: int):
    """The preset with the shared settings; the command line's KEY=VALUE overrides come first."""
    from hzd_mjx import config as config_lib

    shared = [f"env.episode_steps={args.episode_steps}", f"es.population_size={args.population}",
              f"train.num_generations={args.generations}", f"train.seed={seed}", f"train.backend={backend}",
              f"train.num_threads={args.threads}",
              "es.episodes_per_member=1"]
    if args.sigma is not None:
        shared.append(f"es.sigma={args.sigma}")
    if args.learning_rate is not None:
        shared.append(f"es.learning_rate={args.learning_rate}")
    # A floor above a smaller --sigma / --learning-rate would be refused: it is lowered to the value given.
    base = config_lib.load_config(args.config, args.overrides).es
    if args.sigma is not None and base.sigma_min > args.sigma:
        shared.append(f"es.sigma_min={args.sigma}")
    if args.learning_rate is not None and base.learning_rate_min > args.learning_rate:
        shared.append(f"es.learning_rate_min={args.learning_rate}")
    config = config_lib.load_config(args.config, [*args.overrides, *shared])
    if config.train.stages:
        raise SystemExit("peers.py: presets with train.stages are not supported (one fixed setting per run)")
    return config


def device_name(backend: str) -> str:
    import jax

    device = jax.devices()[0]
    if backend == "native" or device.platform == "cpu":
        return f"cpu: {cpu_name()} ({os.cpu_count()} cores)"
    return f"{device.platform}: {device.device_kind}"


_COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/jaxpr_to_mlir_module_duration",
                   "/jax/core/compile/backend_compile_duration")
_compile_seconds = [0.0]
_listening: list[bool] = []


def _on_event(event: str, duration_s: float, **_) -> None:
    if event in _COMPILE_EVENTS:
        _compile_seconds[0] += duration_s


def compile_seconds() -> float:
    """JAX's tracing, lowering and XLA compile time so far in this process, s (from jax.monitoring)."""
    return _compile_seconds[0]


class GenerationLog:
    """Per generation: wall time, JAX compile time inside it, live samples, mean return."""

    def __init__(self):
        self.walls: list[float] = []
        self.compiles: list[float] = []
        self.samples: list[float] = []
        self.returns: list[float] = []
        self._compile_mark = compile_seconds()

    def add(self, wall_s: float, samples: float, mean_return: float) -> None:
        now = compile_seconds()
        self.walls.append(float(wall_s))
        self.compiles.append(now - self._compile_mark)
        self._compile_mark = now
        self.samples.append(float(samples))
        self.returns.append(float(mean_return))


def make_row(peer: str, backend: str, seed: int, config, log: GenerationLog, run_wall_s: float,
             padded_per_generation: float | None, notes: str) -> dict:
    """A row from a run's generations. Rates are over the steady generations: those after the last one in which
    JAX compiled, and never the first (which also holds numba's and other first-call costs)."""
    walls, samples = log.walls, log.samples
    compiled = [i for i, c in enumerate(log.compiles) if c > 0.0]
    first_steady = max([0, *compiled]) + 1
    if first_steady >= len(walls):
        first_steady = len(walls) - 1
        notes += "; every generation compiled, the rates are the last generation's (compile time included)"
    steady = range(first_steady, len(walls))
    steady_wall = sum(walls[i] for i in steady)
    steady_mean = steady_wall / len(steady)
    return {
        "peer": peer,
        "backend": backend,
        "device": device_name(backend),
        "seed": seed,
        "population": config.es.population_size,
        "episode_steps": config.env.episode_steps,
        "generations": len(walls),
        "steady_generations": len(steady),
        "samples_per_s": sum(samples[i] for i in steady) / steady_wall,
        "padded_samples_per_s": (None if padded_per_generation is None
                                 else padded_per_generation * len(steady) / steady_wall),
        "wall_s": run_wall_s,
        "compile_s": sum(max(walls[i] - steady_mean, 0.0) for i in range(first_steady)),
        "jax_compile_s_per_generation": log.compiles,
        "generation_wall_s": walls,
        "samples_per_generation": samples,
        "return_per_generation": log.returns,
        "sigma": config.es.sigma,
        "learning_rate": config.es.learning_rate,
        "notes": notes,
    }


# ---------------------------------------------------------------------------------------------
# Ours: the project's Trainer, one generation at a time.


def run_ours(args: argparse.Namespace, backend: str) -> list[dict]:
    """One row per seed; the backend and the generation program are built once (first seed) and shared."""
    from hzd_mjx.trainer import Trainer

    peer = f"ours-{backend}"
    rows, shared = [], None
    with tempfile.TemporaryDirectory(prefix="peers-") as run_dir:
        for seed in args.seeds:
            config = make_config(args, backend, seed)
            trainer = Trainer(config, pathlib.Path(run_dir) / str(seed))
            if shared is not None:
                trainer.backend, trainer.generation_fn = shared
            log = GenerationLog()
            start = time.perf_counter()
            for _ in range(args.generations):
                record = trainer.step()
                log.add(record["wall_s"], record["samples"], record["mean_return"])
            run_wall_s = time.perf_counter() - start
            shared = (trainer.backend, trainer.generation_fn)
            padded = config.es.population_size * config.env.episode_steps if backend == "mjx" else None
            notes = ("fused: ask -> vmapped MJX rollouts -> tell in one jitted program (fallen robots frozen, "
                     "still computed)" if backend == "mjx" else
                     "split: jitted ask and tell around NativeBackend.evaluate (numba tick, compiled rollouts; "
                     "fallen robots stop stepping)")
            rows.append(make_row(peer, backend, seed, config, log, run_wall_s, padded, notes))
            _progress(rows[-1])
    return rows


# ---------------------------------------------------------------------------------------------
# evosax's OpenAI-ES on this project's rollouts.


def make_evosax_strategy(config, policy):
    """evosax Open_ES with this config's sigma, learning rate, schedules and weight decay."""
    import jax.numpy as jnp
    import optax
    from evosax.algorithms import Open_ES

    es_cfg = config.es

    def std_schedule(count):
        return jnp.maximum(es_cfg.sigma * es_cfg.sigma_decay ** count, es_cfg.sigma_min)

    def learning_rate_schedule(count):
        return jnp.maximum(es_cfg.learning_rate * es_cfg.learning_rate_decay ** count, es_cfg.learning_rate_min)

    optimizer = optax.adamw(learning_rate_schedule, weight_decay=es_cfg.weight_decay)
    strategy = Open_ES(population_size=es_cfg.population_size, solution=jnp.zeros(policy.num_params, jnp.float32),
                       use_antithetic_sampling=True, optimizer=optimizer, std_schedule=std_schedule)
    return strategy, strategy.default_params


def strongly_typed(tree):
    """Every leaf as an array of its own dtype without JAX's weak type: evosax's initial state holds Python
    scalars and its tell returns weakly typed leaves, which would make a jitted ask or tell compile again."""
    import jax
    import jax.numpy as jnp

    return jax.tree.map(lambda x: jnp.asarray(x, jnp.asarray(x).dtype), tree)


def run_evosax(args: argparse.Namespace, backend: str) -> list[dict]:
    """evosax Open_ES over the project's policy parameters; one row per seed, programs compiled once.

    Keys as `Trainer`: run key PRNGKey(seed) -> (init key, key); generation g's key fold_in(key, g) -> (ask key,
    member key) as `es.ask_generation`. evosax minimises, so it is told -fitness.
    """
    import jax
    import jax.numpy as jnp
    import numpy as np

    from hzd_mjx import es
    from hzd_mjx.backends import make_backend

    config0 = make_config(args, backend, args.seeds[0])
    backend_obj = make_backend(config0, backend)
    policy = backend_obj.task.policy
    strategy, es_params = make_evosax_strategy(config0, policy)
    n = config0.es.population_size
    notes = EVOSAX_NOTES
    if config0.es.output_bias_sigma_scale != 1.0:
        notes += f"; ours scales sigma by {config0.es.output_bias_sigma_scale:g} on the output biases, evosax cannot"

    def ask(key, state):
        key_ask, key_members = jax.random.split(key)
        population, state = strategy.ask(key_ask, state, es_params)
        return es.member_keys(key_members, n), population, state

    def tell(key, population, fitness, state):
        return strongly_typed(strategy.tell(key, population, -fitness, state, es_params)[0])

    if backend == "mjx":
        rollout_fn = backend_obj.rollout_fn

        @jax.jit
        def generation(key, state):
            keys, population, state = ask(key, state)
            result = rollout_fn(population, keys)
            fitness = es.fitness_from_returns(result.total_return)
            return tell(key, population, fitness, state), jnp.mean(result.total_return), jnp.sum(result.length_steps)
    else:
        ask_fn, tell_fn = jax.jit(ask), jax.jit(tell)

        def generation(key, state):
            keys, population, state = ask_fn(key, state)
            result = backend_obj.evaluate(np.asarray(population), keys)
            fitness = es.fitness_from_returns(jnp.asarray(result.total_return))
            state = tell_fn(key, population, fitness, state)
            return state, float(np.mean(result.total_return)), float(np.sum(result.length_steps))

    rows = []
    for seed in args.seeds:
        config = make_config(args, backend, seed)
        key_init, run_key = jax.random.split(jax.random.PRNGKey(config.train.seed))
        state = strongly_typed(strategy.init(key_init, policy.init(key_init), es_params))
        log = GenerationLog()
        start = time.perf_counter()
        for g in range(args.generations):
            t0 = time.perf_counter()
            state, mean_return, steps = generation(jax.random.fold_in(run_key, g), state)
            jax.block_until_ready(state.mean)
            log.add(time.perf_counter() - t0, float(steps), float(mean_return))
        padded = n * config.env.episode_steps if backend == "mjx" else None
        rows.append(make_row(f"evosax-openai-es-{backend}", backend, seed, config, log, time.perf_counter() - start,
                             padded, notes))
        _progress(rows[-1])
    return rows


# ---------------------------------------------------------------------------------------------
# brax's ES agent on the task's brax env.


class _StopTraining(Exception):
    """Raised from brax's progress_fn once the wanted number of generations has run."""


def make_stub_env(observation_size: int, action_size: int):
    """A trivial brax Env of the task's sizes: brax ES's evaluator runs on it, so that it costs no MJX compile."""
    import jax.numpy as jnp
    from brax.envs import base as brax_base

    class StubEnv(brax_base.Env):
        def reset(self, rng):
            zero = jnp.zeros((), jnp.float32)
            return brax_base.State(pipeline_state=zero, obs=jnp.zeros(observation_size, jnp.float32), reward=zero,
                                   done=zero, metrics={}, info={})

        def step(self, state, action):
            return state

        @property
        def observation_size(self):
            return observation_size

        @property
        def action_size(self):
            return action_size

        @property
        def backend(self):
            return "stub"

    return StubEnv()


def run_brax(args: argparse.Namespace) -> list[dict]:
    """brax's `es.train` stopped after --generations epochs; one row per seed (each call compiles afresh).

    brax's train loop runs until `num_timesteps` live env steps; with an evaluation after every epoch
    (`num_evals` = num_timesteps + 1) its progress_fn sees each epoch's live steps, its epoch wall time
    (`training/walltime`, evaluations excluded) and `training/eval_scores_mean`, and stops the loop.
    """
    from brax.training.agents.es import train as brax_es

    from hzd_mjx.task import brax_env

    rows = []
    for seed in args.seeds:
        config = make_config(args, "mjx", seed)
        env = brax_env.CassieWalkEnv(config)
        ticks, substeps = config.env.num_ticks, config.env.substeps
        n = config.es.population_size
        num_timesteps = 10 * args.generations * n * ticks  # never reached: the loop is stopped by progress_fn
        log = GenerationLog()
        last = [0, 0.0]  # cumulative live env steps and epoch wall time at the previous epoch

        def progress(step, metrics):
            if "training/walltime" not in metrics:
                log._compile_mark = compile_seconds()  # the evaluation before training is not an epoch
                return
            walltime = float(metrics["training/walltime"])
            log.add(walltime - last[1], (int(step) - last[0]) * substeps, float(metrics["training/eval_scores_mean"]))
            last[:] = [int(step), walltime]
            if len(log.walls) == args.generations:
                raise _StopTraining

        start = time.perf_counter()
        try:
            brax_es.train(environment=env, num_timesteps=num_timesteps, episode_length=ticks,
                          population_size=n // 2, learning_rate=config.es.learning_rate,
                          perturbation_std=config.es.sigma,
                          fitness_shaping=brax_es.FitnessShaping.CENTERED_RANK, num_eval_envs=2,
                          num_evals=num_timesteps + 1, seed=seed, max_devices_per_host=1,
                          eval_env=make_stub_env(env.observation_size, env.action_size), progress_fn=progress)
        except _StopTraining:
            pass
        run_wall_s = time.perf_counter() - start
        rows.append(make_row("brax-es-mjx", "mjx", seed, config, log, run_wall_s, n * ticks * substeps, BRAX_NOTES))
        _progress(rows[-1])
    return rows


# ---------------------------------------------------------------------------------------------


RUNNERS: dict[str, Callable[[argparse.Namespace], list[dict]]] = {
    "ours-mjx": lambda args: run_ours(args, "mjx"),
    "ours-native": lambda args: run_ours(args, "native"),
    "brax-es-mjx": run_brax,
    "evosax-openai-es-mjx": lambda args: run_evosax(args, "mjx"),
    "evosax-openai-es-native": lambda args: run_evosax(args, "native"),
}


def _progress(row: dict) -> None:
    print(f"{row['peer']} seed {row['seed']}: {row['samples_per_s']:,.0f} samples/s, compile "
          f"{row['compile_s']:.1f} s, returns {[round(r, 1) for r in row['return_per_generation']]}",
          file=sys.stderr, flush=True)


def _fmt(value, digits: int = 0) -> str:
    return "-" if value is None else f"{value:,.{digits}f}"


def print_table(rows: list[dict]) -> None:
    header = ("peer", "backend", "seed", "N", "steps", "samples/s", "padded/s", "compile s", "wall s",
              "return first", "return last")
    print(" | ".join(f"{h:>23}" if i == 0 else f"{h:>11}" for i, h in enumerate(header)))
    for row in rows:
        returns = row["return_per_generation"]
        cells = (row["peer"], row["backend"], str(row["seed"]), str(row["population"]), str(row["episode_steps"]),
                 _fmt(row["samples_per_s"]), _fmt(row["padded_samples_per_s"]), _fmt(row["compile_s"], 1),
                 _fmt(row["wall_s"], 1), _fmt(returns[0], 1), _fmt(returns[-1], 1))
        print(" | ".join(f"{c:>23}" if i == 0 else f"{c:>11}" for i, c in enumerate(cells)), flush=True)


def summarise(rows: list[dict]) -> list[dict]:
    """Per peer over its seeds: median samples/s (and its range), ours / peer samples/s on the same backend, the
    mean live samples used and the mean and standard deviation of the last generation's return (every peer
    runs the same generations of N rollouts of episode_steps, i.e. the same budget of rollout steps)."""
    import numpy as np

    peers = [p for p in PEERS if any(r["peer"] == p for r in rows)]
    summary = []
    for peer in peers:
        mine = [r for r in rows if r["peer"] == peer]
        rates = [r["samples_per_s"] for r in mine]
        last = np.array([r["return_per_generation"][-1] for r in mine])
        ours = [r["samples_per_s"] for r in rows if r["peer"] == f"ours-{mine[0]['backend']}"]
        summary.append({
            "peer": peer, "backend": mine[0]["backend"], "seeds": len(mine),
            "samples_per_s_median": float(np.median(rates)), "samples_per_s_min": min(rates),
            "samples_per_s_max": max(rates),
            "ours_over_peer": float(np.median(ours) / np.median(rates)) if ours else None,
            "compile_s_max": max(r["compile_s"] for r in mine),
            "live_samples_mean": float(np.mean([sum(r["samples_per_generation"]) for r in mine])),
            "last_return_mean": float(last.mean()), "last_return_std": float(last.std()),
            "first_return_mean": float(np.mean([r["return_per_generation"][0] for r in mine])),
        })
    return summary


def print_summary(summary: list[dict]) -> None:
    """The summary as a Markdown table."""
    print("| peer | backend | samples/s, median (range) | ours / peer | compile s (max) | live samples | "
          "return, gen 1 | return, last gen (mean +- sd) |")
    print("|---|---|---|---|---|---|---|---|")
    for s in summary:
        ratio = "-" if s["ours_over_peer"] is None else f"{s['ours_over_peer']:.2f}"
        print(f"| {s['peer']} | {s['backend']} | {s['samples_per_s_median']:,.0f} ({s['samples_per_s_min']:,.0f}-"
              f"{s['samples_per_s_max']:,.0f}) | {ratio} | {s['compile_s_max']:.0f} | {s['live_samples_mean']:,.0f} | "
              f"{s['first_return_mean']:.1f} | {s['last_return_mean']:.1f} +- {s['last_return_std']:.1f} |", flush=True)


def plot(rows: list[dict], path: str) -> None:
    """Mean return over the seeds against cumulative live samples (mean over the seeds), one line per peer."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    figure, axes = plt.subplots(figsize=(6, 3.6), dpi=80)
    for peer in PEERS:
        mine = [r for r in rows if r["peer"] == peer]
        if not mine:
            continue
        samples = np.mean([np.cumsum(r["samples_per_generation"]) for r in mine], axis=0)
        returns = np.array([r["return_per_generation"] for r in mine])
        line, = axes.plot(samples, returns.mean(axis=0), marker="o", markersize=3, label=peer)
        axes.fill_between(samples, returns.min(axis=0), returns.max(axis=0), color=line.get_color(), alpha=0.15)
    axes.set_xlabel("live physics steps (samples)")
    axes.set_ylabel("population mean return")
    axes.legend(fontsize=7)
    axes.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(path)
    plt.close(figure)


def main(argv: list[str] | None = None) -> list[dict]:
    """Runs the chosen peers over the seeds; returns the rows (also printed, and written with --json)."""
    args = parse_args(argv)
    import jax

    if not _listening:
        jax.monitoring.register_event_duration_secs_listener(_on_event)
        _listening.append(True)
    rows: list[dict] = []
    for peer in PEERS:
        if peer not in args.peers:
            continue
        print(f"{peer} ...", file=sys.stderr, flush=True)
        rows.extend(RUNNERS[peer](args))
        if args.json:  # rewritten after every peer, so a run cut short keeps what it measured
            pathlib.Path(args.json).write_text(json.dumps(rows, indent=2))
    print()
    print_table(rows)
    print()
    print_summary(summarise(rows))
    if args.plot:
        plot(rows, args.plot)
    return rows


if __name__ == "__main__":
    main()
    sys.exit(0)
