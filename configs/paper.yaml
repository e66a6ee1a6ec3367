# The paper's settings (Castillo et al. 2020, Section III-E): 2 kHz physics and PD, 1 kHz policy,
# 10000-step episodes, commands vx in [-0.5, 1.0] m/s and vy in [-0.3, 0.3] m/s, no pushes in training.
env:
  physics_dt_s: 0.0005
  control_dt_s: 0.001
  episode_steps: 10000
  command_vx_range: [-0.5, 1.0]
  command_vy_range: [-0.3, 0.3]
  push_probability: 0.0
controller:
  step_time_s: 0.35
es:
  population_size: 128
  sigma: 0.02
  learning_rate: 0.01
train:
  num_generations: 1000
  checkpoint_every: 10
