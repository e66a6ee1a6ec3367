# The main job on a CPU: a walking policy from scratch in one run (`--seed 1` trained checkpoints/cassie_walk),
# in the stages of the hand-steered lineage (docs/history.md): the `walk` preset's settings at 500 Hz
# physics plus policy.mirror_observation, 5-s, then 10-s, then 15-s episodes with a new command every 5 s, then the
# tracking stage: a new command every 3 s (each component at 0 or at an end of its range now and then, each
# change up to 1 s off the 3-s grid), the per-step tracking terms, the width and lean leaks and sigma 0.02,
# with the paper's gate suite every 4 generations, ending at the first checkpoint that passes it
# (RUN_DIR/best/). Gates run from the commands stage on (none pass before it). Stages do not accumulate:
# each lists what it changes from the settings below. configs/recipe_1khz.yaml is the same at 1 kHz with
# uniform commands on the grid (checkpoints/cassie_walk/TRAINING.md, "How today's recipe was arrived at", compares them).
env:
  physics_dt_s: 0.002         # 500 Hz physics and PD, the controller's rate (docs/design.md "Training rates")
  control_dt_s: 0.002
  episode_steps: 2500         # 5 s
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
  gate_every: 0               # stages 1-2: no gates (nothing walks the suite yet)
  stop_when: paper_suite
  stages:
    - name: walk-5s           # TRAINING.md stage 1: 1.77 s -> 4.43 s mean episode in 68 generations
      until: {mean_episode_s: 4.0, for_generations: 3}
    - name: walk-10s          # stage 2
      until: {mean_episode_s: 8.5, for_generations: 3}
      overrides: {env.episode_steps: 5000}
    - name: commands-15s      # stages 3 (20-s episodes there) and 5: a new command every few seconds
      until: {mean_episode_s: 12.0, for_generations: 3}
      overrides: {env.episode_steps: 7500, env.command_resample_s: 5.0, reward.vy: 0.3, train.gate_every: 10}
    - name: tracking          # stages 4-6 at once: per-step tracking terms, width and lean leaks, sigma 0.02
      overrides: {env.episode_steps: 7500, env.command_resample_s: 3.0, reward.vy: 0.3,
                  reward.step_vx: 0.5, reward.step_vy: 1.0, reward.step_velocity_scale: 20.0,
                  controller.width_leak: 0.15, controller.lean_leak: 0.15, es.sigma: 0.02,
                  env.command_zero_probability: 0.2, env.command_edge_probability: 0.3, env.command_time_jitter_s: 1.0,
                  train.checkpoint_every: 2, train.gate_every: 4}
policy:
  mirror_observation: true
