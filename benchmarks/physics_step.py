"""The physics step training runs at: one policy's episodes at several physics rates, and their cost.

    python benchmarks/physics_step.py --checkpoint checkpoints/cassie_walk
    python benchmarks/physics_step.py --checkpoint checkpoints/cassie_walk --rates 0.002/0.002 0.001/0.002 --json out.json

A training candidate (issue 24: "the physics step during training"). The checkpoint's policy (its mean, no
perturbation) runs --episodes training episodes on the native backend with the numba tick, under the
checkpoint's own training config (its last stage's, for a staged run: commands, rewards, episode length),
once per rate PHYSICS_DT/CONTROL_DT (s). Every rate sees the same episodes (the same reset keys: starts,
commands). Per rate: the mean episode length (s), the fraction that lived to the end, the mean reward per control
tick, the unweighted reward terms, the wall time, physics steps per second and simulated
seconds per wall second (`sim_s_per_wall_s`, what a training generation's time is proportional to). If a
rate's episodes live as long and score as well as at the rate the policy trained at, that rate's dynamics
are as good a place to train it; the gates judge the result at the paper's rates in any case.
Each rate is run once to compile and once timed; nothing is asserted about time.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True, help="a checkpoint or run directory (its best/)")
    parser.add_argument("--rates", nargs="+", default=["0.001/0.002", "0.002/0.002", "0.0005/0.001"],
                        metavar="PHYSICS_DT/CONTROL_DT", help="physics and control steps, s")
    parser.add_argument("--episodes", type=int, default=128, help="episodes per rate (one native batch)")
    parser.add_argument("--episode-s", type=float, default=None, help="episode length, s (default: the config's)")
    parser.add_argument("--seed", type=int, default=5, help="the reset keys' seed")
    parser.add_argument("--json", help="write the rows here")
    args = parser.parse_args(argv)
    for text in args.rates:
        try:
            physics, control = (float(x) for x in text.split("/"))
        except ValueError:
            parser.error(f"--rates: expected PHYSICS_DT/CONTROL_DT, got {text!r}")
        if not 0 < physics <= control:
            parser.error(f"--rates: {text}: expected 0 < PHYSICS_DT <= CONTROL_DT")
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    return args


def measure(checkpoint_dir: str, rates: list[str], episodes: int, episode_s: float | None, seed: int) -> list[dict]:
    import jax
    import numpy as np

    from hzd_mjx import checkpoint, config as config_lib
    from hzd_mjx.backends import make_backend
    from hzd_mjx.task.core import TASK_TERMS

    mean, config_dict, _ = checkpoint.load_params(checkpoint_dir)
    config = config_lib.from_dict(config_dict)
    if config.train.stages:
        config = config_lib.stage_config(config, len(config.train.stages) - 1)
    duration_s = episode_s or config.env.episode_steps * config.env.physics_dt_s
    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    thetas = np.repeat(np.asarray(mean, np.float32)[None], episodes, axis=0)
    rows = []
    for text in rates:
        physics, control = (float(x) for x in text.split("/"))
        env = dataclasses.replace(config.env, physics_dt_s=physics, control_dt_s=control,
                                  episode_steps=int(round(duration_s / control)) * int(round(control / physics)))
        rate_config = dataclasses.replace(config, env=env)
        backend = make_backend(rate_config, "native", num_envs=episodes)
        backend.evaluate(thetas, keys)  # compiles
        start = time.perf_counter()
        result = backend.evaluate(thetas, keys)
        wall_s = time.perf_counter() - start
        lengths_s = np.asarray(result.length_steps) * physics
        rows.append({
            "physics_dt_s": physics, "control_dt_s": control, "episodes": episodes, "episode_s": duration_s,
            "mean_episode_s": float(lengths_s.mean()), "lived_to_end": float(np.mean(lengths_s >= duration_s - 1e-6)),
            # A return sums one reward per control tick: per tick it compares across rates.
            "reward_per_tick": float(np.sum(result.total_return) / (lengths_s.sum() / control)),
            "terms": dict(zip(TASK_TERMS, np.asarray(result.terms).mean(axis=0).round(4).tolist())),
            "wall_s": wall_s, "steps_per_s": float(np.sum(result.length_steps) / wall_s),
            "sim_s_per_wall_s": float(lengths_s.sum() / wall_s), "loadavg": os.getloadavg()[0],
        })
        row = rows[-1]
        print(f"{text}: mean episode {row['mean_episode_s']:.2f} s, lived {row['lived_to_end']:.3f}, reward per tick "
              f"{row['reward_per_tick']:.4f}, {row['sim_s_per_wall_s']:.1f} sim s per wall s "
              f"({row['steps_per_s']:,.0f} steps/s, {wall_s:.1f} s)", flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    rows = measure(args.checkpoint, args.rates, args.episodes, args.episode_s, args.seed)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
