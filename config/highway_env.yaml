# seod in highway-env (`--world highway-env`): the main job's setup with the safety filter Ψ and the
# expiration tables T of highway-env's vehicle (highway_env.vehicle.kinematics.Vehicle: a kinematic
# bicycle with β = arctan(½·tan δ), l_f = l_r = LENGTH/2 = 2.5 m, body 5 × 2 m, ContinuousAction's
# steering_range ±π/4) on highway-env's straight road with the scenario's lanes (the shipped scenarios:
# 3 lanes of 3.5 m, 5.25 m from the centre line to the edge — seod_sim.highway_world says why not
# highway-v0's 4-m lanes: the camera's lane detector is trained on 3.5-m lanes).
# `seod_sim.worlds.check_config` refuses to drive highway-env with other values, and the table check
# refuses a table built for other safety parameters (e.g. the default models/luts/path.npz).
#
# No model-mismatch margin: highway-env's Euler step differs from Ψ's continuous bicycle by at most
# ½·|a|·τ² along the path (5 m/s² · (25 ms)² / 2 = 1.6 mm) plus (v·τ)²·sin β/(2·l_r) across it (8.7 mm at
# 45 km/h, τ = 25 ms, full steering); measured over 824 steps of two drives: ≤ 6.1 mm, ≤ 2.8e-4 rad,
# speed exact. At r ≥ r̄ = 4 m that moves h by ≤ 6.1 mm / (4 m)² ≈ 4e-4 per tick, and Ψ re-reads the
# state every tick; range_margin_m (0.3 m, the radar's noise, ≈ 0.019 in h at 4 m) is unchanged.
extends: default.yaml
safety:
  l_r_m: 2.5
  delta_f_max_rad: 0.7853981633974483   # π/4, highway-env's steering_range
  lut: ../models/luts/highway_path.npz  # built by `make luts`; lipschitz: highway_lipschitz.npz beside it
  fallback:
    road_half_width_m: 5.25             # 3 lanes of 3.5 m (the scenario's road_width_m / 2)
    body_length_m: 5.0
    body_width_m: 2.0
