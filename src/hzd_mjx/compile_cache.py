"""XLA's persistent compilation cache for the command-line tools: a program compiled once is loaded from disk
by every later process that compiles the same program (a resumed run, each gate's process, the next
evaluation), instead of compiled again.

`configure` runs first in `python -m hzd_mjx.train`, `hzd_mjx.evaluate` and `hzd_mjx.play`, before JAX is
imported, and sets JAX's own environment variables, which the processes they start (gates, workers) inherit:

- the cache folder: $HZD_MJX_COMPILE_CACHE if set (`off` turns the cache off), else
  $XDG_CACHE_HOME/hzd_mjx/xla (default ~/.cache/hzd_mjx/xla); a JAX_COMPILATION_CACHE_DIR already set wins;
- compiles of 1 s or more are cached (JAX's own threshold: caching the many tiny compiles of eager MJX
  calls cost more than it saved, 177 s against 101 s in one test), in at most CACHE_MAX_BYTES (least
  recently used go first);
- XLA's C++ log shows errors only (TF_CPP_MIN_LOG_LEVEL=2, unless set): loading a cached program logs a
  warning line per program ("Assume version compatibility"), which would bury a run's own output.

An entry is keyed by the program, JAX's version and its flags, so it is only reused for the same program on the
same software; deleting the folder is always safe.
"""

from __future__ import annotations

import os
import pathlib
import sys

ENV = "HZD_MJX_COMPILE_CACHE"
CACHE_MAX_BYTES = 4 * 2**30


def cache_dir() -> pathlib.Path | None:
    """The folder `configure` uses, or None when $HZD_MJX_COMPILE_CACHE is `off`."""
    chosen = os.environ.get(ENV, "")
    if chosen.lower() == "off":
        return None
    if chosen:
        return pathlib.Path(chosen).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache"
    return pathlib.Path(base) / "hzd_mjx" / "xla"


def configure() -> str | None:
    """Turns the cache on for this process and its children (module docstring); returns its folder, or None when
    it is off. Call before JAX is imported; if it already is, the folder is set through jax.config, and XLA's
    log level stays what it was."""
    folder = os.environ.get("JAX_COMPILATION_CACHE_DIR") or cache_dir()
    if folder is None:
        return None
    folder = str(folder)
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", folder)
    os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(CACHE_MAX_BYTES))
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    jax = sys.modules.get("jax")
    if jax is not None:
        jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
    return os.environ["JAX_COMPILATION_CACHE_DIR"]
