"""What the command-line entry points (train, info, curve) share: one-line errors and their exit status.

Exit status 2 is bad input (the command line, the config, or a file or directory it names); 1 is a failure
of the work itself (an error while training or writing its output). Either comes with one line on stderr.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import tempfile

EXIT_FAILURE = 1
EXIT_USAGE = 2


class UsageError(ValueError):
    """Bad command-line input; the message is one line and names the option."""


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser, its errors raised as one-line UsageError instead of printed with the usage."""

    def error(self, message: str):
        raise UsageError(f"{message} (see --help)")


def _write_problem(directory: pathlib.Path) -> str | None:
    """Why files cannot be written in `directory` (or in it once created), or None."""
    existing = directory
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        return f"{existing} is not a directory"
    try:  # a real try, not os.access: root passes that test where writes still fail (read-only mounts, /proc)
        os.rmdir(tempfile.mkdtemp(prefix=".write-probe-", dir=existing))
    except OSError as error:
        return f"{existing} is not writable ({error.strerror})"
    return None


def check_writable_dir(path: str | pathlib.Path, option: str) -> None:
    """Raises UsageError naming `option` unless `path` is a directory we can write in, or can create."""
    problem = _write_problem(pathlib.Path(path))
    if problem:
        raise UsageError(f"{option} {path}: {problem}")


def check_writable_file(path: str | pathlib.Path, option: str) -> None:
    """Raises UsageError naming `option` unless `path` is a file we can write (create or replace)."""
    path = pathlib.Path(path)
    if path.is_dir():
        problem = "is a directory"
    elif path.exists():
        problem = None if os.access(path, os.W_OK) else "is not writable"
    else:
        problem = _write_problem(path.parent)
    if problem:
        raise UsageError(f"{option} {path}: {problem}")


def help_epilog(examples: tuple[str, ...], notes: str = "") -> str:
    """The epilog of a command's --help: `notes` (a paragraph or none), then `examples` (command lines,
    each with an optional `# comment`) under "examples:", last, so that --help ends with them."""
    lines = [notes.strip(), ""] if notes.strip() else []
    return "\n".join([*lines, "examples:", *(f"  {example}" for example in examples)])
