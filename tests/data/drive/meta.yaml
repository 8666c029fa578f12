format: seod-recording/2
start_unix_ns: 1797584130888818167
start_utc: '2026-12-18T08:55:30.888818+00:00'
scenario:
  name: short_drive
  file: short_drive.yaml
scenario_parameters:
  name: short_drive
  seed: 5
  road_length_m: 40.0
  road_width_m: 10.5
  lanes: 3
  start_lane: null
  obstacles: 2
  obstacle_radius_m: 0.6
  obstacle_zone:
  - 0.6666666666666666
  - 0.95
  obstacle_min_gap_m: 9.0
  way_through: true
  pass_clearance_m: 5.0
  way_edge_m: 0.7
  speed_min_kmh: 35.0
  speed_max_kmh: 45.0
  physics_dt_ms: 10.0
  vehicle:
    l_f_m: 2.0
    l_r_m: 2.0
    length_m: 4.6
    width_m: 1.8
    max_steer_rad: 0.7853981633974483
    max_accel_mps2: 3.0
    max_brake_mps2: 8.0
    max_speed_mps: 20.0
  camera:
    period_ms: 20.0
    width: 128
    height: 64
    fov_deg: 90.0
    mount_height_m: 1.5
    horizon_row: 20.0
    noise_std: 0.0
  lidar:
    period_ms: 40.0
    beams: 180
    fov_deg: 180.0
    range_max_m: 50.0
    noise_std_m: 0.02
    see_road_edges: true
  radar:
    period_ms: 20.0
    fov_deg: 150.0
    range_max_m: 100.0
    range_noise_std_m: 0.1
    angle_noise_std_deg: 0.3
    velocity_noise_std_mps: 0.1
    ego_speed_noise_std_mps: 0.02
  source: short_drive.yaml
seed: 5
world: sim
dt_s: 0.02
pace: asap
target_speed_mps: 10.495365817665645
obstacles:
- id: 0
  x_m: 28.545006822072555
  y_m: 2.2931445542908677
  radius_m: 0.6
- id: 1
  x_m: 37.55186184271848
  y_m: 1.5279713178594667
  radius_m: 0.6
files:
  can: can.log
  sensors: sensors.mcap
counts:
  can_frames: 878
  camera: 191
  lidar: 95
  truth: 192
result:
  ticks: 191
  t_s: 3.82
  finished: true
  collided: false
  off_road: false
  interrupted: false
versions:
  seod: 0.1.0
  python: 3.11.7
  numpy: 2.4.6
  python-can: 4.6.1
  cantools: 45.1.0
  mcap: 1.6.0
  foxglove-sdk: 0.30.3
dbc: shipped:config/seod.dbc
