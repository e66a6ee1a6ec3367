"""`mujoco.mjx`, imported without the notice its optional Warp backend prints.

`from mujoco import mjx` tries to import NVIDIA Warp (`mujoco.mjx.warp`) and, where that package is absent,
prints "Failed to import warp: ..." and "Failed to import mujoco_warp: ..." on standard output. This project
uses MJX's JAX implementation only, which needs neither, so those two lines say nothing about a run; every
module of the project imports MJX from here. Any other output of the import is passed through.
"""

from __future__ import annotations

import contextlib
import io
import sys

_NOTICE_PREFIXES = ("Failed to import warp:", "Failed to import mujoco_warp:")

_captured = io.StringIO()
with contextlib.redirect_stdout(_captured):
    from mujoco import mjx  # noqa: E402
for _line in _captured.getvalue().splitlines():
    if not _line.startswith(_NOTICE_PREFIXES):
        print(_line, file=sys.stdout)

__all__ = ["mjx"]
