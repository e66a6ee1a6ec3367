env:
  model_variant: feet
  physics_dt_s: 0.002
  control_dt_s: 0.002
  episode_steps: 2500
  solver_iterations: 4
  ls_iterations: 8
  command_vx_range:
  - -0.5
  - 1.0
  command_vy_range:
  - -0.3
  - 0.3
  command_resample_s: 0.0
  command_time_jitter_s: 0.0
  command_zero_probability: 0.0
  command_edge_probability: 0.0
  init_joint_noise_rad: 0.02
  init_height_noise_m: 0.01
  push_probability: 0.0
  push_force_range_N:
  - 0.0
  - 50.0
  push_duration_s: 0.1
  push_time_range_s:
  - 1.0
  - 3.0
  max_abs_angle_rad: 0.5
  pelvis_height_range_m:
  - 0.75
  - 1.1
  min_foot_distance_m: 0.05
  randomize:
    mass_scale:
    - 1.0
    - 1.0
    payload_kg:
    - 0.0
    - 0.0
    friction: null
    damping_scale:
    - 1.0
    - 1.0
    strength_scale:
    - 1.0
    - 1.0
    latency_s:
    - 0.0
    - 0.0
    obs_noise_scale:
    - 0.0
    - 0.0
    num_models: 16
reward:
  vx: 0.2
  vy: 0.15
  height: 0.1
  torque: 0.1
  com: 0.1
  orientation: 0.15
  angvel: 0.1
  foot_distance: 0.1
  vx_scale: 10.0
  vy_scale: 10.0
  height_scale: 100.0
  height_target_m: 0.95
  torque_scale: 0.0001
  com_scale: 100.0
  orientation_scale: 20.0
  angvel_scale: 1.0
  foot_distance_target_m: 0.27
  foot_distance_scale: 100.0
  alive_bonus: 0.0
  step_vx: 0.0
  step_vy: 0.0
  step_velocity_scale: 10.0
controller:
  step_time_s: 0.35
  touchdown_swap: false
  touchdown_height_m: 0.02
  step_end_posture: nominal
  lateral_derivative: mid_step
  width_leak: 0.0
  lean_leak: 0.0
  kp:
  - 400.0
  - 400.0
  - 400.0
  - 400.0
  - 100.0
  alpha_bounds_rad:
  - - -0.15
    - 0.15
  - - -0.15
    - 0.15
  - - -0.6
    - 1.0
  - - -1.3
    - -0.66
  - - -0.15
    - 0.38
  - - -0.2
    - 0.15
  - - 0.2
    - 1.38
  - - -2.7
    - -1.2
  kd_bounds:
  - - 2.0
    - 20.0
  - - 2.0
    - 100.0
  - - 2.0
    - 50.0
  - - 2.0
    - 100.0
  - - 0.5
    - 8.0
  kfp_bounds:
  - - 0.0
    - 0.5
  - - 0.0
    - 1.0
  - - 0.0
    - 0.5
  - - 0.0
    - 0.6
  kt_bounds:
  - - 0.0
    - 2000.0
  - - 0.0
    - 200.0
  - - 0.0
    - 2000.0
  - - 0.0
    - 200.0
  foot_placement_ramp: 0.2
  ankle_offset_rad: -0.8726646259971648
policy:
  hidden_sizes:
  - 32
  - 32
  - 32
  - 32
  final_layer_scale: 0.01
  vx_range_mps:
  - -1.0
  - 1.5
  vy_range_mps:
  - -0.5
  - 0.5
  error_vx_range_mps:
  - -1.0
  - 1.0
  error_vy_range_mps:
  - -0.5
  - 0.5
  roll_range_rad:
  - -0.5
  - 0.5
  pitch_range_rad:
  - -0.5
  - 0.5
  yaw_range_rad:
  - -0.5
  - 0.5
  roll_rate_range_radps:
  - -3.0
  - 3.0
  pitch_rate_range_radps:
  - -3.0
  - 3.0
  yaw_rate_range_radps:
  - -3.0
  - 3.0
  mirror_observation: true
es:
  population_size: 128
  sigma: 0.03
  sigma_decay: 1.0
  sigma_min: 0.001
  learning_rate: 0.02
  learning_rate_decay: 1.0
  learning_rate_min: 0.0
  weight_decay: 0.005
  episodes_per_member: 1
  output_bias_sigma_scale: 10.0
train:
  backend: mjx
  num_generations: 2000
  seed: 0
  checkpoint_every: 10
  keep_checkpoints: 50
  num_threads: 0
  native_tick: numba
  init_params: ''
  stages:
  - name: walk-5s
    until:
      mean_episode_s: 4.0
      for_generations: 3
    overrides: {}
  - name: walk-10s
    until:
      mean_episode_s: 8.5
      for_generations: 3
    overrides:
      env.episode_steps: 5000
  - name: commands-15s
    until:
      mean_episode_s: 12.0
      for_generations: 3
    overrides:
      env.episode_steps: 7500
      env.command_resample_s: 5.0
      reward.vy: 0.3
      train.gate_every: 10
  - name: tracking
    until: null
    overrides:
      env.episode_steps: 7500
      env.command_resample_s: 3.0
      reward.vy: 0.3
      reward.step_vx: 0.5
      reward.step_vy: 1.0
      reward.step_velocity_scale: 20.0
      controller.width_leak: 0.15
      controller.lean_leak: 0.15
      es.sigma: 0.02
      env.command_zero_probability: 0.2
      env.command_edge_probability: 0.3
      env.command_time_jitter_s: 1.0
      train.checkpoint_every: 2
      train.gate_every: 4
  gate_every: 0
  stop_when: paper_suite
  gate_randomize: 0
  gate_randomize_seed: 1
  gate_survival: 0.95
  gate_timeout_s: 1800.0
# end of the resolved config (hzd_mjx)
