"""The notebooks in experiments/notebooks/ run top to bottom (with HZD_NOTEBOOK_FAST=1) and are committed
without outputs.

Each notebook runs in a fresh kernel of this interpreter (a kernelspec for sys.executable in a temporary
folder: the venv's own `python3` kernelspec says plain "python", which need not be the venv's). Any cell
that raises fails the test. 02_trained_policy runs on checkpoints/cassie_walk when it exists, else on a
checkpoint trained here with the smoke preset.
"""

from __future__ import annotations

import json
import os
import pathlib
import re
import subprocess
import sys

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")
from jupyter_client.kernelspec import KernelSpecManager  # noqa: E402  (comes with nbclient)
from jupyter_client.manager import KernelManager  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "experiments" / "notebooks"
QUICKSTART = NOTEBOOKS / "01_quickstart.ipynb"
TRAINED = NOTEBOOKS / "02_trained_policy.ipynb"
SHIPPED = ROOT / "checkpoints" / "cassie_walk"
CELL_TIMEOUT_S = 600


@pytest.fixture(scope="module")
def kernel_dir(tmp_path_factory) -> pathlib.Path:
    """A kernels/ folder holding a `python3` kernelspec that starts ipykernel on sys.executable."""
    kernels = tmp_path_factory.mktemp("jupyter") / "kernels"
    spec = kernels / "python3"
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": f"Python 3 ({sys.executable})",
        "language": "python",
    }))
    return kernels


def execute(path_or_nb, kernel_dir: pathlib.Path, save_to: pathlib.Path | None = None):
    """Runs a notebook (path or NotebookNode) in the notebooks folder; raises CellExecutionError when a cell fails."""
    nb = nbformat.read(path_or_nb, as_version=4) if isinstance(path_or_nb, pathlib.Path) else path_or_nb
    manager = KernelManager(kernel_name="python3", kernel_spec_manager=KernelSpecManager(kernel_dirs=[str(kernel_dir)]))
    client = nbclient.NotebookClient(nb, km=manager, timeout=CELL_TIMEOUT_S, allow_errors=False,
                                     resources={"metadata": {"path": str(NOTEBOOKS)}})
    try:
        client.execute()
    finally:
        if save_to is not None:
            nbformat.write(nb, save_to)  # the executed notebook, for a look after a failure
    return nb


def text_of(cell) -> str:
    """Everything a code cell printed or displayed as text."""
    parts = []
    for output in cell.get("outputs", []):
        if output.output_type == "stream":
            parts.append(output.text)
        elif output.output_type in ("display_data", "execute_result"):
            parts.append(output.data.get("text/plain", "") + output.data.get("text/markdown", ""))
    return "".join(parts)


def tagged(nb, tag: str):
    cells = [c for c in nb.cells if tag in c.metadata.get("tags", [])]
    assert len(cells) == 1, f"expected one cell tagged {tag!r}, found {len(cells)}"
    return cells[0]


def has_output(cell, mime: str) -> bool:
    return any(mime in o.get("data", {}) for o in cell.get("outputs", []))


def gl_works() -> bool:
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    probe = "from hzd_mjx.evaluate.video import probe_backend; import sys; sys.exit(probe_backend() is not None)"
    return subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, timeout=180).returncode == 0


@pytest.fixture
def fast(monkeypatch):
    monkeypatch.setenv("HZD_NOTEBOOK_FAST", "1")
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    monkeypatch.delenv("HZD_FULL_SUITE", raising=False)
    monkeypatch.delenv("HZD_CHECKPOINT", raising=False)


def test_notebooks_are_committed_without_outputs():
    for path in (QUICKSTART, TRAINED):
        nb = nbformat.read(path, as_version=4)
        nbformat.validate(nb)
        for cell in nb.cells:
            if cell.cell_type == "code":
                assert cell.outputs == [] and cell.execution_count is None, f"{path.name}: strip the outputs"
        assert nb.metadata["kernelspec"]["name"] == "python3"


def test_quickstart_explains_the_method_with_the_papers_equations():
    text = "\n".join(c.source for c in nbformat.read(QUICKSTART, as_version=4).cells if c.cell_type == "markdown")
    for topic in ("Virtual constraints", "Regulators", "Evolution Strategies"):
        assert topic in text
    cited = {int(n) for n in re.findall(r"\(Eqs?\. (\d+)", text)}
    assert set(range(1, 16)) <= cited, f"equations not cited: {sorted(set(range(1, 16)) - cited)}"


def test_a_failing_cell_fails_and_the_kernel_is_this_interpreter(kernel_dir, tmp_path):
    nb = nbformat.v4.new_notebook(cells=[
        nbformat.v4.new_code_cell("import sys; print(sys.executable)"),
        nbformat.v4.new_code_cell("raise RuntimeError('this cell fails')"),
    ])
    with pytest.raises(nbclient.exceptions.CellExecutionError, match="this cell fails"):
        execute(nb, kernel_dir)
    assert nb.cells[0].outputs[0].text.strip() == sys.executable


def test_render_cells_degrade_to_a_message_without_gl(kernel_dir, fast, monkeypatch):
    """With a broken GL backend the quickstart's cells up to the rendered frame still run and say why."""
    monkeypatch.setenv("MUJOCO_GL", "no-such-backend")
    nb = nbformat.read(QUICKSTART, as_version=4)
    render = next(i for i, c in enumerate(nb.cells) if "render-frame" in c.metadata.get("tags", []))
    nb.cells = nb.cells[:render + 1]
    execute(nb, kernel_dir)
    cell = nb.cells[render]
    assert "no frame rendered" in text_of(cell)
    assert not has_output(cell, "image/png")


@pytest.fixture(scope="module")
def policy_checkpoint(tmp_path_factory) -> tuple[pathlib.Path, bool]:
    """(checkpoint, is the shipped one): checkpoints/cassie_walk, or a smoke run of 2 short generations."""
    if SHIPPED.exists():
        return SHIPPED, True
    run_dir = tmp_path_factory.mktemp("policy") / "smoke"
    done = subprocess.run(
        [sys.executable, "-m", "hzd_mjx.train", "--no-progress", "--config", "smoke", "--run-dir", str(run_dir),
         "train.num_generations=2", "env.episode_steps=400", "es.population_size=8", "train.backend=native"],
        capture_output=True, text=True, timeout=600, cwd=ROOT, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert done.returncode == 0, done.stderr[-3000:]
    return run_dir, False


@pytest.mark.slow
def test_quickstart_runs(kernel_dir, fast, tmp_path, monkeypatch):
    out = tmp_path / "out"
    monkeypatch.setenv("HZD_NOTEBOOK_OUT", str(out))
    nb = execute(QUICKSTART, kernel_dir, save_to=tmp_path / "01_quickstart.executed.ipynb")
    metrics = [json.loads(line) for line in (out / "train" / "metrics.jsonl").read_text().splitlines()]
    assert [m["generation"] for m in metrics] == [1, 2]  # HZD_NOTEBOOK_FAST: 2 generations
    assert list((out / "train").glob("gen_*"))
    assert (out / "fixed_speed.png").stat().st_size > 10_000
    images = sum(has_output(c, "image/png") for c in nb.cells if c.cell_type == "code")
    assert images >= 4  # Bezier targets, closed loop, learning curve, tracking figure (+ the frame)
    frame = tagged(nb, "render-frame")
    if gl_works():
        assert has_output(frame, "image/png"), text_of(frame)
    else:
        assert "no frame rendered" in text_of(frame)


@pytest.mark.slow
def test_trained_policy_runs(kernel_dir, fast, tmp_path, monkeypatch, policy_checkpoint):
    checkpoint, shipped = policy_checkpoint
    out = tmp_path / "out"
    monkeypatch.setenv("HZD_NOTEBOOK_OUT", str(out))
    if not shipped:
        monkeypatch.setenv("HZD_CHECKPOINT", str(checkpoint))
    nb = execute(TRAINED, kernel_dir, save_to=tmp_path / "02_trained_policy.executed.ipynb")
    said = text_of(tagged(nb, "checkpoint"))
    if shipped:
        assert "Evaluating the shipped policy" in said and "NOT the shipped" not in said
    else:
        assert "NOT the shipped policy" in said and "gen_000002" in said, said
    figures = tagged(nb, "figures")
    shown = [o for o in figures.outputs if "image/png" in o.get("data", {})]
    assert len(shown) == 6  # Figs. 6-9: six scenarios
    for name in ("fixed_speed", "varying_speed", "push_forward_25N_vx_+0.0", "push_backward_25N_vx_+0.8"):
        assert (out / f"{name}.png").exists() and (out / f"{name}.csv").exists()
    clip = tagged(nb, "render-clip")
    if gl_works():
        assert (out / "fixed_speed_clip.mp4").stat().st_size > 1000, text_of(clip)
        assert has_output(clip, "text/html")  # the embedded video
    else:
        assert "no clip rendered" in text_of(clip)
