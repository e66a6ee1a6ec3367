# The fastest-training preset on a CPU (native backend): 1 kHz physics with PD every physics step and a
# 500 Hz controller (the dynamics match 2 kHz to 0.1 mm over a fall, docs/history.md), 5 s episodes.
# Evaluation always runs at the paper's 2 kHz / 1 kHz whatever this says.
env:
  physics_dt_s: 0.001
  control_dt_s: 0.002
  episode_steps: 5000
  solver_iterations: 4
  ls_iterations: 8
es:
  population_size: 256        # one native batch of 256 (rates at 64 to 256: benchmarks/RESULTS.md)
  sigma: 0.03
  learning_rate: 0.02
train:
  backend: native
  num_generations: 300
  checkpoint_every: 5
