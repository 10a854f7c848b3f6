# The paper's task and Table III with the camera + lidar network, read so that it learns (issue 23):
# one update every 4 env steps with the target copied every 3200 (Table III's 800 read as updates),
# the camera's conv features projected to 64 through Linear -> LayerNorm -> tanh, and the camera's
# far plane at 45 m (the 30 m world's diagonal is 42 m; at 15 m the goal, >= 20 m away, was unseen).
#   qrkit train --out RUN --config examples/configs/paper-camera.yaml --seed 0
sim:
  world:
    size: 30.0
    num_obstacles: 40
    obstacle_size: 1.0
    goal_radius: 0.5
    goal_height: 1.0
    min_start_goal_distance: 20.0
    spawn_margin: 1.0
    clearance: 1.0
    wall_height: 1.0
    wall_thickness: 0.2
  robot:
    length: 0.5
    width: 0.4
    height: 0.3
    control_period: 0.5
    actions:
    - - 1.0
      - -1.0
    - - 1.0
      - -0.5
    - - 1.0
      - 0.0
    - - 1.0
      - 0.5
    - - 1.0
      - 1.0
    - - 0.5
      - -1.0
    - - 0.5
      - 0.0
    - - 0.5
      - 1.0
    - - 0.0
      - -1.0
    - - 0.0
      - 0.0
    - - 0.0
      - 1.0
    collision_step: 0.05
  camera:
    width: 80
    height: 80
    frame_stack: 4
    fov_deg: 90.0
    mount_height: 0.4
    near: 0.05
    far: 45.0
  lidar:
    beams: 180
    angle_min_deg: -90.0
    angle_max_deg: 90.0
    range_min: 0.1
    range_max: 10.0
    mount_height: 0.2
  reward:
    obstacle_distance: 1.5
    obstacle_penalty: -1.0
    obstacle_mode: on_entry
    walls_are_obstacles: false
    progress_scale: 0.1
    smoothness_scale: 0.01
    goal_distance: 1.0
    goal_reward: 20.0
    collision_penalty: -20.0
  episode:
    max_steps: 400
agent:
  algo: qr-d3qn
  per: true
  observation: camera+lidar
  quantiles: 30
  gamma: 0.99
  learning_rate: 0.0001
  adam_eps: 1.0e-08
  batch_size: 32
  replay_size: 40000
  target_update: 3200
  epsilon_start: 1.0
  epsilon_final: 0.1
  epsilon_decay_steps: 200000
  learning_starts: 1000
  train_freq: 4
  per_alpha: 0.6
  per_beta_start: 0.4
  per_eps: 1.0e-06
  kappa: 1.0
  max_grad_norm: 10.0
  conv_channels:
  - 32
  - 64
  - 64
  camera_projection: 64
  lstm_hidden: 64
  hidden: 256
  scan_chunk: 10
  precision: float32
steps: 435000
checkpoint_every: 25000
log_every: 1000
keep_checkpoints: 0
