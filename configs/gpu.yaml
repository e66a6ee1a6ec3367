# The fastest-training preset on a GPU (MJX backend): large populations as one XLA program.
env:
  model_variant: feet
  physics_dt_s: 0.001
  control_dt_s: 0.002
  episode_steps: 5000
  solver_iterations: 2
  ls_iterations: 4
es:
  population_size: 4096
  sigma: 0.03
  learning_rate: 0.02
train:
  backend: mjx
  num_generations: 200
  checkpoint_every: 5
