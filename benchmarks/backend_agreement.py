"""MJX against native on the same candidates and the same episodes: ranks, returns, falls.

    python benchmarks/backend_agreement.py --population 64                       # untrained, stage 1
    python benchmarks/backend_agreement.py --params checkpoints/cassie_walk --stage tracking --population 64
    python benchmarks/backend_agreement.py --population 64 --json untrained.json

ES only needs the backends to order candidates alike (centred ranks), so the figures are per candidate. The
population is what a generation asks: an antithetic ES population (`OpenAIES.ask`, the stage's sigma and
output-bias scale) around a fresh initialisation (`train.seed`) or around --params' mean, with the member keys
a generation draws (pairs share their episode). Both backends run the preset's training model at its rates
(`env.physics_dt_s`, `env.model_variant`, `env.solver_iterations`): native with the numba tick (float64
MuJoCo), MJX in float32. Reported:

- `spearman`: the rank correlation of the members' returns;
- `mean_return_rel_diff`: (mean MJX return - mean native return) / mean native return;
- `median_abs_rel_diff`: the median over members of |MJX - native| / native;
- `same_outcome`: the fraction of members that fell on both or lived to the end on both;
- `mean_fall_s`: each backend's mean episode length (s), and `median_abs_fall_diff_s` over the members that
  fell on either backend.

Nothing is asserted; tests/test_backends.py checks a short episode in CI.
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="recipe", help="preset name or YAML file (default: recipe)")
    parser.add_argument("--stage", default=None, help="a stage's name or 1-based index (default: the first)")
    parser.add_argument("--params", default=None, help="centre the population on this checkpoint's mean")
    parser.add_argument("--population", type=int, default=64, help="members (even)")
    parser.add_argument("--seed", type=int, default=0, help="train.seed: the fresh mean and the generation key")
    parser.add_argument("--episode-s", type=float, default=None, help="episode length, s (default: the stage's)")
    parser.add_argument("--json", help="write the figures and the per-member rows here")
    parser.add_argument("overrides", nargs="*", help="KEY=VALUE config overrides, applied to the base config")
    args = parser.parse_args(argv)
    if args.population < 2 or args.population % 2:
        parser.error(f"--population must be an even number >= 2, got {args.population}")
    if args.episode_s is not None and args.episode_s <= 0:
        parser.error("--episode-s must be > 0")
    return args


def stage_index(config, stage: str | None) -> int:
    """The 0-based index of --stage in config.train.stages (a name or a 1-based number)."""
    stages = config.train.stages
    if stage is None or not stages:
        if stage is not None:
            raise SystemExit(f"backend_agreement: --stage {stage}: the config has no train.stages")
        return 0
    names = [s.name for s in stages]
    if stage in names:
        return names.index(stage)
    if stage.isdigit() and 1 <= int(stage) <= len(stages):
        return int(stage) - 1
    raise SystemExit(f"backend_agreement: --stage {stage}: expected one of {names} or 1..{len(stages)}")


def ranks(x):
    import numpy as np

    order = np.argsort(x, kind="stable")
    r = np.empty(len(x))
    r[order] = np.arange(len(x))
    return r


def compare(native, mjx, physics_dt_s: float, episode_steps: int) -> dict:
    """Figures of two RolloutResults of the same members (numpy)."""
    import numpy as np

    rn, rm = np.asarray(native.total_return, float), np.asarray(mjx.total_return, float)
    ln, lm = np.asarray(native.length_steps) * physics_dt_s, np.asarray(mjx.length_steps) * physics_dt_s
    end = episode_steps * physics_dt_s - 1e-6
    lived_n, lived_m = ln >= end, lm >= end
    fell = ~(lived_n & lived_m)
    spearman = float(np.corrcoef(ranks(rn), ranks(rm))[0, 1]) if rn.std() > 0 and rm.std() > 0 else float("nan")
    return {
        "spearman": spearman,
        "mean_return": {"native": float(rn.mean()), "mjx": float(rm.mean())},
        "mean_return_rel_diff": float((rm.mean() - rn.mean()) / rn.mean()),
        "median_abs_rel_diff": float(np.median(np.abs(rm - rn) / np.maximum(np.abs(rn), 1e-9))),
        "same_outcome": float(np.mean(lived_n == lived_m)),
        "lived_to_end": {"native": float(lived_n.mean()), "mjx": float(lived_m.mean())},
        "mean_fall_s": {"native": float(ln.mean()), "mjx": float(lm.mean())},
        "median_abs_fall_diff_s": float(np.median(np.abs(lm - ln)[fell])) if fell.any() else 0.0,
        "diverged": {"native": int(np.sum(native.diverged)), "mjx": int(np.sum(mjx.diverged))},
    }


def measure(args: argparse.Namespace) -> dict:
    import dataclasses

    import jax
    import numpy as np

    from hzd_mjx import checkpoint, config as config_lib, es
    from hzd_mjx.backends import make_backend
    from hzd_mjx.hzd.policy import make_policy

    base = config_lib.load_config(args.config, [*args.overrides, f"train.seed={args.seed}"])
    index = stage_index(base, args.stage)
    config = config_lib.stage_config(base, index) if base.train.stages else base
    env = config.env
    if args.episode_s is not None:
        env = dataclasses.replace(env, episode_steps=int(round(args.episode_s / env.control_dt_s)) * env.substeps)
    config = dataclasses.replace(config, env=env, es=dataclasses.replace(config.es, population_size=args.population))
    policy = make_policy(config.policy)
    strategy, es_params = es.make_policy_es(config.es, policy)
    key_init, key_generation = jax.random.split(jax.random.PRNGKey(args.seed))
    mean = checkpoint.load_params(args.params)[0] if args.params else policy.init(key_init)
    state = strategy.init(np.asarray(mean, np.float32), es_params)
    keys, population, _ = es.ask_generation(strategy, key_generation, state, es_params)
    population = np.asarray(population)

    results, timing = {}, {}
    for name in ("native", "mjx"):
        backend = make_backend(config, name, num_envs=args.population)
        start = time.perf_counter()
        results[name] = jax.tree.map(np.asarray, backend.evaluate(population, keys))
        timing[name] = time.perf_counter() - start
        print(f"{name}: {timing[name]:.1f} s (with compiling)", flush=True)
    figures = compare(results["native"], results["mjx"], env.physics_dt_s, env.episode_steps)
    stage_name = config.train.stages[index].name if config.train.stages else None
    return {
        "config": args.config, "stage": stage_name, "params": args.params, "population": args.population,
        "seed": args.seed, "sigma": float(config.es.sigma), "episode_s": env.episode_steps * env.physics_dt_s,
        "physics_dt_s": env.physics_dt_s, "model_variant": env.model_variant,
        "solver_iterations": env.solver_iterations, "ls_iterations": env.ls_iterations,
        "wall_s": timing, **figures,
        "members": {name: {"return": r.total_return.tolist(), "length_s": (r.length_steps * env.physics_dt_s).tolist()}
                    for name, r in results.items()},
    }


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    row = measure(args)
    print(json.dumps({k: v for k, v in row.items() if k != "members"}, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(row, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
