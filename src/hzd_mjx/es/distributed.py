"""Scale-out of ES generations: the population over local devices, and over processes/machines.

Local devices: `make_mesh()` gives a 1-D mesh named 'pop'; `generation.make_generation_fn(...,
mesh=mesh)` shards the population's leading axis over it inside the jitted generation.

Processes (multi-controller JAX): every process runs the identical ask (same key, same state),
evaluates only its contiguous slice of the members, gathers everyone's fitness, and runs the
identical tell, so all processes hold the same state without sending parameters around:

    distributed.initialize('10.0.0.1:1234', num_processes=2, process_id=i)   # entry point only
    generation = es.make_split_generation_fn(strategy, evaluate_fn)
    state, metrics = generation(key, state, params)

Keys are per member, so any contiguous split evaluates exactly what one process would. A process
that stops answering makes the collectives here raise `lost_process.LostProcess` on the others.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from hzd_mjx import lost_process
from hzd_mjx.config import ConfigError

AXIS = "pop"


def initialize(coordinator: str, num_processes: int, process_id: int) -> None:
    """Joins a multi-process JAX run (call once, before any other JAX work; never at import).

    coordinator: 'HOST:PORT' of process 0. Uses gloo for CPU collectives, which the gather of
    fitness needs on CPU-only machines.
    """
    if num_processes < 1 or not 0 <= process_id < num_processes:
        raise ValueError(f"distributed.initialize: need 0 <= process_id < num_processes, "
                         f"got process_id={process_id}, num_processes={num_processes}")
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator, num_processes=num_processes, process_id=process_id)


def check_divisible(population_size: int, num_devices: int, num_processes: int) -> None:
    """Raises ConfigError naming es.population_size unless it splits evenly over devices x processes."""
    total = num_devices * num_processes
    if population_size % total:
        raise ConfigError(
            f"config: es.population_size: {population_size} does not divide evenly over "
            f"{num_processes} process(es) x {num_devices} device(s) = {total}; use a multiple of {total}"
        )


def make_mesh(devices: Any = None) -> Mesh:
    """A 1-D mesh named 'pop' over `devices` (default: this process's local devices)."""
    devices = jax.local_devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), (AXIS,))


def replicated_sharding(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec())


def population_sharding(mesh: Mesh) -> NamedSharding:
    """Leading (member) axis split over the mesh, the rest replicated."""
    return NamedSharding(mesh, PartitionSpec(AXIS))


def shard_population(tree: Any, mesh: Mesh) -> Any:
    """Inside jit: constrains every leaf's leading axis to be split over the mesh."""
    return jax.lax.with_sharding_constraint(tree, population_sharding(mesh))


def process_slice(tree: Any, process_index: int | None = None, num_processes: int | None = None) -> Any:
    """This process's contiguous share of every leaf's leading (member) axis.

    With N members and K processes, process k gets rows [k N/K, (k + 1) N/K). Defaults: this
    process, all processes of the run.
    """
    process_index = jax.process_index() if process_index is None else process_index
    num_processes = jax.process_count() if num_processes is None else num_processes
    sizes = {np.shape(leaf)[0] for leaf in jax.tree.leaves(tree)}
    if len(sizes) != 1:
        raise ValueError(f"process_slice: leaves disagree on the number of members: {sorted(sizes)}")
    (population_size,) = sizes
    check_divisible(population_size, 1, num_processes)
    share = population_size // num_processes
    return jax.tree.map(lambda leaf: leaf[process_index * share : (process_index + 1) * share], tree)


def describe_split(population_size: int, num_processes: int, saved_num_processes: int) -> str:
    """The line a resume prints when the process count differs from the checkpoint's: how the population is split."""
    return (f"--resume: the checkpoint was trained by {saved_num_processes} process(es), now {num_processes}: "
            f"each evaluates {population_size // num_processes} of the {population_size} members")


def _collective(fn: Any, *args: Any, **kwargs: Any) -> Any:
    """fn(*args, **kwargs), a collective over the processes; a peer's closed connection raises LostProcess."""
    try:
        return fn(*args, **kwargs)
    except Exception as error:
        lost = lost_process.lost_from_collective(error, jax.process_count(), jax.process_index())
        if lost is None:
            raise
        raise lost from error


def gather_members(local: Any) -> Any:
    """Concatenates every process's member slices in process order: (N/K, ...) -> (N, ...) on all processes.

    Raises lost_process.LostProcess when another process stopped answering."""
    if jax.process_count() == 1:
        return jax.tree.map(np.asarray, local)
    return jax.tree.map(np.asarray, _collective(multihost_utils.process_allgather, local, tiled=True))


def any_process(*flags: bool) -> tuple[bool, ...]:
    """Each flag OR-ed over the processes: the same answer on every process (called by all at the same point).

    Raises lost_process.LostProcess when another process stopped answering."""
    if jax.process_count() == 1:
        return tuple(bool(flag) for flag in flags)
    gathered = gather_members(np.asarray([flags], np.int32))  # (num_processes, len(flags))
    return tuple(bool(value) for value in gathered.any(axis=0))


def broadcast_state(state: Any) -> Any:
    """Process 0's copy of `state` on every process.

    Every process already computes the same state; call this after a restore, or now and then as
    insurance against machines whose floating point differs in the last bit.
    """
    if jax.process_count() == 1:
        return state
    return _collective(multihost_utils.broadcast_one_to_all, state)
