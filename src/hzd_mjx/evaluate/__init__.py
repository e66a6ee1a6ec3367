"""Evaluation of a trained policy: the paper's Section IV (speed tracking, disturbance rejection,
periodic stability) as one command, `python -m hzd_mjx.evaluate`.

    scenarios.py    Scenario, the JSON format, built-in suite, command/push schedules
    runner.py       record_scenarios / simulate_batch: scenarios on native MuJoCo -> Recording, Trajectory
    trajectory.py   Trajectory (numpy arrays of one run) and its CSV
    metrics.py      survival, per-step velocity tracking, limit cycles, left/right symmetry
    push_search.py  largest survivable push by bisection
    section_map.py  the section chart on the constraint manifold, Newton shooting on a batched map
    stability.py    the gait's Floquet multipliers: the full-state map and the stride map from pushes
    plots.py        figures in the style of Figs. 6-10
    video.py        offscreen MP4 rendering
    plan.py         the tasks of an evaluation (scenarios, push searches, Floquet) and their plan
    suite.py        running the tasks in batches, the Python API (run_suite, evaluate)
    report.py       report.json
    schema.py       report.json's entries as TypedDicts
    robustness.py   scenarios on randomized models (--randomize), EVAL_RANDOMIZE
    cli.py          the command line

Nothing is imported here: the CLI must settle MUJOCO_GL before mujoco is first imported.
"""
