"""The README and the manual in docs/: the commands they show parse with their CLI's parser and the cheap ones
run; their links and pictures resolve; each CLI's --help ends with examples that parse; the picture script
renders at a small size and says in one line why not where it cannot."""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import pathlib
import re
import shlex
import subprocess
import sys
from unittest import mock

import pytest

from hzd_mjx import config as config_lib
from hzd_mjx import usage

REPO = pathlib.Path(__file__).resolve().parents[1]
README = REPO / "README.md"
DOCS = sorted((REPO / "docs").glob("*.md"))
MAX_README_LINES = 250
MAX_PICTURE_BYTES = 400 * 1024
CLIS = ("train", "evaluate", "play", "info", "curve", "configdoc")
# CLIs with a build_parser(); the others' parsers are caught as their main() builds them.
PARSER_MODULES = {"train": "hzd_mjx.train", "evaluate": "hzd_mjx.evaluate.cli", "play": "hzd_mjx.play.cli"}
MAIN_MODULES = {"info": "hzd_mjx.info", "curve": "hzd_mjx.curve", "configdoc": "hzd_mjx.configdoc"}
PICTURES_SCRIPT = REPO / "experiments" / "readme_pictures.py"


# ---------------------------------------------------------------------------------------------
# Reading the pages.

def code_blocks(page: pathlib.Path, language: str = "bash") -> list[str]:
    """The fenced code blocks of `page` in `language`."""
    return re.findall(rf"^```{language}\n(.*?)^```", page.read_text(), flags=re.M | re.S)


def shell_commands(page: pathlib.Path) -> list[list[str]]:
    """Each command of the page's bash blocks as argv: continuation lines joined, `&&` chains split,
    comments dropped."""
    commands = []
    for block in code_blocks(page):
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            while words:
                cut = words.index("&&") if "&&" in words else len(words)
                commands.append(words[:cut])
                words = words[cut + 1:]
    return [c for c in commands if c]


def hzd_commands(page: pathlib.Path) -> list[tuple[str, list[str]]]:
    """(CLI name, argv) of every `python -m hzd_mjx.NAME ...` command of the page's bash blocks."""
    found = []
    for words in shell_commands(page):
        if len(words) >= 3 and words[0].endswith(("python", "python3")) and words[1] == "-m" \
                and words[2].startswith("hzd_mjx."):
            found.append((words[2].removeprefix("hzd_mjx."), words[3:]))
    return found


class _Parsed(Exception):
    def __init__(self, parser: argparse.ArgumentParser, args: argparse.Namespace | None, error: Exception | None):
        super().__init__()
        self.parser, self.namespace, self.error = parser, args, error


def _caught_parse(name: str, argv: list[str]) -> _Parsed:
    """Runs the CLI's main(argv) until it parses its arguments, and stops it there."""
    original = argparse.ArgumentParser.parse_args

    def parse_args(self, args=None, namespace=None):
        try:
            parsed = original(self, args, namespace)
        except usage.UsageError as error:
            raise _Parsed(self, None, error) from None
        raise _Parsed(self, parsed, None)

    module = importlib.import_module(MAIN_MODULES[name])
    with mock.patch.object(argparse.ArgumentParser, "parse_args", parse_args), pytest.raises(_Parsed) as caught:
        module.main(argv)
    return caught.value


def parser_of(name: str) -> argparse.ArgumentParser:
    if name in PARSER_MODULES:
        return importlib.import_module(PARSER_MODULES[name]).build_parser()
    return _caught_parse(name, []).parser


def parse(name: str, argv: list[str]) -> argparse.Namespace:
    """The CLI's parse of argv; fails the test with argparse's message on bad arguments."""
    if name in PARSER_MODULES:
        try:
            return parser_of(name).parse_args(argv)
        except usage.UsageError as error:
            pytest.fail(f"python -m hzd_mjx.{name} {shlex.join(argv)}: {error}")
    caught = _caught_parse(name, argv)
    if caught.error is not None:
        pytest.fail(f"python -m hzd_mjx.{name} {shlex.join(argv)}: {caught.error}")
    return caught.namespace


def github_anchor(heading: str) -> str:
    """The anchor GitHub gives a markdown heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower().replace("`", ""))
    return text.replace(" ", "-")


def anchors(page: pathlib.Path) -> set[str]:
    return {github_anchor(h) for h in re.findall(r"^#+ (.+)$", page.read_text(), flags=re.M)}


def links(page: pathlib.Path) -> list[str]:
    """The relative targets of the page's markdown links and images (not inside code blocks)."""
    text = re.sub(r"^```.*?^```", "", page.read_text(), flags=re.M | re.S)
    return [t for t in re.findall(r"\]\(([^)\s]+)\)", text) if not t.startswith(("http://", "https://", "mailto:"))]


# ---------------------------------------------------------------------------------------------
# The front page.

def test_readme_is_a_front_page():
    text = README.read_text()
    assert len(text.splitlines()) <= MAX_README_LINES
    pictures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert pictures, "the README shows no picture"
    for picture in pictures:
        path = REPO / picture
        assert path.is_file(), picture
        assert path.stat().st_size <= MAX_PICTURE_BYTES, f"{picture}: {path.stat().st_size} bytes"
    doc_links = {t.split("#")[0] for t in links(README) if t.startswith("docs/") and ".md" in t}
    assert len(doc_links) >= 3, doc_links
    for page in DOCS:
        assert f"docs/{page.name}" in doc_links, f"the README does not link docs/{page.name}"


def test_readme_keeps_no_dated_measurements_or_issue_numbers():
    text = README.read_text()
    assert not re.findall(r"\b20\d\d-\d\d-\d\d\b", text)
    assert not re.findall(r"\bissues? \d+|#\d+\b", text, flags=re.I)


def inline_commands(page: pathlib.Path) -> list[tuple[str, list[str]]]:
    """(CLI name, argv) of every `python -m hzd_mjx.NAME ...` in the page's inline code (which may wrap a line)."""
    spans = re.findall(r"`(python -m hzd_mjx\.[^`]+)`", page.read_text())
    return [(words[2].removeprefix("hzd_mjx."), words[3:]) for words in (shlex.split(s) for s in spans)]


def test_readme_names_the_command_that_regenerates_the_config_page():
    assert ("configdoc", ["--out", "docs/configuration.md"]) in inline_commands(README)


@pytest.mark.parametrize("page", [README, *DOCS], ids=lambda p: p.name)
def test_links_resolve(page):
    for target in links(page):
        path_part, _, anchor = target.partition("#")
        path = (page.parent / path_part).resolve() if path_part else page
        assert path.exists(), f"{page.name}: {target}: no such file"
        if anchor and path.suffix == ".md":
            assert anchor in anchors(path), f"{page.name}: {target}: no such heading"


# ---------------------------------------------------------------------------------------------
# The commands the pages show.

@pytest.mark.parametrize("page", [README, *DOCS], ids=lambda p: p.name)
def test_shown_commands_parse(page):
    commands = hzd_commands(page)
    if page == README:
        assert {name for name, _ in commands} >= {"train", "evaluate", "play"}
    for name, argv in commands:
        assert name in CLIS, f"{page.name}: python -m hzd_mjx.{name}: not a CLI of this project"
        args = parse(name, argv)
        checkpoint = getattr(args, "checkpoint", None)
        if checkpoint and checkpoint.startswith("checkpoints/"):
            assert (REPO / checkpoint).is_dir(), f"{page.name}: {checkpoint}: no such checkpoint"
        if name == "train" and not args.resume:
            from hzd_mjx import train

            try:
                train.resolve_config(args)
            except config_lib.ConfigError as error:
                pytest.fail(f"{page.name}: python -m hzd_mjx.train {shlex.join(argv)}: {error}")


def test_readme_other_commands_exist():
    """The README's commands that are not `python -m hzd_mjx.*`: the install line, CI, the picture script."""
    commands = shell_commands(README)
    assert ["python3", "-m", "venv", ".venv"] in commands
    assert [".venv/bin/pip", "install", "-e", "."] in commands
    assert [".venv/bin/python", "-m", "hzd_mjx.train"] in commands
    assert ["bash", ".ci/run"] in commands and ["bash", ".ci/run", "-m", "not slow"] in commands
    assert (REPO / ".ci" / "run").is_file()
    for script in re.findall(r"`python ((?:experiments|benchmarks)/[\w./-]+\.(?:py|sh))", README.read_text()):
        assert (REPO / script).is_file(), script


@pytest.mark.parametrize("name", CLIS)
def test_help_ends_with_examples_that_parse(name):
    help_text = parser_of(name).format_help().rstrip().splitlines()
    assert "examples:" in help_text, f"python -m hzd_mjx.{name} --help has no examples"
    examples = help_text[help_text.index("examples:") + 1:]
    assert 2 <= len(examples) <= 3, examples
    for line in examples:
        words = shlex.split(line, comments=True)
        assert words[:3] == ["python", "-m", f"hzd_mjx.{name}"], line
        parse(name, words[3:])


def _run(argv: list[str], cwd: pathlib.Path, timeout_s: float, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *argv], cwd=cwd, capture_output=True, text=True, timeout=timeout_s,
                          env={**os.environ, **(env or {})})


@pytest.mark.parametrize("argv", [["-m", "hzd_mjx.evaluate", "--list"], ["-m", "hzd_mjx.info"]], ids=shlex.join)
def test_cheap_readme_examples_run(argv, tmp_path):
    assert (argv[1].removeprefix("hzd_mjx."), argv[2:]) in hzd_commands(README)
    done = _run(argv, tmp_path, 300)
    assert done.returncode == 0, done.stderr
    if argv[-1] == "--list":
        assert "fixed_speed" in done.stdout and "analyses:" in done.stdout
    else:
        assert "5069" in done.stdout


@pytest.mark.slow
def test_readme_smoke_training_runs_as_written(tmp_path):
    """The README's smoke run and its resume, as written, from a directory that looks like the repository's
    root (its configs/) so that they write runs/smoke there and not into the checkout."""
    shown = [argv for name, argv in hzd_commands(README) if name == "train" and "smoke" in " ".join(argv)]
    assert len(shown) == 2 and "--resume" in shown[1]
    (tmp_path / "configs").symlink_to(REPO / "configs", target_is_directory=True)
    for argv in shown:
        done = _run(["-m", "hzd_mjx.train", *argv, "--no-progress"], tmp_path, 900)
        assert done.returncode == 0, done.stderr[-2000:]
    assert (tmp_path / "runs" / "smoke" / "metrics.jsonl").is_file()


# ---------------------------------------------------------------------------------------------
# The picture script.

@pytest.fixture(scope="module")
def pictures():
    spec = importlib.util.spec_from_file_location("readme_pictures", PICTURES_SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


SMALL = ["--frames", "2", "--width", "64", "--height", "80", "--start-s", "1.0", "--spacing-s", "0.1"]


@pytest.mark.slow  # the simulation compiles the numba kernel where no other test has yet: up to minutes
def test_pictures_at_a_small_size(pictures, tmp_path, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", os.environ.get("MUJOCO_GL", "egl"))
    reason = pictures.render_unavailable()
    done = _run([str(PICTURES_SCRIPT), "--out", str(tmp_path), *SMALL], REPO, 600, {"MUJOCO_GL": os.environ["MUJOCO_GL"]})
    assert (tmp_path / pictures.CURVE).stat().st_size > 0
    if reason is not None:
        assert done.returncode == 1 and reason in done.stderr
        pytest.skip(reason)
    assert done.returncode == 0, done.stderr
    from PIL import Image

    with Image.open(tmp_path / pictures.FILMSTRIP) as image:
        assert image.size == (2 * 64, 80)
        colours = image.convert("RGB").getcolors(maxcolors=256 * 256)
    assert colours is not None and len(colours) > 16  # a rendered scene, not a blank buffer


def test_pictures_say_in_one_line_why_they_cannot_render(pictures, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MUJOCO_GL", os.environ.get("MUJOCO_GL", "egl"))
    monkeypatch.setattr(pictures, "render_unavailable", lambda: "video: no OpenGL backend works (a test's reason)")
    assert pictures.main(["--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["readme_pictures: no filmstrip, offscreen rendering is unavailable: "
                   "video: no OpenGL backend works (a test's reason)"]
    assert (tmp_path / pictures.CURVE).is_file() and not (tmp_path / pictures.FILMSTRIP).exists()


def test_pictures_refuse_bad_input_in_one_line(pictures, tmp_path, capsys):
    assert pictures.main(["--out", str(tmp_path), "--frames", "0"]) == usage.EXIT_USAGE
    assert capsys.readouterr().err.strip() == "error: --frames: must be 1 to 20, got 0"
    assert not any(tmp_path.iterdir())


def test_an_unusable_gl_backend_is_one_line(pictures, tmp_path):
    done = _run([str(PICTURES_SCRIPT), "--out", str(tmp_path), *SMALL], REPO, 300, {"MUJOCO_GL": "no-such-backend"})
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "MUJOCO_GL" in lines[0], done.stderr
    assert not (tmp_path / pictures.FILMSTRIP).exists()
