"""Stages (train.stages), gates (train.gate_every, best/), --seed: transitions, exact resume, one-line errors."""

from __future__ import annotations

import json
import pathlib
import sys

import jax
import numpy as np
import pytest

from hzd_mjx import checkpoint, config as config_lib, curriculum, gates
from hzd_mjx.train import build_parser, main, resolve_config
from hzd_mjx.rundir import read_metrics
from hzd_mjx.trainer import Trainer

ROOT = pathlib.Path(__file__).resolve().parents[1]
TINY = ["env.episode_steps=200", "es.population_size=4", "train.checkpoint_every=1", "train.backend=native"]
# Stage 'short' ends after generation 2; 'long' once the mean episode is >= 0.1 s (always, at 200 steps of
# 1 ms) for 1 generation, i.e. after generation 3; 'last' runs on. 'long' restarts sigma at 0.02.
STAGES = ('train.stages=[{name: short, until: {generation: 2}}, '
          '{name: long, until: {mean_episode_s: 0.1, for_generations: 1}, overrides: {es.sigma: 0.02, reward.vx: 0.3}}, '
          '{name: last, overrides: {env.episode_steps: 100}}]')


def _sha(path) -> str:
    return checkpoint.params_sha256(checkpoint.load_params(path)[0])


def _stages(*entries: dict) -> tuple[config_lib.StageConfig, ...]:
    data = {"train": {"stages": list(entries)}}
    return config_lib.from_dict(data).train.stages


def test_stage_ends_after_its_generation():
    stages = _stages({"name": "a", "until": {"generation": 3}}, {"name": "b"})
    progress = curriculum.StageProgress()
    moves = []
    for generation in range(1, 6):
        progress = curriculum.record_generation(stages[progress.index], progress, 1.0)
        progress, reason = curriculum.next_stage(stages, progress, generation)
        moves.append((generation, progress.index, reason))
    assert moves == [(1, 0, None), (2, 0, None), (3, 1, "generation 3 reached"), (4, 1, None), (5, 1, None)]


def test_stage_ends_after_k_consecutive_generations_of_the_metric():
    stages = _stages({"name": "a", "until": {"mean_episode_s": 4.0, "for_generations": 3}}, {"name": "b"})
    # A dip below 4 s resets the count: the third consecutive generation >= 4 s is generation 7.
    sequence = [3.0, 4.1, 4.2, 3.9, 4.0, 4.5, 4.43, 5.0]
    progress, ended = curriculum.StageProgress(), []
    for generation, episode_s in enumerate(sequence, start=1):
        progress = curriculum.record_generation(stages[progress.index], progress, episode_s)
        progress, reason = curriculum.next_stage(stages, progress, generation)
        if reason:
            ended.append((generation, reason))
    assert ended == [(7, "mean episode 4.43 s >= 4 s for 3 generations")]
    assert progress == curriculum.StageProgress(index=1, streak=0, last_mean_episode_s=5.0)
    assert curriculum.describe(stages, curriculum.StageProgress(1), 8, ended[0][1]) == (
        "stage 2/2 'b': from generation 8 (mean episode 4.43 s >= 4 s for 3 generations)")


def test_command_line_overrides_win_over_every_stage():
    stages = 'train.stages=[{name: a, until: {generation: 2}, overrides: {env.episode_steps: 400, reward.vx: 0.4}}, {name: b}]'
    config = config_lib.load_config("smoke", [stages, "env.episode_steps=600"])
    first = config_lib.stage_config(config, 0)
    assert (first.env.episode_steps, first.reward.vx) == (600, 0.4)
    assert config_lib.stage_config(config, 1).env.episode_steps == 600
    # The resolved config (config.yaml) round-trips, stages included.
    assert config_lib.from_dict(config_lib.to_dict(config)) == config


@pytest.mark.parametrize("stages, message", [
    ('[{name: a, until: {generation: 2}}, {name: long, overrides: {env.episode_stepz: 5}}]',
     "config: train.stages[1] 'long': overrides: env.episode_stepz: unknown key"),
    ('[{name: a, until: {generation: 2}, overrides: {es.sigma: -1}}, {name: b}]',
     "config: train.stages[0] 'a': overrides: es.sigma: must be > 0, got -1.0"),
    ('[{name: a, until: {generation: 2, mean_episode_s: 1.0}}, {name: b}]',
     "config: train.stages[0] 'a': until: expected either {generation: N} or {mean_episode_s: X, for_generations: K}"),
    ('[{name: a, until: {generations: 2}}, {name: b}]', "config: train.stages[0] 'a': until.generations: unknown key"),
    ('[{name: a}, {name: b}]', "config: train.stages[0] 'a': until: only the last stage may leave it out"),
    ('[{name: a, until: {generation: 2}, overrides: {train.seed: 3}}, {name: b}]',
     "config: train.stages[0] 'a': overrides: train.seed: fixed for the whole run"),
    ('[{name: a, until: {mean_episode_s: 9.0}}, {name: b}]',
     "config: train.stages[0] 'a': until.mean_episode_s: 9 s is longer than the stage's episodes (2 s"),
])
def test_a_bad_stage_fails_with_one_line_naming_stage_and_key(tmp_path, capsys, stages, message):
    with pytest.raises(config_lib.ConfigError) as error:
        config_lib.load_config("smoke", [f"train.stages={stages}"])
    assert str(error.value).startswith(message)
    assert main(["--config", "smoke", "--run-dir", str(tmp_path / "run"), f"train.stages={stages}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"error: {message}")
    assert not (tmp_path / "run").exists()  # nothing ran


def test_seed_option_overrides_train_seed():
    assert "--seed N" in build_parser().format_help()
    config, _ = resolve_config(build_parser().parse_args(["--config", "smoke", "--seed", "7"]))
    assert config.train.seed == 7
    means = {seed: np.asarray(Trainer(config_lib.load_config("smoke", [f"train.seed={seed}"]), "/nonexistent").state["es"].mean)
             for seed in (0, 7)}
    assert not np.array_equal(means[0], means[7])
    again = Trainer(config_lib.load_config("smoke", ["train.seed=7"]), "/nonexistent").state["es"].mean
    assert np.array_equal(means[7], np.asarray(again))


@pytest.mark.slow
def test_stages_in_one_run_and_resume_across_a_stage_change(tmp_path, capsys):
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert main(["--config", "smoke", "--run-dir", str(straight), *TINY, STAGES, "train.num_generations=5"]) == 0
    out = capsys.readouterr().out
    assert "stage 2/3 'long': from generation 3 (generation 2 reached)" in out
    assert "stage 3/3 'last': from generation 4 (mean episode 0.20 s >= 0.1 s for 1 generation)" in out
    assert "es.sigma: 0.05 in stage 'short', now 0.02: the schedule restarts at 0.02" in out
    records = read_metrics(straight)
    assert [(r["stage_index"], r["stage_name"]) for r in records] == [(0, "short"), (0, "short"), (1, "long"), (2, "last"), (2, "last")]
    assert [round(r["sigma"], 6) for r in records] == [0.05, 0.05, 0.02, 0.05, 0.05]
    # The checkpoint's config is its stage's (what evaluation of it needs); the command line's
    # env.episode_steps=200 wins over stage 'last''s 100.
    assert checkpoint.load_params(straight / "gen_000003")[1]["reward"]["vx"] == 0.3
    assert checkpoint.load_params(straight / "gen_000005")[1]["env"]["episode_steps"] == 200
    assert checkpoint.load_params(straight / "gen_000005")[1]["reward"]["vx"] == 0.2

    # Stopped at each stage change (after generation 2, then 3), resumed: the same parameters, bit for bit.
    assert main(["--config", "smoke", "--run-dir", str(split), *TINY, STAGES, "train.num_generations=2"]) == 0
    assert checkpoint.load_params(split)[2]["stage_index"] == 0
    assert main(["--run-dir", str(split), "--resume", "train.num_generations=3"]) == 0
    assert "stage 2/3 'long': from generation 3 (generation 2 reached)" in capsys.readouterr().out
    assert main(["--run-dir", str(split), "--resume", "train.num_generations=5"]) == 0
    assert _sha(split) == _sha(straight)
    assert [(r["generation"], r["stage_index"]) for r in read_metrics(split)] == [
        (r["generation"], r["stage_index"]) for r in records]


def _untrained_checkpoint(run_dir: pathlib.Path, *overrides: str) -> pathlib.Path:
    config = config_lib.load_config("walk", ["policy.mirror_observation=true", *overrides])
    from hzd_mjx.hzd.policy import make_policy

    mean = make_policy(config.policy).init(jax.random.PRNGKey(0))
    return checkpoint.CheckpointManager(run_dir).save(1, None, mean, config_lib.to_dict(config))


@pytest.mark.slow
def test_gate_passes_for_the_shipped_policy_and_fails_for_an_untrained_one(tmp_path):
    shipped = gates.run_gate(str(ROOT / "checkpoints" / "cassie_walk" / "best"))
    assert shipped["passed"] and shipped["num_pass"] == shipped["num_total"] == len(gates.PAPER_SUITE) == 12
    assert shipped["score"][:2] == [12, 1.0] and -1.0 < shipped["score"][2] < 0.0
    assert shipped["scenarios"]["speed_vx_+1.0"]["vy_error_mps"] < 0.15
    untrained = gates.run_gate(str(_untrained_checkpoint(tmp_path / "untrained")))
    assert not untrained["passed"] and untrained["num_pass"] < 12
    assert any(s["fell"] for s in untrained["scenarios"].values())
    assert gates.score_key(untrained) < gates.score_key(shipped)


def test_judge_applies_each_target():
    walked = {"fell": False, "survived_s": 15.0, "duration_s": 15.0, "tracking_error": {"vx_mps": 0.05, "vy_mps": 0.05}}
    report = {name: walked for name in gates.PAPER_SUITE}
    assert gates.judge(report)["passed"]
    report["speed_vx_+1.0"] = {**walked, "tracking_error": {"vx_mps": 0.05, "vy_mps": 0.16}}  # vy limit 0.15
    report["speed_vy_-0.3"] = {**walked, "tracking_error": {"vx_mps": 0.14, "vy_mps": 0.09}}  # vx limit 0.15: meets it
    report["varying_speed"] = {**walked, "fell": True, "survived_s": 7.5}
    verdict = gates.judge(report)
    failing = sorted(name for name, s in verdict["scenarios"].items() if not s["pass"])
    assert failing == ["speed_vx_+1.0", "varying_speed"] and verdict["num_pass"] == 10 and not verdict["passed"]


def test_judge_counts_the_robustness_check_as_one_more_entry():
    walked = {"fell": False, "survived_s": 15.0, "duration_s": 15.0, "tracking_error": {"vx_mps": 0.05, "vy_mps": 0.05}}
    report = {name: walked for name in gates.PAPER_SUITE}
    robust = gates.judge(report, randomized={"survival_rate": 0.96, "num_models": 50, "required": 0.95})
    assert robust["passed"] and robust["num_pass"] == robust["num_total"] == 13
    assert robust["score"][1] == pytest.approx((12 + 0.96) / 13, abs=1e-6)
    fragile = gates.judge(report, randomized={"survival_rate": 0.9, "num_models": 50, "required": 0.95})
    failing = [name for name, s in fragile["scenarios"].items() if not s["pass"]]
    assert failing == [gates.ROBUST_ENTRY] and fragile["num_pass"] == 12 and not fragile["passed"]
    assert gates.score_key(fragile) < gates.score_key(robust)


@pytest.mark.slow
def test_a_gate_with_gate_randomize_runs_the_randomized_models(tmp_path):
    """train.gate_randomize, read from the checkpoint's config, adds fixed_speed on that many randomized models:
    an untrained policy falls on every one (and fails the nominal suite)."""
    record = gates.run_gate(str(_untrained_checkpoint(tmp_path / "untrained", "train.gate_randomize=3",
                                                      "train.gate_survival=0.5")))
    entry = record["scenarios"][gates.ROBUST_ENTRY]
    assert entry == {"pass": False, "survival_rate": 0.0, "num_models": 3, "required": 0.5}
    assert record["num_total"] == len(gates.PAPER_SUITE) + 1 and not record["passed"]


@pytest.mark.parametrize("override, message", [
    ("train.gate_randomize=-1", "config: train.gate_randomize: must be >= 0"),
    ("train.gate_survival=0", "config: train.gate_survival: must be in (0, 1]"),
    ("train.gate_survival=1.5", "config: train.gate_survival: must be in (0, 1]"),
    ("train.gate_randomize_seed=-2", "config: train.gate_randomize_seed: must be in [0, 2^63)"),
])
def test_bad_gate_randomize_settings_fail_with_one_line(override, message):
    with pytest.raises(config_lib.ConfigError) as error:
        config_lib.load_config("smoke", [override])
    assert str(error.value).startswith(message) and "\n" not in str(error.value)


def _fake_gate(checkpoint_dir: str) -> dict:
    """Scores by generation: generation 2 best, generation 4 passes."""
    generation = checkpoint.load_params(checkpoint_dir)[2]["generation"]
    num_pass = {1: 3, 2: 9, 3: 5, 4: 12}.get(generation, 0)
    return {"generation": generation, "passed": num_pass == 12, "num_pass": num_pass, "num_total": 12,
            "score": [num_pass, 1.0, -1.0], "scenarios": {}, "wall_s": 0.0}


@pytest.mark.slow
def test_best_survives_pruning_and_stop_when_ends_the_run(tmp_path, capsys):
    run_dir = tmp_path / "run"
    config = config_lib.load_config("smoke", [*TINY, "train.keep_checkpoints=1", "train.num_generations=3",
                                              "train.gate_every=1"])
    trainer = Trainer(config, run_dir, gate_runner=gates.GateRunner(run_dir, _fake_gate, in_process=True))
    trainer.run(progress=False)
    assert [g.name for g in run_dir.glob("gen_*")] == ["gen_000003"]
    assert checkpoint.load_params(run_dir / "best")[2]["generation"] == 2  # load_params takes RUN/best
    lines = gates.read_gates(run_dir)
    assert [(r["generation"], r["num_pass"], r["best"]) for r in lines] == [(1, 3, True), (2, 9, True), (3, 5, False)]
    assert f"python -m hzd_mjx.evaluate --checkpoint {run_dir / 'best'} --out eval/run" in capsys.readouterr().out
    # Resumed with stop_when: paper_suite, the run ends at the first gate that passes (generation 4 of 10).
    resumed = config_lib.load_config(run_dir / "config.yaml", ["train.num_generations=10", "train.stop_when=paper_suite"])
    trainer = Trainer(resumed, run_dir, resume=True, gate_runner=gates.GateRunner(run_dir, _fake_gate, in_process=True))
    records = trainer.run(progress=False)
    assert [r["generation"] for r in records] == [4]
    assert "stop: generation 4 passes the paper's gate suite" in capsys.readouterr().out
    assert checkpoint.load_params(run_dir / "best")[2]["generation"] == 4


@pytest.mark.slow
def test_a_stage_sets_its_own_gate_every(tmp_path):
    """No gates in stage 'quiet' (generations 1-2, gate_every 0), then a gate every generation in 'gated'."""
    run_dir = tmp_path / "run"
    stages = ('train.stages=[{name: quiet, until: {generation: 2}, overrides: {train.gate_every: 0}}, '
              '{name: gated, overrides: {train.gate_every: 1}}]')
    config = config_lib.load_config("smoke", [*TINY, "train.num_generations=4", stages])
    assert config.train.gate_every == 0
    trainer = Trainer(config, run_dir, gate_runner=gates.GateRunner(run_dir, _fake_gate, in_process=True))
    trainer.run(progress=False)
    assert [r["generation"] for r in gates.read_gates(run_dir)] == [3, 4]
    with pytest.raises(config_lib.ConfigError, match="train.stop_when: paper_suite needs gates"):
        config_lib.load_config("smoke", [*TINY, "train.stop_when=paper_suite",
                                         'train.stages=[{name: a, until: {generation: 2}}, {name: b}]'])


def test_a_gate_process_that_crashes_writes_an_error_line(tmp_path):
    run_dir = tmp_path / "run"
    path = _untrained_checkpoint(run_dir)
    for gate_fn, expected in ((sys.exit, "gate process exited with code 1"), (int, "ValueError: invalid literal")):
        runner = gates.GateRunner(run_dir, gate_fn)  # a second process ('spawn'): sys.exit kills it, int raises
        runner.submit(path, 1)
        runner.finish()
        record = gates.read_gates(run_dir)[-1]
        assert record["generation"] == 1 and record["error"].startswith(expected) and not record["best"]
        assert runner.status() == "error"
        (run_dir / gates.GATES_FILE).unlink()
    assert not (run_dir / "best").exists() and path.exists()
    assert json.loads(json.dumps(record))  # a plain JSON line


def _passing_gate(checkpoint_dir: str) -> dict:
    generation = checkpoint.load_params(checkpoint_dir)[2]["generation"]
    return {"generation": generation, "passed": generation >= 2, "num_pass": 12 if generation >= 2 else 7,
            "num_total": 12, "score": [12 if generation >= 2 else 7, 1.0, -1.0], "scenarios": {}, "wall_s": 0.0}


@pytest.mark.slow
def test_the_progress_line_of_a_gated_run_has_no_eta_and_gives_seconds(tmp_path, capsys):
    """A run that stops at its first passing gate has no known length: no 'N/2000' and no ETA; the stage, what
    ends it, the last and the best gate, and the mean episode in seconds instead."""
    stages = ('train.stages=[{name: short, until: {mean_episode_s: 0.05, for_generations: 1}}, '
              '{name: gated, overrides: {train.gate_every: 1}}]')
    config = config_lib.load_config("smoke", [*TINY, "train.num_generations=2000", "train.stop_when=paper_suite", stages])
    trainer = Trainer(config, tmp_path / "run", gate_runner=gates.GateRunner(tmp_path / "run", _passing_gate, in_process=True))
    records = trainer.run(progress=True)
    err = capsys.readouterr().err
    assert [r["generation"] for r in records] == [1, 2]
    assert "/2000" not in err and "<" not in err.split("]")[0]  # tqdm's '[elapsed<remaining' only with a total
    assert f"len={records[-1]['mean_episode_s']:.2f}s" in err
    assert "stage=2/2 gated to the end" in err and "gate=12/12 pass" in err and "gate_best=12/12 (gen 2)" in err
