# The robust policy (issue 28): the policy shipped until 2026-12-20 (checkpoints/recipe_1khz-s0, the 1 kHz recipe's seed 0)
# trained on further with dynamics randomization, the recipe's last stage ('tracking') as one stage, and gates
# that add fixed_speed on 50 randomized models (seed 2) to the paper's suite: the run ends at the first
# checkpoint that passes the paper's suite on the nominal model and walks on >= 95 % of them. Episodes are 10 s.
# Training draws from ranges a little wider than the evaluation's (evaluate.robustness.EVAL_RANDOMIZE), from a
# pool of 128 models seeded by train.seed (1: apart from the evaluation's seed 0, the held-out check).
#   python -m hzd_mjx.train --config robust --run-dir runs/robust
env:
  physics_dt_s: 0.001
  control_dt_s: 0.002
  episode_steps: 10000        # 10 s (the recipe's last stage: 15 s); the falls to cure come in the first seconds
  solver_iterations: 4
  ls_iterations: 8
  command_resample_s: 3.0
  randomize:
    mass_scale: [0.75, 1.25]
    payload_kg: [0.0, 12.0]
    friction: [0.2, 1.3]
    damping_scale: [0.4, 3.5]
    strength_scale: [0.65, 1.25]
    latency_s: [0.0, 0.002]
    obs_noise_scale: [0.0, 2.5]
    num_models: 128
controller:
  step_end_posture: nominal
  width_leak: 0.15
  lean_leak: 0.15
  # Role order: stance hip roll, yaw, pitch, knee, swing hip roll, yaw, pitch, knee (rad).
  alpha_bounds_rad: [[-0.15, 0.15], [-0.15, 0.15], [-0.6, 1.0], [-1.3, -0.66],
                     [-0.15, 0.38], [-0.2, 0.15], [0.2, 1.38], [-2.7, -1.2]]
  kd_bounds: [[2, 20], [2, 100], [2, 50], [2, 100], [0.5, 8]]
  kfp_bounds: [[0, 0.5], [0, 1.0], [0, 0.5], [0, 0.6]]
  kt_bounds: [[0, 2000], [0, 200], [0, 2000], [0, 200]]
reward:
  vy: 0.3
  step_vx: 0.5
  step_vy: 1.0
  step_velocity_scale: 20.0
es:
  population_size: 128
  sigma: 0.02
  output_bias_sigma_scale: 10.0
  learning_rate: 0.01          # half the recipe's: Adam restarts from zero moments on a trained policy
train:
  backend: native
  seed: 1
  init_params: checkpoints/recipe_1khz-s0
  num_generations: 400
  checkpoint_every: 2
  keep_checkpoints: 50
  gate_every: 4
  gate_randomize: 50
  gate_randomize_seed: 2      # apart from the training pool (train.seed 1) and the evaluation (seed 0)
  gate_survival: 0.95
  stop_when: paper_suite
policy:
  mirror_observation: true
