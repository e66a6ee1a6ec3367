"""Physics throughput of both backends: the raw physics limit, closed-loop rollouts, whole ES generations.

    python benchmarks/throughput.py                                   # native and MJX, CPU sizes
    python benchmarks/throughput.py --backend native --batch 64 128 256 --json native.json
    python benchmarks/throughput.py --backend native --config walk --batch 128 --episode-steps config --repeats 5
    python benchmarks/throughput.py --backend mjx --config gpu --batch 1024 4096 16384   # on a GPU
    python benchmarks/throughput.py --backend mjx --measure raw env.solver_iterations=1 env.ls_iterations=4

For each backend and batch size, in one process, with the same model, timestep and threads:
  raw          physics alone, zero control, every simulation stepped every tick. Native: the faster of two
               loops, `Batch.step(nstep=substeps)` tick after tick (`raw_batch`) and the numba tick's compiled
               rollout loop without the controller (`raw_compiled`: each simulation's whole episode on one
               thread); MJX: a jitted, vmapped `lax.scan` of `mjx.step` shaped like the rollout.
  replay       (native) the closed loop's own controls replayed with no controller: the same `Batch.step`
               calls on the same simulations, so the same physics work, bit for bit (checked).
  closed       rollouts with the full task: controller, policy, reward, termination (`backend.evaluate` on
               native, as the trainer builds the backend (the numba kernel), and beside it the JAX
               reference tick (`native_reference`), reported as `closed_loop_jax_tick_steps_per_s`; the
               jitted `rollout_fn` on MJX).
  generation   whole ES generations (ask -> rollouts -> tell), as the trainer builds them.
Rates are physics steps per second of wall time. Closed loop and generations count only the steps of
simulations still alive (what training gets); a native simulation that falls is stepped no more, an MJX
one is frozen but still computed (`mjx_steps_computed_per_s` counts those). The policies are an ES
population around a fresh initialisation (sigma from the config), which mostly survives short episodes:
`alive_fraction` reports how much. ratio = closed / raw; ratio_replay = closed / replay (ratios of the
medians); ratio_paired and ratio_replay_paired: the median of the per-repeat ratios, with a 95 % bootstrap
interval of that median from 5 repeats up (`*_ci95`); cpu_ratio: physics CPU time per step over closed-loop
CPU time per step (process time, which other processes do not inflate).

With `env.randomize` on (e.g. `--config robust`), the trainer's closed loop steps the randomized pool, and
`closed_nominal` (native) measures the same closed loop with the randomization off beside it:
randomize_ratio = closed / closed_nominal (and randomize_ratio_paired, per repeat), the cost of the
randomization; the other tick, tick by tick, raw and replay then run on the nominal model. `--params CKPT`
centres the population on a checkpoint's mean (e.g. a walking policy, whose episodes run to the end).

Each figure is the median of --repeats runs, interleaved so that the measurements of one repeat share the
machine's load, in reverse order every other repeat; `loadavg` is recorded because other processes may share
the CPU. --episode-steps config measures the preset's own episodes (as training runs them). Compile times are
reported separately (`compile_s`) and never enter a rate.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import statistics
import sys
import time
from typing import Callable

from hzd_mjx.info import cpu_name

MEASURES = ("raw", "replay", "closed", "generation")
# The physics-alone loops whose faster one is "raw": MJX's "raw", native's "raw_batch" and "raw_compiled".
RAW_MEASURES = ("raw", "raw_batch", "raw_compiled")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", choices=("native", "mjx", "all"), default="all")
    parser.add_argument("--batch", type=int, nargs="+", help="batch sizes (default: 64 128 256 native, 64 MJX; "
                        "1024 4096 16384 MJX on a GPU)")
    parser.add_argument("--config", default="cpu", help="preset or YAML (default cpu; use gpu for MJX on a GPU)")
    parser.add_argument("--episode-steps", type=episode_steps_arg, metavar="N|config",
                        help="physics steps per rollout (default 500 native, 200 MJX); 'config': the preset's own "
                        "episode (env.episode_steps), as training runs it")
    parser.add_argument("--repeats", type=int, default=3, help="runs per measurement; medians are reported")
    parser.add_argument("--generations", type=int, default=1, help="ES generations per generation measurement")
    parser.add_argument("--threads", type=int, default=0, help="native threads (0: all cores)")
    parser.add_argument("--measure", nargs="+", choices=MEASURES, default=list(MEASURES))
    parser.add_argument("--json", metavar="FILE", help="write the rows as a JSON list")
    parser.add_argument("--params", metavar="CKPT", help="centre the population on this checkpoint's mean "
                        "(default: a fresh initialisation)")
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="config overrides, e.g. env.solver_iterations=2")
    return parser.parse_args(argv)


def episode_steps_arg(text: str) -> int | str:
    """--episode-steps: a positive number of physics steps, or 'config' (the preset's own episode)."""
    if text == "config":
        return text
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number of physics steps or 'config', got {text!r}")
    return value


# ---------------------------------------------------------------------------------------------
# Shared pieces.


def load_config(args: argparse.Namespace, batch: int, default_episode_steps: int):
    """The preset with --batch simulations and --episode-steps (default_episode_steps when not given, the
    preset's own with 'config'); the command line's KEY=VALUE overrides come first."""
    from hzd_mjx import config as config_lib

    steps = args.episode_steps or default_episode_steps
    overrides = [] if steps == "config" else [f"env.episode_steps={steps}"]
    return config_lib.load_config(args.config, [*args.overrides, *overrides, f"es.population_size={batch}"])


def population(policy, batch: int, sigma: float, seed: int = 0, params: str | None = None):
    """An antithetic ES population (batch, P) around a fresh initialisation (or the mean of the checkpoint
    `params`), float32 numpy."""
    import jax
    import numpy as np

    key_init, key_noise = jax.random.split(jax.random.PRNGKey(seed))
    if params:
        from hzd_mjx import checkpoint

        mean = np.asarray(checkpoint.load_params(params)[0], np.float32)
        if mean.shape != (policy.num_params,):
            raise SystemExit(f"--params {params}: {mean.shape[0]} parameters, the config's policy has {policy.num_params}")
    else:
        mean = np.asarray(policy.init(key_init))
    eps = np.asarray(jax.random.normal(key_noise, (batch // 2, policy.num_params)))
    return np.concatenate([mean + sigma * eps, mean - sigma * eps]).astype(np.float32)


def member_keys(batch: int, seed: int = 1):
    import jax

    from hzd_mjx import es

    return es.member_keys(jax.random.PRNGKey(seed), batch)


def timed(fn: Callable[[], int]) -> tuple[int, float, float]:
    """(physics steps, wall s, process CPU s) of one call of fn."""
    start, start_cpu = time.perf_counter(), time.process_time()
    steps = fn()
    return steps, time.perf_counter() - start, time.process_time() - start_cpu


def measure_all(measures: dict[str, Callable[[], int]], repeats: int) -> tuple[float | None, dict, dict]:
    """Runs every measure `repeats` times, interleaved, in reverse order every other repeat (so that a machine
    speeding up or slowing down favours no measure): (load average before, samples, median rates)."""
    load_before = loadavg()
    samples = {name: [] for name in measures}
    order = list(measures)
    for repeat in range(repeats):
        for name in (order if repeat % 2 == 0 else order[::-1]):
            samples[name].append(timed(measures[name]))
    return load_before, samples, {name: median_rate(s) for name, s in samples.items()}


def median_rate(samples: list[tuple[int, float, float]]) -> float:
    return statistics.median(steps / seconds for steps, seconds, _ in samples)


def median_interval(values: list[float], resamples: int = 2000, seed: int = 0) -> list[float] | None:
    """A 95 % bootstrap interval of the median of values (None for fewer than 5): how far the median of the
    paired ratios could move on this machine's noise."""
    import numpy as np

    if len(values) < 5:
        return None
    draws = np.random.default_rng(seed).choice(np.asarray(values), (resamples, len(values)))
    low, high = np.percentile(np.median(draws, axis=1), [2.5, 97.5])
    return [float(low), float(high)]


def median_cpu_us_per_step(samples: list[tuple[int, float, float]]) -> float:
    return statistics.median(cpu / steps * 1e6 for steps, _, cpu in samples)


def loadavg() -> float | None:
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


# ---------------------------------------------------------------------------------------------
# Native MuJoCo.


def bench_native(args: argparse.Namespace, batch: int) -> dict:
    import jax
    import jax.numpy as jnp
    import mujoco
    import numpy as np

    from hzd_mjx import es
    from hzd_mjx.backends.native import NativeBackend
    from hzd_mjx.backends.native_reference import ReferenceBackend
    from hzd_mjx.config import RandomizeConfig

    config = load_config(args, batch, 500)
    env = config.env
    randomized = env.randomize.enabled
    # The randomization's own cost: the trainer's closed loop beside the same loop without it (closed_nominal).
    nominal = dataclasses.replace(config, env=dataclasses.replace(env, randomize=RandomizeConfig())) if randomized else config
    compile_start = time.perf_counter()
    # The reference (JAX tick) records the controls for replay; the trainer's backend is the numba kernel.
    backend = ReferenceBackend(nominal, batch, args.threads)
    by_tick = {"jax": backend, "numba": NativeBackend(config, batch, args.threads, model=backend.model)}
    # Randomized: the nominal compiled loop is measured beside the trainer's.
    nominal_numba = NativeBackend(nominal, batch, args.threads, model=backend.model) if randomized else None
    sims = (nominal_numba or by_tick["numba"]).sims  # the compiled loop's simulations
    trainer, other_tick = by_tick["numba"], "jax"  # as the trainer builds it; the reference beside it
    thetas = population(backend.task.policy, batch, config.es.sigma, params=args.params)
    keys = member_keys(batch)
    episodes = backend.episodes(keys)
    initial_qpos = backend.initial_qpos(episodes)

    # One plain rollout compiles the jitted task and records what the physics was given at every tick.
    alive_log, controls_log = [], []

    def recorder(tick, time_s, batch_, carry):
        alive_log.append(np.asarray(carry.alive))
        if tick:  # the batch holds the controls of the previous tick until this tick's are written
            controls_log.append(backend.controls())

    backend.rollout(thetas, episodes, recorder=recorder)
    controls_log.append(backend.controls())
    final_qpos = backend.qpos.copy()
    by_tick["numba"].evaluate(thetas, keys)  # compiles (or loads from numba's cache) the numba tick
    if nominal_numba is not None:
        nominal_numba.evaluate(thetas, keys)
    compile_s = time.perf_counter() - compile_start

    def closed(b) -> int:
        return int(np.sum(b.evaluate(thetas, keys).length_steps))

    def replay() -> int:
        backend.reset(initial_qpos)
        steps = 0
        for alive, (servo, force) in zip(alive_log, controls_log):
            if not alive.any():
                break
            backend.apply(servo, force)
            if alive.all():  # as NativeBackend.step: the whole batch without ids
                backend.batch.step(nstep=env.substeps, stage=mujoco.mjtStage.mjSTAGE_VEL)
            else:
                backend.batch.step(ids=np.flatnonzero(alive), nstep=env.substeps, stage=mujoco.mjtStage.mjSTAGE_VEL)
            steps += int(alive.sum()) * env.substeps
        return steps

    def raw() -> int:
        backend.reset(initial_qpos)
        for _ in range(env.num_ticks):
            backend.batch.step(nstep=env.substeps, stage=mujoco.mjtStage.mjSTAGE_VEL)
        return batch * env.num_ticks * env.substeps

    def raw_compiled() -> int:
        sims.reset(initial_qpos)
        sims.step(env.num_ticks, env.substeps, backend.batch.nthread)
        return batch * env.num_ticks * env.substeps

    raw_compiled()  # compiles the physics loop

    replay()
    replay_identical = bool(np.array_equal(backend.qpos, final_qpos))

    strategy, es_params = es.make_policy_es(config.es, backend.task.policy)
    es_state = strategy.init(jnp.asarray(thetas[0]), es_params)
    generation_steps = [0]

    def host_evaluate(keys_, population_):
        result = trainer.evaluate(population_, jnp.asarray(keys_))
        generation_steps[0] += int(np.sum(result.length_steps))
        return np.asarray(es.fitness_from_returns(jnp.asarray(result.total_return))), {}

    generation_fn = es.make_split_generation_fn(strategy, host_evaluate, jit_evaluate=False)

    def generations() -> int:
        nonlocal es_state
        generation_steps[0] = 0
        for g in range(args.generations):
            es_state, metrics = generation_fn(jax.random.PRNGKey(100 + g), es_state, es_params)
        jax.block_until_ready(es_state)
        return generation_steps[0]

    if "generation" in args.measure:
        start = time.perf_counter()
        generation_fn(jax.random.PRNGKey(99), es_state, es_params)  # compiles ask and tell
        compile_s += time.perf_counter() - start

    # In this order within a repeat (reversed every other repeat): each closed loop beside the physics loop it
    # runs on (replay beside raw_batch, the trainer's closed loop beside raw_compiled), so that the paired
    # ratios compare neighbours.
    measures: dict[str, Callable[[], int]] = {}
    if "raw" in args.measure:
        measures["raw_batch"] = raw
    if "replay" in args.measure:
        measures["replay"] = replay
    if "raw" in args.measure:
        measures["raw_compiled"] = raw_compiled
    if "closed" in args.measure:
        measures["closed"] = lambda: closed(trainer)
        if nominal_numba is not None:  # randomized: the same loop without the randomization, beside it
            measures["closed_nominal"] = lambda: closed(nominal_numba)
        else:
            measures[f"closed_{other_tick}"] = lambda: closed(by_tick[other_tick])
    if "generation" in args.measure:
        measures["generation"] = generations
    load_before, samples, rates = measure_all(measures, args.repeats)
    result = trainer.evaluate(thetas, keys)
    row = {
        "backend": "native",
        "native_tick": "numba",
        "device": f"cpu: {cpu_name()} ({os.cpu_count()} cores)",
        "batch": batch,
        "threads": backend.batch.nthread,
        "raw_steps_per_s": max((rates[k] for k in RAW_MEASURES if k in rates), default=None),
        "raw_batch_steps_per_s": rates.get("raw_batch"),
        "raw_compiled_steps_per_s": rates.get("raw_compiled"),
        "replay_steps_per_s": rates.get("replay"),
        "closed_loop_steps_per_s": rates.get("closed"),
        f"closed_loop_{other_tick}_tick_steps_per_s": rates.get(f"closed_{other_tick}"),
        "closed_loop_nominal_steps_per_s": rates.get("closed_nominal"),
        "randomized": randomized,
        "generation_samples_per_s": rates.get("generation"),
        "replay_identical": replay_identical,
        "alive_fraction": float(np.mean(result.length_steps) / env.episode_steps),
        "compile_s": compile_s,
    }
    return _finish(row, config, samples, load_before)


# ---------------------------------------------------------------------------------------------
# MJX.


def bench_mjx(args: argparse.Namespace, batch: int) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np
    from hzd_mjx.mjx_import import mjx

    from hzd_mjx import es
    from hzd_mjx.backends import common
    from hzd_mjx.backends.mjx import MjxBackend

    config = load_config(args, batch, 200)
    env = config.env
    backend = MjxBackend(config)
    model, task = backend.mjx_model, backend.task
    thetas = jnp.asarray(population(task.policy, batch, config.es.sigma, params=args.params))
    keys = member_keys(batch)

    def raw_fn(keys):
        """The rollout's physics alone: same initial states, zero controls, every tick's substeps."""

        def one(episode):
            def tick(data, _):
                return jax.lax.fori_loop(0, env.substeps, lambda _, d: mjx.step(model, d), data), None

            data, _ = jax.lax.scan(tick, backend.initial_data(episode), None, length=env.num_ticks)
            return data.qpos[2]

        return jax.vmap(one)(common.batch_episodes(task, keys))

    compile_s, memory = {}, {}

    def compiled(name, fn, *example):
        start = time.perf_counter()
        executable = jax.jit(fn).lower(*example).compile()
        compile_s[name] = time.perf_counter() - start
        stats = executable.memory_analysis()
        if stats is not None:
            memory[name] = int(stats.temp_size_in_bytes + stats.argument_size_in_bytes + stats.output_size_in_bytes)
        return executable

    measures: dict[str, Callable[[], int]] = {}
    all_steps = batch * env.num_ticks * env.substeps
    if "raw" in args.measure:
        raw_exe = compiled("raw", raw_fn, keys)
        measures["raw"] = lambda: (jax.block_until_ready(raw_exe(keys)), all_steps)[1]
    if "closed" in args.measure:
        rollout_exe = compiled("closed", backend.rollout_fn, thetas, keys)
        measures["closed"] = lambda: int(np.sum(np.asarray(rollout_exe(thetas, keys).length_steps)))

    if "generation" in args.measure:
        strategy, es_params = es.make_policy_es(config.es, task.policy)

        def evaluate_fn(keys_, population_):
            result = backend.rollout_fn(population_, keys_)
            return es.fitness_from_returns(result.total_return), {"steps": jnp.sum(result.length_steps)}

        generation_fn = es.make_generation_fn(strategy, evaluate_fn)
        es_state = strategy.init(thetas[0], es_params)
        start = time.perf_counter()
        jax.block_until_ready(generation_fn(jax.random.PRNGKey(99), es_state, es_params))
        compile_s["generation"] = time.perf_counter() - start  # compile plus one run

        def generations() -> int:
            nonlocal es_state
            steps = 0
            for g in range(args.generations):
                es_state, metrics = generation_fn(jax.random.PRNGKey(100 + g), es_state, es_params)
                steps += int(metrics["eval"]["steps"])
            return steps

        measures["generation"] = generations

    for fn in measures.values():  # warm-up run (first-call allocations)
        fn()
    load_before, samples, rates = measure_all(measures, args.repeats)
    if "generation" in compile_s and "generation" in samples:
        compile_s["generation"] -= statistics.median(seconds for _, seconds, _ in samples["generation"]) / args.generations
    alive = None
    if "closed" in samples:
        alive = statistics.median(steps for steps, _, _ in samples["closed"]) / all_steps
    device = jax.devices()[0]
    row = {
        "backend": "mjx",
        "device": (f"cpu: {cpu_name()} ({os.cpu_count()} cores)" if device.platform == "cpu"
                   else f"{device.platform}: {device.device_kind}"),
        "batch": batch,
        "raw_steps_per_s": rates.get("raw"),
        "closed_loop_steps_per_s": rates.get("closed"),
        "mjx_steps_computed_per_s": rates["closed"] / alive if alive else None,
        "generation_samples_per_s": rates.get("generation"),
        "alive_fraction": alive,
        "compile_s": sum(compile_s.values()),
        "compile_s_each": compile_s,
        "memory_bytes": memory,
        "memory_bytes_per_env": {name: value // batch for name, value in memory.items()},
        "solver_iterations": env.solver_iterations,
        "ls_iterations": env.ls_iterations,
    }
    return _finish(row, config, samples, load_before)


def _finish(row: dict, config, samples: dict, load_before: float | None) -> dict:
    raw, closed = row.get("raw_steps_per_s"), row.get("closed_loop_steps_per_s")
    row["ratio"] = closed / raw if raw and closed else None
    # The same ratio per repeat (the measures of one repeat run back to back), then the median: robust to the
    # machine's speed drifting between repeats, which moves the medians of raw and closed separately.
    per_repeat = {name: [n / w for n, w, _ in s] for name, s in samples.items()}
    raws = [per_repeat[k] for k in RAW_MEASURES if k in per_repeat]
    if raws:
        per_repeat["raw"] = [max(rates) for rates in zip(*raws)]  # native: the faster physics loop of the repeat
    nominal = row.get("closed_loop_nominal_steps_per_s")
    row["randomize_ratio"] = closed / nominal if nominal and closed else None
    for name, reference in (("ratio_paired", "raw"), ("ratio_replay_paired", "replay"),
                            ("randomize_ratio_paired", "closed_nominal")):
        if "closed" in per_repeat and reference in per_repeat:
            ratios = [c / r for c, r in zip(per_repeat["closed"], per_repeat[reference])]
            row[name] = statistics.median(ratios)
            row[f"{name}_ci95"] = median_interval(ratios)
    for tick in ("jax", "numba"):  # native: the tick the preset does not use, measured beside it
        other = row.get(f"closed_loop_{tick}_tick_steps_per_s")
        if other is not None:
            row[f"ratio_{tick}_tick"] = other / raw if raw else None
    cpu = {name: median_cpu_us_per_step(s) for name, s in samples.items()}
    raw_cpu = [cpu[k] for k in RAW_MEASURES if k in cpu]
    # Physics CPU time per step (the cheaper loop) over closed-loop CPU time per step: the ratio a machine with
    # no other load would give, robust to other processes taking the CPU.
    row["cpu_ratio"] = min(raw_cpu) / cpu["closed"] if raw_cpu and "closed" in cpu else None
    if row["backend"] == "native":
        replay = row.get("replay_steps_per_s")
        row["ratio_replay"] = closed / replay if replay and closed else None
        # The same ratio in CPU time (physics CPU over closed-loop CPU for the same steps): what a machine with
        # idle cores would give, robust to other processes taking the CPU.
        row["cpu_ratio_replay"] = cpu["replay"] / cpu["closed"] if "replay" in cpu and "closed" in cpu else None
    env = config.env
    row.update({
        "model_variant": env.model_variant, "physics_dt_s": env.physics_dt_s, "control_dt_s": env.control_dt_s,
        "episode_steps": env.episode_steps, "cpu_us_per_step": cpu,
        "samples": {k: [[n, round(w, 4), round(c, 4)] for n, w, c in v] for k, v in samples.items()},
        "loadavg": [load_before, loadavg()],
    })
    return row


# ---------------------------------------------------------------------------------------------


def _fmt(value, scale: float = 1.0, digits: int = 0) -> str:
    return "-" if value is None else f"{value / scale:,.{digits}f}"


def print_table(rows: list[dict]) -> None:
    header = ("backend", "tick", "batch", "raw", "replay", "closed", "other tick", "generation",
              "ratio", "paired", "other ratio", "ratio_replay", "compile s")
    print(" | ".join(f"{h:>11}" for h in header))
    for row in rows:
        tick = row.get("native_tick", "-")
        other = "numba" if tick == "jax" else "jax"
        cells = (row["backend"], tick, str(row["batch"]), _fmt(row.get("raw_steps_per_s")),
                 _fmt(row.get("replay_steps_per_s")), _fmt(row.get("closed_loop_steps_per_s")),
                 _fmt(row.get(f"closed_loop_{other}_tick_steps_per_s")),
                 _fmt(row.get("generation_samples_per_s")), _fmt(row.get("ratio"), digits=3),
                 _fmt(row.get("ratio_paired"), digits=3),
                 _fmt(row.get(f"ratio_{other}_tick"), digits=3), _fmt(row.get("ratio_replay"), digits=3),
                 _fmt(row.get("compile_s"), digits=1))
        print(" | ".join(f"{c:>11}" for c in cells), flush=True)
        if row.get("randomize_ratio") is not None:
            print(f"  randomized: closed {_fmt(row.get('closed_loop_steps_per_s'))} against "
                  f"{_fmt(row.get('closed_loop_nominal_steps_per_s'))} without the randomization: randomize_ratio "
                  f"{_fmt(row['randomize_ratio'], digits=3)} (paired {_fmt(row.get('randomize_ratio_paired'), digits=3)})",
                  flush=True)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    import jax

    on_accelerator = jax.default_backend() != "cpu"
    backends = ("native", "mjx") if args.backend == "all" else (args.backend,)
    rows = []
    for backend in backends:
        if args.batch:
            batches = args.batch
        elif backend == "mjx":
            batches = [1024, 4096, 16384] if on_accelerator else [64]
        else:
            batches = [64, 128, 256]
        for batch in batches:
            print(f"{backend} batch {batch} ...", file=sys.stderr, flush=True)
            rows.append((bench_native if backend == "native" else bench_mjx)(args, batch))
            print_table(rows[-1:])
            if args.json:  # rewritten after every row, so a run cut short keeps what it measured
                pathlib.Path(args.json).write_text(json.dumps(rows, indent=2))
    print()
    print_table(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
