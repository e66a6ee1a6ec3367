"""Training checkpoints on orbax: the full state, the mean parameters, the resolved config, metadata.

A run directory holds one directory per saved generation, `gen_000120/`, each written by orbax
to a temporary directory and renamed into place when complete, verified by reading it back, and
never overwritten; only the newest `keep` are kept. Inside one checkpoint:
    params/    {'mean': (P,) float32}: what evaluation needs, readable without any template
    state/     the training state pytree (ES state, optimizer state, PRNG key data, ...), optional
    config/    the resolved config (JSON)
    metadata/  JSON: generation, num_params, params_sha256, state_sha256, plus the caller's own
               (e.g. best_return)
Nothing in it refers to the directory it was written in: checkpoint directories can be moved,
copied and committed (the shipped policy is one).

    manager = CheckpointManager(run_dir, keep=3)
    manager.save(generation, state, state.mean, config_dict, {"best_return": 123.0})
    state, config_dict, metadata = manager.restore_latest(template=initial_state)
    mean, config_dict, metadata = load_params("runs/walk")   # run dir or checkpoint dir

Multi-process runs: only process 0 should save; any process may read (or use
`es.distributed.broadcast_state` after process 0 restores).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import pathlib
import re
import shutil
import time
import warnings
from typing import Any, Callable, Sequence

import jax
import numpy as np
import orbax.checkpoint as ocp

from hzd_mjx import rundir
from hzd_mjx.config import PolicyConfig
from hzd_mjx.hzd.policy import count_params

PREFIX = "gen_"
_NAME = re.compile(rf"^{PREFIX}(\d+)$")  # orbax's temporaries (gen_000120.orbax-checkpoint-tmp-...) never match
_RESERVED = ("generation", "num_params", "params_sha256", "state_sha256", "state_spec", "has_state")


class CheckpointError(RuntimeError):
    """A checkpoint path is missing, damaged or would be overwritten; the message names it."""


def params_sha256(vector: Any) -> str:
    """sha256 (hex) of a 1-D parameter vector's float32 little-endian bytes."""
    vector = np.asarray(vector)
    if vector.ndim != 1:
        raise ValueError(f"params_sha256: expected a 1-D parameter vector, got shape {vector.shape}")
    return hashlib.sha256(vector.astype("<f4").tobytes()).hexdigest()


def _is_key(leaf: Any) -> bool:
    return jax.dtypes.issubdtype(getattr(leaf, "dtype", None), jax.dtypes.prng_key)


def _storable(tree: Any) -> Any:
    """Numpy leaves; typed PRNG keys as their raw key data."""
    return jax.tree.map(lambda leaf: np.asarray(jax.random.key_data(leaf) if _is_key(leaf) else leaf), tree)


def _storable_template(tree: Any) -> Any:
    def convert(leaf: Any) -> Any:
        if _is_key(leaf):
            leaf = jax.eval_shape(jax.random.key_data, leaf)
        if hasattr(leaf, "shape") and hasattr(leaf, "dtype"):  # arrays and jax.ShapeDtypeStruct
            return np.zeros(leaf.shape, leaf.dtype)
        return np.zeros_like(np.asarray(leaf))

    return jax.tree.map(convert, tree)


def _rewrap(restored: Any, template: Any) -> Any:
    """Restored numpy leaves -> the template's leaf kinds (typed keys rewrapped, jax arrays placed alike)."""

    def convert(data: np.ndarray, leaf: Any) -> Any:
        if _is_key(leaf):
            data = jax.random.wrap_key_data(data, impl=jax.random.key_impl(leaf))
        if isinstance(leaf, jax.Array):
            return jax.device_put(data, leaf.sharding)
        return data

    return jax.tree.map(convert, restored, template)


def _tree_sha256(storable: Any) -> str:
    digest = hashlib.sha256()
    for leaf in jax.tree.leaves(storable):
        digest.update(f"{leaf.dtype.str}{leaf.shape}".encode())
        digest.update(np.ascontiguousarray(leaf).tobytes())
    return digest.hexdigest()


def _checkpointer() -> ocp.Checkpointer:
    # Only this process takes part: no barriers with other processes of a multi-process run.
    me = jax.process_index()
    options = ocp.options.MultiprocessingOptions(primary_host=me, active_processes={me})
    handler = ocp.CompositeCheckpointHandler(
        composite_options=ocp.CompositeOptions(multiprocessing_options=options),
        params=ocp.StandardCheckpointHandler(multiprocessing_options=options),
        state=ocp.StandardCheckpointHandler(multiprocessing_options=options),
        config=ocp.JsonCheckpointHandler(multiprocessing_options=options),
        metadata=ocp.JsonCheckpointHandler(multiprocessing_options=options),
    )
    return ocp.Checkpointer(handler, multiprocessing_options=options)


def _drop_orbax_records(record: logging.LogRecord) -> bool:
    return "orbax" not in record.pathname


@contextlib.contextmanager
def _orbax_errors_raised_not_logged():
    """orbax's own log records (its threads log a failed write with a traceback) are dropped meanwhile: the
    error is raised to the caller, who reports it in one line."""
    logger = logging.getLogger("absl")
    logger.addFilter(_drop_orbax_records)
    try:
        yield
    finally:
        logger.removeFilter(_drop_orbax_records)


def _is_checkpoint_dir(path: pathlib.Path) -> bool:
    return (path / "metadata").is_dir() and (path / "params").is_dir()


def _spec(storable: Any) -> list[str]:
    return [f"{leaf.dtype.str}{list(leaf.shape)}" for leaf in jax.tree.leaves(storable)]


# (template, convert) pairs of a state's older layouts: a checkpoint saved in one is restored into its template
# and handed back as convert(restored).
Layouts = Sequence[tuple[Any, Callable[[Any], Any]]]


class _NotThisState(CheckpointError):
    """The checkpoint is intact but cannot fill the given template (parameters only, or another state)."""


def _read(path: pathlib.Path, state_template: Any = None, raw_state: bool = False,
          num_params: int | None = None, layouts: Layouts = ()) -> tuple[np.ndarray, Any, dict, dict]:
    """Reads and verifies one checkpoint directory -> (mean, state or None, config, metadata).

    state_template: restore the state into this pytree's structure. raw_state: restore it as
    saved (nested dicts), only to check it is readable. num_params: the parameter count expected,
    checked before any array is read. layouts: older (template, convert) pairs: a state saved in one
    is restored into its template and returned as convert(state). Raises on damage (any exception
    but _NotThisState).
    """
    checkpointer = _checkpointer()
    metadata = checkpointer.restore(path.resolve(), args=ocp.args.Composite(metadata=ocp.args.JsonRestore()))["metadata"]
    if num_params is not None and metadata["num_params"] != num_params:
        raise _NotThisState(f"checkpoint: {path}: holds {metadata['num_params']} parameters, the config's policy has {num_params}")
    items = {"params": ocp.args.StandardRestore(), "config": ocp.args.JsonRestore()}
    if state_template is not None:
        if not metadata["has_state"]:
            raise _NotThisState(f"checkpoint: {path}: holds parameters only, no training state to restore")
        saved = metadata["state_spec"]
        convert = None
        for old_template, old_convert in layouts:
            if _spec(_storable_template(old_template)) == saved:
                state_template, convert = old_template, old_convert
        template = _storable_template(state_template)
        wanted = _spec(template)
        if saved != wanted:
            i = next((i for i, (a, b) in enumerate(zip(saved, wanted)) if a != b), min(len(saved), len(wanted)))
            first = f"leaf {i}: saved {saved[i] if i < len(saved) else 'none'}, template {wanted[i] if i < len(wanted) else 'none'}"
            raise _NotThisState(f"checkpoint: {path}: the template does not match the saved state "
                                f"({len(saved)} vs {len(wanted)} leaves; {first})")
        items["state"] = ocp.args.StandardRestore(template)
    elif raw_state and metadata["has_state"]:
        items["state"] = ocp.args.StandardRestore()
    restored = checkpointer.restore(path.resolve(), args=ocp.args.Composite(**items))
    mean = np.asarray(restored["params"]["mean"], np.float32)
    if mean.shape != (metadata["num_params"],) or params_sha256(mean) != metadata["params_sha256"]:
        raise CheckpointError(f"checkpoint: {path}: the parameters do not match their recorded sha256")
    state = None
    if state_template is not None:
        storable = restored["state"]
        if _tree_sha256(storable) != metadata["state_sha256"]:
            raise CheckpointError(f"checkpoint: {path}: the training state does not match its recorded sha256")
        state = _rewrap(storable, state_template)
        if convert is not None:
            state = convert(state)
    return mean, state, restored["config"], metadata


def _is_damaged(path: pathlib.Path) -> bool:
    try:
        _read(path, raw_state=True)
        return False
    except Exception:  # noqa: BLE001 - any failure to read means damaged
        return True


def _warn_damaged(path: pathlib.Path, error: Exception, action: str) -> None:
    reason = str(error).splitlines()[0][:200] if str(error) else ""
    warnings.warn(f"checkpoint: {path} is damaged ({type(error).__name__}: {reason}); {action}", stacklevel=3)


def _generations(run_dir: pathlib.Path) -> list[int]:
    if not run_dir.is_dir():
        return []
    found = (_NAME.match(child.name) for child in run_dir.iterdir() if child.is_dir())
    return sorted(int(match.group(1)) for match in found if match)


class CheckpointManager:
    """Saves and restores the checkpoints of one run directory, keeping the newest `keep`."""

    def __init__(self, run_dir: str | pathlib.Path, keep: int = 3):
        if keep < 1:
            raise ValueError(f"CheckpointManager: keep must be >= 1, got {keep}")
        self.run_dir = pathlib.Path(run_dir)
        self.keep = keep

    def path(self, generation: int) -> pathlib.Path:
        return self.run_dir / f"{PREFIX}{generation:06d}"

    def generations(self) -> list[int]:
        """Generations with a complete checkpoint directory, oldest first (not verified)."""
        return _generations(self.run_dir)

    def save(self, generation: int, state: Any, params: Any, config_dict: dict, metadata: dict | None = None) -> pathlib.Path:
        """Writes checkpoint `generation` and prunes to the newest `keep`; returns its directory.

        state: any pytree of arrays (typed PRNG keys allowed), or None for a parameters-only
        checkpoint. params: (P,) the mean parameter vector. config_dict: JSON-able resolved config.
        metadata: small JSON-able extras (e.g. best_return). Saving the newest generation again
        with the same parameters is a no-op; saving over an intact existing or newer generation is
        an error (damaged ones are first moved aside to `<name>.damaged-<time>`).
        """
        mean = np.asarray(params, np.float32)
        sha = params_sha256(mean)
        later = [g for g in self.generations() if g >= generation]
        if (later == [generation] and not _is_damaged(self.path(generation))
                and _read_metadata(self.path(generation))["params_sha256"] == sha):
            return self.path(generation)
        for g in later:
            if not _is_damaged(self.path(g)):
                raise CheckpointError(f"checkpoint: generation {generation} is not newer than {self.path(g)}; "
                                      "refusing to overwrite (use a new run directory)")
        for g in later:
            # A run resumed from an older checkpoint (the newer ones damaged) reaches them again.
            path = self.path(g)
            aside = path.with_name(f"{path.name}.damaged-{time.strftime('%Y%m%d-%H%M%S')}")
            warnings.warn(f"checkpoint: {path} is damaged; moved to {aside.name} before saving generation {generation}", stacklevel=2)
            path.rename(aside)
        # numpy / jax scalars -> plain numbers, so the metadata is JSON.
        metadata = {k: v.item() if isinstance(v, (np.generic, jax.Array)) and np.ndim(v) == 0 else v for k, v in (metadata or {}).items()}
        clash = sorted(set(metadata) & set(_RESERVED))
        if clash:
            raise ValueError(f"CheckpointManager.save: metadata keys {clash} are reserved")
        storable = None if state is None else _storable(state)
        metadata.update(
            generation=int(generation),
            num_params=int(mean.shape[0]),
            params_sha256=sha,
            state_sha256=None if storable is None else _tree_sha256(storable),
            state_spec=None if storable is None else _spec(storable),
            has_state=storable is not None,
        )
        items = {
            "params": ocp.args.StandardSave({"mean": mean}),
            "config": ocp.args.JsonSave(config_dict),
            "metadata": ocp.args.JsonSave(metadata),
        }
        if storable is not None:
            items["state"] = ocp.args.StandardSave(storable)
        path = self.path(generation)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        try:
            with _orbax_errors_raised_not_logged():
                _checkpointer().save(path.resolve(), args=ocp.args.Composite(**items))
        except (OSError, ValueError) as error:  # a full disk: OSError from files, ValueError from tensorstore
            reason = str(error).splitlines()[0][:200] if str(error) else ""
            raise CheckpointError(f"checkpoint: {path}: cannot be written ({type(error).__name__}: {reason}); "
                                  "the previous checkpoints are intact") from None
        _read(path, state)  # verify: raises if what landed on disk differs from what was given
        for old in self.generations()[: -self.keep]:
            shutil.rmtree(self.path(old))
        return path

    def restore_latest(self, template: Any, num_params: int | None = None, layouts: Layouts = ()) -> tuple[Any, dict, dict]:
        """The newest valid checkpoint's (state, config_dict, metadata); reads only.

        template: a pytree like the saved state (e.g. a freshly initialised one); restored leaves
        take its kinds (typed keys are rewrapped, jax arrays get its shardings). num_params: the
        caller's policy size; a checkpoint of another size is refused naming both counts. layouts: the
        state's older layouts, (template, convert) pairs; a checkpoint saved in one is restored into that
        template and returned converted (`convert(state)`, in the current layout). A damaged
        checkpoint is reported with a warning naming it and the previous one is tried (the next
        `save` of that generation moves the damaged one aside). Raises CheckpointError if none is
        valid, or at once if the newest intact one does not fit the template.
        """
        for generation in reversed(self.generations()):
            path = self.path(generation)
            try:
                _, state, config_dict, metadata = _read(path, template, num_params=num_params, layouts=layouts)
                return state, config_dict, metadata
            except _NotThisState:
                raise
            except Exception as error:  # noqa: BLE001 - any failure to read means damaged
                _warn_damaged(path, error, "using the previous checkpoint")
        if not self.generations():
            raise CheckpointError(f"checkpoint: no valid checkpoint in {self.run_dir}")
        names = ", ".join(self.path(g).name for g in self.generations())
        raise CheckpointError(f"checkpoint: every checkpoint in {self.run_dir} is damaged ({names}); nothing was changed: "
                              "restore one, or start a new run in another --run-dir")


def _read_metadata(path: pathlib.Path) -> dict:
    return _checkpointer().restore(path.resolve(), args=ocp.args.Composite(metadata=ocp.args.JsonRestore()))["metadata"]


def resolve_checkpoint(path: str | pathlib.Path) -> pathlib.Path:
    """A checkpoint directory, or a run directory's newest checkpoint whose parameters verify (its `best/`
    when it holds no numbered checkpoint, as a shipped run directory does)."""
    path = pathlib.Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint: no such file or directory: {path}")
    if _is_checkpoint_dir(path):
        return path
    generations = _generations(path)
    if not generations and _is_checkpoint_dir(path / rundir.BEST_DIR):
        return path / rundir.BEST_DIR
    for generation in reversed(generations):
        candidate = path / f"{PREFIX}{generation:06d}"
        try:
            _read(candidate)
            return candidate
        except Exception as error:  # noqa: BLE001
            _warn_damaged(candidate, error, "trying the previous checkpoint")
    raise CheckpointError(f"checkpoint: no valid checkpoint in {path}")


def _config_num_params(config_dict: Any) -> int | None:
    """The parameter count of the policy a saved config describes; None if it has no policy section."""
    policy = config_dict.get("policy") if isinstance(config_dict, dict) else None
    if not isinstance(policy, dict):
        return None
    hidden_sizes = policy.get("hidden_sizes", PolicyConfig().hidden_sizes)
    if not isinstance(hidden_sizes, (list, tuple)) or not all(isinstance(h, int) for h in hidden_sizes):
        return None  # not a valid config: from_dict says why
    return count_params(tuple(hidden_sizes))


def load_params(path: str | pathlib.Path) -> tuple[np.ndarray, dict, dict]:
    """(mean (P,) float32, config_dict, metadata) of a checkpoint or run directory, without a template.

    Raises CheckpointError if the saved config's policy (policy.hidden_sizes) has another parameter count.
    """
    resolved = resolve_checkpoint(path)
    try:
        mean, _, config_dict, metadata = _read(resolved)
    except CheckpointError:
        raise
    except Exception as error:  # noqa: BLE001
        raise CheckpointError(f"checkpoint: {resolved}: cannot be read ({type(error).__name__})") from None
    expected = _config_num_params(config_dict)
    if expected is not None and mean.shape[0] != expected:
        raise CheckpointError(f"checkpoint: {resolved}: holds {mean.shape[0]} parameters, its config's policy "
                              f"(policy.hidden_sizes) has {expected}")
    return mean, config_dict, metadata


def restore(path: str | pathlib.Path, template: Any, layouts: Layouts = ()) -> tuple[Any, dict, dict]:
    """(state, config_dict, metadata) of one checkpoint directory (or a run directory's newest valid);
    layouts as in `CheckpointManager.restore_latest`."""
    resolved = resolve_checkpoint(path)
    try:
        _, state, config_dict, metadata = _read(resolved, template, layouts=layouts)
    except CheckpointError:
        raise
    except Exception as error:  # noqa: BLE001
        raise CheckpointError(f"checkpoint: {resolved}: cannot be restored with this template ({type(error).__name__})") from None
    return state, config_dict, metadata
