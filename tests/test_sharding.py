"""Scale-out: 2 simulated local devices and 2 local processes (gloo) reproduce the single-device result.

XLA flags and jax.distributed must be set before JAX starts, so those runs are subprocesses
executing this file's `__main__` branch; the single-device reference is computed here.
"""

from __future__ import annotations

import json
import os
import pathlib
import socket
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hzd_mjx import checkpoint, es
from hzd_mjx.config import ConfigError, ESConfig

POPULATION, NUM_PARAMS, NUM_GENERATIONS = 16, 32, 3


def problem():
    strategy, params = es.make_es(ESConfig(population_size=POPULATION, sigma=0.1, learning_rate=0.05), NUM_PARAMS)
    target = jnp.linspace(-1.0, 1.0, NUM_PARAMS)

    def evaluate(keys, population):
        # The key-dependent term makes the result depend on which member got which key.
        offset = jax.vmap(lambda k: jax.random.normal(k))(keys)
        fitness = -jnp.sum((population - target) ** 2, axis=1) + 0.1 * offset
        return fitness, fitness

    state = strategy.init(jnp.zeros(NUM_PARAMS), params)
    keys = jax.random.split(jax.random.key(5), NUM_GENERATIONS)
    return strategy, params, evaluate, state, keys


def reference_mean() -> np.ndarray:
    strategy, params, evaluate, state, keys = problem()
    generation = es.make_generation_fn(strategy, evaluate)
    for key in keys:
        state, _ = generation(key, state, params)
    return np.asarray(state.mean)


def run_workers(commands: list[list[str]], device_count: int) -> list[subprocess.CompletedProcess]:
    env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={device_count}", JAX_PLATFORMS="cpu")
    procs = [subprocess.Popen([sys.executable, __file__, *cmd], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for cmd in commands]
    results = []
    for proc in procs:
        try:
            out, err = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            for other in procs:
                other.kill()
            raise
        results.append(subprocess.CompletedProcess(proc.args, proc.returncode, out, err))
    for result in results:
        assert result.returncode == 0, result.stderr[-3000:]
    return results


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_population_must_divide_over_devices_and_processes():
    with pytest.raises(ConfigError, match=r"es.population_size: 10 does not divide evenly over 2 process\(es\) x 2 device\(s\) = 4"):
        es.distributed.check_divisible(10, num_devices=2, num_processes=2)
    es.distributed.check_divisible(12, num_devices=2, num_processes=2)
    keys, population = jnp.zeros((6, 2), jnp.uint32), jnp.arange(6.0)[:, None]
    with pytest.raises(ConfigError, match="es.population_size: 6"):
        es.distributed.process_slice((keys, population), process_index=0, num_processes=4)
    _, share = es.distributed.process_slice((keys, population), process_index=2, num_processes=3)
    np.testing.assert_array_equal(share[:, 0], [4.0, 5.0])


@pytest.mark.slow
def test_two_local_devices_match_one(tmp_path):
    (result,) = run_workers([["devices", str(tmp_path)]], device_count=2)
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report["num_devices"] == 2 and report["eval_devices"] == 2
    reference = reference_mean()
    for name in ("fused_mesh", "scan_mesh", "split_mesh", "fused_plain"):
        np.testing.assert_allclose(np.load(tmp_path / f"{name}.npy"), reference, rtol=1e-5, atol=1e-6, err_msg=name)


@pytest.mark.slow
def test_two_processes_match_one(tmp_path):
    port = free_port()
    run_workers([["process", str(i), str(port), str(tmp_path)] for i in range(2)], device_count=2)
    means = [np.load(tmp_path / f"process_{i}.npy") for i in range(2)]
    np.testing.assert_array_equal(means[0], means[1])  # every process holds the identical state
    np.testing.assert_allclose(means[0], reference_mean(), rtol=1e-5, atol=1e-6)
    # Process 0 saved a checkpoint mid-run without waiting on process 1.
    loaded, _, metadata = checkpoint.load_params(tmp_path / "run")
    np.testing.assert_array_equal(loaded, means[0])
    assert metadata["generation"] == NUM_GENERATIONS


def _worker_devices(out_dir: pathlib.Path) -> None:
    strategy, params, evaluate, state0, keys = problem()
    mesh = es.distributed.make_mesh()
    results = {}

    generation = es.make_generation_fn(strategy, evaluate, mesh=mesh)
    state = jax.device_put(state0, jax.devices()[0])  # committed to one device: must still work
    for key in keys:
        state, metrics = generation(key, state, params)
    results["fused_mesh"] = state.mean
    eval_devices = len(metrics["eval"].sharding.device_set)

    state, _ = es.make_multi_generation_fn(strategy, evaluate, NUM_GENERATIONS, mesh=mesh)(jax.random.key(5), state0, params)
    results["scan_mesh"] = state.mean

    split = es.make_split_generation_fn(strategy, evaluate, mesh=mesh)
    state = state0
    for key in keys:
        state, _ = split(key, state, params)
    results["split_mesh"] = state.mean

    plain = es.make_generation_fn(strategy, evaluate)
    state = state0
    for key in keys:
        state, _ = plain(key, state, params)
    results["fused_plain"] = state.mean

    for name, mean in results.items():
        np.save(out_dir / f"{name}.npy", np.asarray(mean))
    print(json.dumps({"num_devices": len(jax.devices()), "eval_devices": eval_devices}))


def _worker_process(process_id: int, port: int, out_dir: pathlib.Path) -> None:
    es.distributed.initialize(f"127.0.0.1:{port}", num_processes=2, process_id=process_id)
    assert jax.process_count() == 2 and jax.process_index() == process_id and len(jax.local_devices()) == 2
    strategy, params, evaluate, state, keys = problem()
    generation = es.make_split_generation_fn(strategy, evaluate)  # local mesh of 2 devices x 2 processes
    for key in keys:
        state, _ = generation(key, state, params)
    if process_id == 0:
        checkpoint.CheckpointManager(out_dir / "run").save(int(state.generation), state, state.mean, {"es": {}})
    np.save(out_dir / f"process_{process_id}.npy", np.asarray(state.mean))  # before any broadcast
    broadcast = es.distributed.broadcast_state(state)
    np.testing.assert_array_equal(broadcast.mean, state.mean)
    jax.distributed.shutdown()


if __name__ == "__main__":
    mode, *args = sys.argv[1:]
    if mode == "devices":
        _worker_devices(pathlib.Path(args[0]))
    elif mode == "process":
        _worker_process(int(args[0]), int(args[1]), pathlib.Path(args[2]))
    else:
        raise SystemExit(f"unknown mode {mode!r}")
