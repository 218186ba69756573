# @package _global_
# The balance task: Robinion2 on the board over the roller (balance/env.py EnvConfig, balance/scene.py SceneConfig).
# The keys at the top level are the common switches; env: and scene: hold every other EnvConfig / SceneConfig
# field with its default (tests/test_train.py checks they match the dataclasses).
task: balance
reward: reference  # reference: the sum the reference code computes (behind the paper's numbers; the default
                   # because it learns, results/pls_r/NOTES.md); paper: eq. 2-6 as printed
randomize: true  # domain randomization (Table IV)
board_attach: right_foot  # right_foot: welded as in the reference code; none: a free board (the paper's text)
max_episode_length: 1000  # control steps at 60 Hz (16.7 s)
time_out: true
obs: paper  # actor observation: paper (Table III) or deployable (on-board sensors; the critic keeps the full state)
env:
  failure_reward: -1.0
  board_weight: 20.0
  foot_weight: 20.0
  torso_min_z: 0.35
  foot_max_dist: 0.08
  board_max_yaw_deg: 5.0
  ground_eps: 0.002
  joint_pos_noise: 0.03
  joint_vel_noise: 0.1
  action_noise: 0.003
  mass_range: [0.85, 1.15]
  kp_range: [0.75, 1.25]
  kd_range: [0.9, 1.1]
  board_imu: true  # obs=deployable: an IMU on the board (roll angle and rate)
  sensor_noise: false  # obs=deployable: Gaussian sensor noise (balance/env.py SENSOR_NOISE)
  obs_latency: 0  # obs=deployable: control steps of sensor latency (0 or 1; the previous targets are never late)
  roller_sensor: false  # obs=deployable: a range finder on the board (where the roller is along it)
  obs_history: 1  # obs=deployable: consecutive readings the actor sees, newest first (1-16)
  capture: true
  capacity_check_every: 250
  seeds: null  # per-block world seeds: set only by seed-batched training (use the top-level seeds=[...])
scene:
  roller_fixed: false
  roller_inertia_scale: 12.0  # x the true solid-cylinder inertia: 12 ~ the reference URDF's roller (1: the true one)
  roller_shape: capsule  # capsule | cylinder (collision shape; the reference's Isaac Gym loads its cylinder as a capsule)
  control_dt: 0.016666666666666666
  substeps: 3  # physics steps per control step (180 Hz; the reference: 2 PhysX substeps)
  armature: 0.01
  self_collisions: false
  friction: 1.0
  rigid_gap: 0.005
  clearance: 0.0005
  iterations: 20
  ls_iterations: 10
  solver: newton
  integrator: implicitfast
  cone: pyramidal
  multiccd: true
  solver_warnings: false  # MuJoCo Warp's "(linesearch) iteration limit reached" console notes
  nconmax: 48
  njmax: 256
