# First contact and tests: a few short generations on the native backend, under 2 minutes on a laptop CPU.
env:
  physics_dt_s: 0.001
  control_dt_s: 0.002
  episode_steps: 2000        # 2 s at 1 kHz physics
  solver_iterations: 4
  ls_iterations: 8
es:
  population_size: 16
  sigma: 0.05
  learning_rate: 0.02
train:
  backend: native
  num_generations: 10
  checkpoint_every: 1
  keep_checkpoints: 3
