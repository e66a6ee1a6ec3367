# The settings the walking recipes build on (configs/recipe.yaml, recipe_1khz.yaml) on a CPU: the `cpu` preset's
# rates with wide controller bounds, a wider noise on the policy's output biases, and step ends that
# mirror the previous step's desired posture (controller.step_end_posture: nominal). Training starts with
# these 5-s episodes; the recipes continue with longer ones as stages of one run (docs/training.md "Stages").
# Evaluation always runs at the paper's 2 kHz / 1 kHz on the full model.
env:
  physics_dt_s: 0.001
  control_dt_s: 0.002
  episode_steps: 5000
  solver_iterations: 4
  ls_iterations: 8
controller:
  step_end_posture: nominal
  # Role order: stance hip roll, yaw, pitch, knee, swing hip roll, yaw, pitch, knee (rad).
  alpha_bounds_rad: [[-0.15, 0.15], [-0.15, 0.15], [-0.6, 1.0], [-1.3, -0.66],
                     [-0.15, 0.38], [-0.2, 0.15], [0.2, 1.38], [-2.7, -1.2]]
  kd_bounds: [[2, 20], [2, 100], [2, 50], [2, 100], [0.5, 8]]
  kfp_bounds: [[0, 0.5], [0, 1.0], [0, 0.5], [0, 0.6]]
  kt_bounds: [[0, 2000], [0, 200], [0, 2000], [0, 200]]
es:
  population_size: 128
  sigma: 0.03
  output_bias_sigma_scale: 10.0
  learning_rate: 0.02
train:
  backend: native
  num_generations: 2000
  checkpoint_every: 10
  keep_checkpoints: 50
