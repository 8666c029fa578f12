# seod in highway-env (`--world highway-env`): the main job's setup with the safety filter Ψ and the
# expiration tables T of highway-env's vehicle (highway_env.vehicle.kinematics.Vehicle: a kinematic
# bicycle with β = arctan(½·tan δ), l_f = l_r = LENGTH/2 = 2.5 m, body 5 × 2 m, ContinuousAction's
# steering_range ±π/4) on its road (3 lanes of 4 m: 6 m from the centre line to the edge).
# `seod_sim.worlds.check_config` refuses to drive highway-env with other values, and the table check
# refuses a table built for other safety parameters (e.g. the default models/luts/path.npz).
extends: default.yaml
safety:
  l_r_m: 2.5
  delta_f_max_rad: 0.7853981633974483   # π/4, highway-env's steering_range
  lut: ../models/luts/highway_path.npz  # built by `make luts`; lipschitz: highway_lipschitz.npz beside it
  fallback:
    road_half_width_m: 5.25
    body_length_m: 5.0
    body_width_m: 2.0
