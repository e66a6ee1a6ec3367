"""The stages of one training run (`train.stages`): where the run stands and when it moves on.

Pure host-side functions of the stage list and the generations' metrics; the trainer applies them.

    progress = StageProgress()                                   # stage 0, no streak
    progress = record_generation(stage, progress, mean_episode_s)  # after each generation of the stage
    progress, reason = next_stage(stages, progress, generation)    # reason: None, or why it moved on

A stage ends after `until.generation` (absolute), or once the population's mean episode length was
>= `until.mean_episode_s` for `until.for_generations` consecutive generations of that stage; the last
stage, or one without `until`, runs to train.num_generations. The progress is stored in every
checkpoint's metadata (`to_metadata`), so that a resumed run moves on exactly where an uninterrupted one does.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

from hzd_mjx.config import Config, StageConfig


class StageProgress(NamedTuple):
    """Where a run stands in its stages."""

    index: int = 0  # into train.stages (0 when there are none)
    streak: int = 0  # consecutive generations of this stage with mean episode >= until.mean_episode_s
    last_mean_episode_s: float = 0.0  # the latest generation's population mean episode length, s


def mean_episode_s(record: dict, config: Config) -> float:
    """A metrics record's population mean episode length in seconds (physics steps * physics step)."""
    return float(record["mean_length_steps"]) * config.env.physics_dt_s


def record_generation(stage: StageConfig | None, progress: StageProgress, episode_s: float) -> StageProgress:
    """The progress after one more generation of `stage` whose population mean episode was episode_s."""
    until = stage.until if stage is not None else None
    met = until is not None and until.mean_episode_s > 0 and episode_s >= until.mean_episode_s
    return progress._replace(streak=progress.streak + 1 if met else 0, last_mean_episode_s=float(episode_s))


def end_reason(stage: StageConfig, progress: StageProgress, generation: int) -> str | None:
    """Why `stage` is over after `generation` (a phrase for the log line), or None while it goes on."""
    until = stage.until
    if until is None:
        return None
    if until.generation:
        return f"generation {until.generation} reached" if generation >= until.generation else None
    if progress.streak >= until.for_generations:
        plural = "s" if until.for_generations != 1 else ""
        return (f"mean episode {progress.last_mean_episode_s:.2f} s >= {until.mean_episode_s:g} s "
                f"for {until.for_generations} generation{plural}")
    return None


def next_stage(stages: Sequence[StageConfig], progress: StageProgress, generation: int) -> tuple[StageProgress, str | None]:
    """(progress, reason): the next stage (streak 0) if the current one is over after `generation`, else
    the same progress and None. The last stage never ends here (train.num_generations ends the run)."""
    if progress.index >= len(stages) - 1:
        return progress, None
    reason = end_reason(stages[progress.index], progress, generation)
    if reason is None:
        return progress, None
    return StageProgress(index=progress.index + 1, streak=0, last_mean_episode_s=progress.last_mean_episode_s), reason


def describe(stages: Sequence[StageConfig], progress: StageProgress, first_generation: int, reason: str | None = None) -> str:
    """"stage 2/4 'long': from generation 69 (mean episode 4.43 s >= 4 s for 3 generations)"."""
    stage = stages[progress.index]
    line = f"stage {progress.index + 1}/{len(stages)} {stage.name!r}: from generation {first_generation}"
    return f"{line} ({reason})" if reason else line


def condition(stage: StageConfig, progress: StageProgress) -> str:
    """What ends `stage`, and how far the run is, for the progress line: 'until episode >= 8.5 s x3 (1/3)',
    'until generation 200', or 'to the end' (the last stage, or one without `until`)."""
    until = stage.until
    if until is None:
        return "to the end"
    if until.generation:
        return f"until generation {until.generation}"
    return f"until episode >= {until.mean_episode_s:g} s x{until.for_generations} ({progress.streak}/{until.for_generations})"


def to_metadata(progress: StageProgress) -> dict:
    return {"stage_index": progress.index, "stage_streak": progress.streak,
            "stage_last_mean_episode_s": progress.last_mean_episode_s}


def from_metadata(metadata: dict) -> StageProgress:
    """The progress a checkpoint's metadata recorded (stage 0 for checkpoints written before stages existed)."""
    return StageProgress(index=int(metadata.get("stage_index", 0)), streak=int(metadata.get("stage_streak", 0)),
                         last_mean_episode_s=float(metadata.get("stage_last_mean_episode_s", 0.0)))
