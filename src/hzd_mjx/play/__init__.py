"""Driving the trained robot by keyboard: `keys` (the key function), `session` (the tick-by-tick loop on the
numba kernel), `cli` (`python -m hzd_mjx.play`, the viewer and the headless runs)."""
