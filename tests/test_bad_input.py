"""Bad input to train, info and curve: one line naming the key, option or file; exit 2 for bad input, 1 for a
failure of the work; nothing compiled before the input is checked (issue 27)."""

from __future__ import annotations

import json
import pathlib
import shutil

import numpy as np
import pytest

from hzd_mjx import checkpoint, config as config_lib, curve, info, train
from hzd_mjx.hzd import policy
from hzd_mjx.config import ConfigError

TINY = ["env.episode_steps=200", "es.population_size=4", "train.checkpoint_every=1", "train.backend=native"]
RECORD = {"generation": 1, "mean_return": 1.0, "max_return": 2.0, "best_fitness": 2.0, "mean_length_steps": 100.0}


@pytest.fixture
def nothing_compiles(monkeypatch):
    """Fails the test if train.main gets as far as choosing a backend or building a trainer."""
    import hzd_mjx.backends
    import hzd_mjx.trainer

    def compiled(*_, **__):
        raise AssertionError("train.main went on to build the backend before refusing the input")

    monkeypatch.setattr(hzd_mjx.backends, "resolve_backend", compiled)
    monkeypatch.setattr(hzd_mjx.trainer, "Trainer", compiled)


def _error_line(capsys) -> str:
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


def _train_refuses(capsys, tmp_path, *args: str) -> str:
    assert train.main(["--no-progress", "--run-dir", str(tmp_path / "run"), *args]) == 2
    assert not (tmp_path / "run").exists()
    return _error_line(capsys)


# ---------------------------------------------------------------------------------------------
# 1. Overrides: broken YAML, float notations, non-finite numbers, ranges never checked before.


@pytest.mark.parametrize("override, message", [
    ("es.sigma=[0.1", "es.sigma: the value '[0.1' is not valid YAML (ParserError)"),
    ("env.push_force_range_N={0: 1", "env.push_force_range_N: the value '{0: 1' is not valid YAML (ParserError)"),
    ("es.sigma=a: b: c", "es.sigma: the value 'a: b: c' is not valid YAML (ScannerError)"),
    ("es..sigma=0.1", "override 'es..sigma=0.1': expected KEY=VALUE with a dotted KEY, e.g. es.sigma=0.05"),
    ("env.control_dt_s=.inf", "env.control_dt_s: must be a finite number, got inf"),
    ("env.control_dt_s=-.inf", "env.control_dt_s: must be a finite number, got -inf"),
    ("env.control_dt_s=inf", "env.control_dt_s: must be a finite number, got 'inf'"),
    ("es.sigma=.nan", "es.sigma: must be a finite number, got nan"),
    ("es.sigma=NaN", "es.sigma: must be a finite number, got 'NaN'"),
    ("es.sigma=-Infinity", "es.sigma: must be a finite number, got '-Infinity'"),
    ("env.physics_dt_s=1e400", "env.physics_dt_s: must be a finite number, got '1e400'"),
    ("env.command_vx_range=[-0.5, .inf]", "env.command_vx_range[1]: must be a finite number, got inf"),
    ("controller.kp=[400, 400, 400, 400, nan]", "controller.kp[4]: must be a finite number, got 'nan'"),
    ("env.max_abs_angle_rad=0", "env.max_abs_angle_rad: must be in (0, pi], got 0.0"),
    ("env.max_abs_angle_rad=4", "env.max_abs_angle_rad: must be in (0, pi], got 4.0"),
    ("env.min_foot_distance_m=-1e-2", "env.min_foot_distance_m: must be >= 0, got -0.01"),
    ("es.sigma_min=0.1", "es.sigma_min: must be in [0, es.sigma] = [0, 0.05], got 0.1"),  # smoke: sigma 0.05
    ("es.learning_rate_min=0.5", "es.learning_rate_min: must be in [0, es.learning_rate] = [0, 0.02], got 0.5"),
    ("env.command_vx_range=[-0.5, 2.0]",
     "env.command_vx_range: [-0.5, 2.0] must lie inside policy.vx_range_mps [-1.0, 1.5], the policy's input range"),
    ("policy.vy_range_mps=[-0.2, 0.2]",
     "env.command_vy_range: [-0.3, 0.3] must lie inside policy.vy_range_mps [-0.2, 0.2], the policy's input range"),
    ("train.seed=18446744073709551616", "train.seed: must fit in a signed 64-bit integer (JAX's PRNG seed)"),
    ("env.physics_dt_s=1e-320", "env.control_dt_s: must be a whole multiple of env.physics_dt_s (9.99989e-321)"),
    ("env.physics_dt_s=3e-3", "env.control_dt_s: must be >= env.physics_dt_s (0.003)"),
])
def test_bad_override_is_one_line_naming_the_key(capsys, tmp_path, nothing_compiles, override, message):
    assert _train_refuses(capsys, tmp_path, "--config", "smoke", override) == f"error: config: {message}"


@pytest.mark.parametrize("override, key, value", [
    ("env.physics_dt_s=5e-4", "env.physics_dt_s", 5e-4),
    ("env.physics_dt_s=5E-4", "env.physics_dt_s", 5e-4),
    ("env.physics_dt_s=+5.0e-4", "env.physics_dt_s", 5e-4),
    ("env.physics_dt_s=.5e-3", "env.physics_dt_s", 5e-4),
    ("env.physics_dt_s='5e-4'", "env.physics_dt_s", 5e-4),
    ("reward.alive_bonus=1e3", "reward.alive_bonus", 1000.0),
    ("es.sigma=.5", "es.sigma", 0.5),
    ("es.sigma=1", "es.sigma", 1.0),
    ("controller.ankle_offset_rad=-2.5e-3", "controller.ankle_offset_rad", -2.5e-3),
    ("controller.ankle_offset_rad=-.5", "controller.ankle_offset_rad", -0.5),
    ("env.command_vx_range=[-5e-1, 1E0]", "env.command_vx_range", (-0.5, 1.0)),
])
def test_float_fields_take_every_usual_notation(tmp_path, override, key, value):
    args = train.build_parser().parse_args(["--config", "smoke", "--run-dir", str(tmp_path), override])
    config, _ = train.resolve_config(args)
    section, name = key.split(".")
    assert getattr(getattr(config, section), name) == value


def test_preset_files_take_float_notations_and_refuse_non_finite(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text("env:\n  physics_dt_s: 5e-4\n  control_dt_s: 1E-3\n")
    config = config_lib.load_config(path)
    assert (config.env.physics_dt_s, config.env.control_dt_s, config.env.substeps) == (5e-4, 1e-3, 2)
    path.write_text("es:\n  sigma: .inf\n")
    with pytest.raises(ConfigError) as error:
        config_lib.load_config(path)
    assert str(error.value) == "config: es.sigma: must be a finite number, got inf"


# ---------------------------------------------------------------------------------------------
# 2. --config naming a directory or an unreadable file; --run-dir where nothing can be written; --coordinator.


def test_config_naming_a_directory(capsys, tmp_path, nothing_compiles):
    line = _train_refuses(capsys, tmp_path, "--config", str(tmp_path))
    assert line == f"error: config: {tmp_path}: is a directory, not a YAML file or a preset name"


def test_config_file_that_is_not_text(capsys, tmp_path, nothing_compiles):
    (tmp_path / "binary.yaml").write_bytes(b"\xff\xfe\x00\x81")
    line = _train_refuses(capsys, tmp_path, "--config", str(tmp_path / "binary.yaml"))
    assert line == f"error: config: {tmp_path / 'binary.yaml'}: cannot be read (UnicodeDecodeError)"


def test_run_dir_inside_a_file(capsys, tmp_path, nothing_compiles):
    (tmp_path / "file").write_text("")
    assert train.main(["--config", "smoke", "--run-dir", str(tmp_path / "file" / "run")]) == 2
    assert _error_line(capsys) == f"error: --run-dir {tmp_path / 'file' / 'run'}: {tmp_path / 'file'} is not a directory"
    assert train.main(["--config", "smoke", "--run-dir", str(tmp_path / "file")]) == 2
    assert _error_line(capsys) == f"error: --run-dir {tmp_path / 'file'}: {tmp_path / 'file'} is not a directory"


def test_run_dir_where_nothing_can_be_written(capsys, nothing_compiles):
    """/proc refuses new directories even to root, whom permission bits would let through."""
    assert train.main(["--config", "smoke", "--run-dir", "/proc/hzd_mjx/run"]) == 2
    assert _error_line(capsys).startswith("error: --run-dir /proc/hzd_mjx/run: /proc is not writable (")


@pytest.mark.parametrize("args, message", [
    (["--coordinator", "10.0.0.1"], "--coordinator: expected HOST:PORT with a port in 1..65535, got '10.0.0.1'"),
    (["--coordinator", "10.0.0.1:0"], "--coordinator: expected HOST:PORT with a port in 1..65535, got '10.0.0.1:0'"),
    (["--coordinator", "host:65536"], "--coordinator: expected HOST:PORT with a port in 1..65535, got 'host:65536'"),
    (["--coordinator", ":1234"], "--coordinator: expected HOST:PORT with a port in 1..65535, got ':1234'"),
    (["--coordinator", "host:12ab"], "--coordinator: expected HOST:PORT with a port in 1..65535, got 'host:12ab'"),
    (["--coordinator", "host:1234", "--num-processes", "2", "--process-id", "2"],
     "--process-id: must be in 0..1 (--num-processes 2), got 2"),
    (["--num-processes", "2"], "--num-processes and --process-id need --coordinator HOST:PORT"),
    (["--num-processes", "two"], "argument --num-processes: invalid int value: 'two' (see --help)"),
    (["--backend", "gpu"], "argument --backend: invalid choice: 'gpu' (choose from 'auto', 'native', 'mjx') (see --help)"),
])
def test_bad_options_are_one_line(capsys, tmp_path, nothing_compiles, args, message):
    assert _train_refuses(capsys, tmp_path, "--config", "smoke", *args) == f"error: {message}"


# ---------------------------------------------------------------------------------------------
# 3, 4. Checkpoints whose parameter count does not match the config; resume with --config.


def test_load_params_refuses_a_checkpoint_whose_size_does_not_match_its_config(tmp_path, capsys):
    config_dict = config_lib.to_dict(config_lib.load_config("smoke"))
    checkpoint.CheckpointManager(tmp_path).save(3, None, np.zeros(300, np.float32), config_dict, {"best_return": 0.0})
    message = (f"checkpoint: {tmp_path / 'gen_000003'}: holds 300 parameters, its config's policy "
               f"(policy.hidden_sizes) has {policy.NUM_PARAMS}")
    with pytest.raises(checkpoint.CheckpointError) as error:
        checkpoint.load_params(tmp_path)
    assert str(error.value) == message
    assert info.main(["--checkpoint", str(tmp_path)]) == 2
    assert _error_line(capsys) == f"error: --checkpoint: {message}"


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory) -> pathlib.Path:
    """A smoke run of one generation, one checkpoint: copy it before changing it."""
    run_dir = tmp_path_factory.mktemp("trained") / "run"
    assert train.main(["--no-progress", "--config", "smoke", "--run-dir", str(run_dir), *TINY, "train.num_generations=1"]) == 0
    return run_dir


def _copy(run_dir: pathlib.Path, tmp_path: pathlib.Path) -> pathlib.Path:
    return pathlib.Path(shutil.copytree(run_dir, tmp_path / "run"))


@pytest.mark.slow
def test_resume_with_the_same_config_goes_on(trained_run, tmp_path):
    run_dir = _copy(trained_run, tmp_path)
    # The first command line plus --resume, with more generations (the run crashed, or is being extended).
    assert train.main(["--no-progress", "--config", "smoke", "--run-dir", str(run_dir), *TINY, "train.num_generations=2",
                       "--resume"]) == 0
    assert checkpoint.load_params(run_dir)[2]["generation"] == 2


def test_resume_with_another_config_names_the_keys_that_differ(trained_run, tmp_path, capsys, nothing_compiles):
    run_dir = _copy(trained_run, tmp_path)
    other = tmp_path / "other.yaml"
    other.write_text((run_dir / "config.yaml").read_text().replace("sigma: 0.05", "sigma: 0.07").replace("seed: 0", "seed: 3"))
    assert train.main(["--config", str(other), "--run-dir", str(run_dir), *TINY, "--resume"]) == 2
    assert _error_line(capsys) == (f"error: config: --resume: --config {other} differs from {run_dir / 'config.yaml'} in "
                                   "es.sigma, train.seed; leave --config out to resume with the saved config")


def test_resume_refuses_a_checkpoint_of_another_size(trained_run, tmp_path, capsys):
    run_dir = _copy(trained_run, tmp_path)
    assert train.main(["--no-progress", "--run-dir", str(run_dir), "--resume", "policy.hidden_sizes=[16]"]) == 2
    assert _error_line(capsys) == (f"error: checkpoint: {run_dir / 'gen_000001'}: holds {policy.NUM_PARAMS} parameters, "
                                   f"the config's policy has {policy.count_params((16,))}")
    assert checkpoint.load_params(run_dir)[2]["generation"] == 1


# ---------------------------------------------------------------------------------------------
# 5. Exit status 1 when the work itself fails.


def test_train_exits_1_when_training_fails(tmp_path, capsys, monkeypatch):
    import hzd_mjx.trainer

    class FailingTrainer:
        def __init__(self, *_, **__):
            pass

        def run(self, progress: bool):
            raise OSError(28, "No space left on device")

    monkeypatch.setattr(hzd_mjx.trainer, "Trainer", FailingTrainer)
    assert train.main(["--no-progress", "--config", "smoke", "--run-dir", str(tmp_path / "run"), *TINY]) == 1
    assert _error_line(capsys) == "error: training failed: [Errno 28] No space left on device"


def _metrics_dir(tmp_path: pathlib.Path, lines: list[str]) -> pathlib.Path:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "metrics.jsonl").write_text("".join(line + "\n" for line in lines))
    return run_dir


def test_curve_bad_input_and_failure(tmp_path, capsys, monkeypatch):
    run_dir = _metrics_dir(tmp_path, [json.dumps(RECORD), '{"generation": 2, "mean_ret'])
    assert curve.main([str(run_dir)]) == 2
    assert _error_line(capsys) == f"error: curve: {run_dir / 'metrics.jsonl'}: line 2 is not a metrics record"
    (run_dir / "metrics.jsonl").write_text(json.dumps(RECORD) + "\n")
    assert curve.main([str(run_dir), "--out", str(run_dir / "metrics.jsonl" / "curve.png")]) == 2
    assert _error_line(capsys) == (f"error: --out {run_dir / 'metrics.jsonl' / 'curve.png'}: "
                                   f"{run_dir / 'metrics.jsonl'} is not a directory")
    assert curve.main([str(run_dir), "--out", str(run_dir)]) == 2
    assert _error_line(capsys) == f"error: --out {run_dir}: is a directory"
    assert curve.main([str(run_dir), "--dpi", "300"]) == 2
    assert _error_line(capsys) == "error: unrecognized arguments: --dpi 300 (see --help)"
    from hzd_mjx.evaluate import plots

    def failing_plot(*_, **__):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(plots, "plot_training", failing_plot)
    assert curve.main([str(run_dir)]) == 1
    assert _error_line(capsys) == "error: --out: [Errno 28] No space left on device"


def test_info_bad_input_and_failure(tmp_path, capsys, monkeypatch):
    assert info.main(["--timestep", "nan"]) == 2
    assert _error_line(capsys) == "error: --timestep: must be a finite number > 0, got nan"
    assert info.main(["--timestep=-1e-3"]) == 2
    assert _error_line(capsys) == "error: --timestep: must be a finite number > 0, got -0.001"
    assert info.main(["--variant", "both"]) == 2
    assert _error_line(capsys) == "error: argument --variant: invalid choice: 'both' (choose from 'full', 'feet') (see --help)"
    assert info.main(["--export-xml", str(tmp_path)]) == 2
    assert _error_line(capsys) == f"error: --export-xml {tmp_path}: is a directory"
    target = tmp_path / "cassie.xml"

    def failing_write(self, *_, **__):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(pathlib.Path, "write_text", failing_write)
    assert info.main(["--export-xml", str(target)]) == 1
    assert _error_line(capsys) == "error: --export-xml: [Errno 28] No space left on device"
