"""numba's on-disk cache for the kernel, stamped with every source file the compiled code depends on.

numba stamps a cached function with its own file alone, and the kernel's functions inline others from
across this package, `backends/native_ffi.py`, `backends/native_loops.py` and constants frozen from
`hzd/`: an edit to kernel/bezier.py would leave a cached `native_loops._rollout` stale. These locators cache the same
functions in the same places as numba's own (NUMBA_CACHE_DIR, the in-tree __pycache__, the user-wide
cache) with one stamp over all those files, so an edit to any of them recompiles all of them.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pathlib

from numba.core import caching

_PACKAGE = pathlib.Path(__file__).resolve().parent.parent  # src/hzd_mjx


def _compiled_sources() -> tuple[pathlib.Path, ...]:
    """The files whose functions are compiled with the kernel's."""
    return (*sorted((_PACKAGE / "kernel").glob("*.py")), *(_PACKAGE / "backends" / name for name in ("native_ffi.py", "native_loops.py")))


def _stamped_sources() -> tuple[pathlib.Path, ...]:
    """The files the stamp covers: the compiled ones and the hzd/ modules whose constants they freeze."""
    return (*_compiled_sources(), *sorted((_PACKAGE / "hzd").glob("*.py")))


@functools.lru_cache(maxsize=None)
def _digest(path: str, mtime_ns: int, size: int) -> str:  # mtime and size: the key, so an edit is re-read
    return hashlib.sha256(pathlib.Path(path).read_bytes()).hexdigest()


def source_stamp() -> tuple[tuple[str, str], ...]:
    """(file name, sha256) of every stamped source."""
    stamp = []
    for path in _stamped_sources():
        st = os.stat(path)
        stamp.append((path.relative_to(_PACKAGE).as_posix(), _digest(str(path), st.st_mtime_ns, st.st_size)))
    return tuple(stamp)


def _stamped(base: type) -> type:
    """numba's locator `base`, for the kernel's files only, with `source_stamp`."""

    class Locator(base):
        def get_source_stamp(self):
            return source_stamp()

        @classmethod
        def from_function(cls, py_func, py_file):
            if pathlib.Path(py_file).resolve() not in _compiled_sources():
                return None
            return super().from_function(py_func, py_file)

    Locator.__name__ = Locator.__qualname__ = f"Kernel{base.__name__}"
    return Locator


LOCATORS = tuple(_stamped(base) for base in (caching.UserProvidedCacheLocator, caching.InTreeCacheLocator,
                                             caching.UserWideCacheLocator))


def install() -> None:
    """Puts `LOCATORS` first in numba's list (once); numba picks a locator when a function is decorated."""
    classes = caching.CacheImpl._locator_classes
    if not any(cls in classes for cls in LOCATORS):
        classes[:0] = LOCATORS
