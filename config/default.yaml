# seod — the embedded default configuration (one vehicle, the SEO.md §9 setup).
# Relative paths are resolved against this file's directory.
vehicle: ego1
platform: platforms/px2.yaml
sensors: sensors.yaml

runtime:
  tau_ms: 20            # base period τ
  max_window: 50        # cap on δmax (ticks) when Δmax is large or infinite
  stale_after_ms: 100   # fail-safe: radar state older than this forces δmax = 0

radio:                  # Wi-Fi power model, P = α·φ + β
  alpha_up_mw_per_mbps: 283.17
  alpha_down_mw_per_mbps: 137.01
  beta_mw: 132.86

safety:                 # Ψ and the expiration table T (SEO.md §3–§4); a table is bound to these values
  sigma: 0.48
  r_bar_m: 4.0          # safety radius r̄
  l_r_m: 2.0
  delta_f_max_rad: 0.7853981633974483   # π/4
  v_max_mps: 20.0
  a_max_mps2: 3.0       # speed bound of the path method
  filtered: true        # false: Ψ passes u through (Δmax still computed)
  method: path          # path | lipschitz; table: models/luts/<method>.npz unless `lut:` is set
  horizon_m: 50.0       # arc length checked; no crossing within it ⇒ Δmax = inf (capped by max_window)
  bands_m: [1, 2, 4, 6, 8, 16]   # offset bands above r_min; Δmax = 0 below the first

pipelines:             # the main job: seod talks to a separate plant (seo-plant) over CAN and Zenoh
  - name: radar
    subset: critical
    period_ms: 20
    sensor: navtech_cts350x
    driver: can_radar     # object-list frames on `can:` (config/seod.dbc)
  - name: camera
    subset: optimizable
    period_ms: 20
    sensor: zed
    driver: zenoh_camera
    driver_options: {connect: "tls/127.0.0.1:7450"}   # seo-plant's Zenoh endpoint
    model: ../models/camera_detector.onnx
    optimization: offload
  - name: lidar
    subset: optimizable
    period_ms: 40
    sensor: velodyne_hdl32e
    driver: zenoh_lidar
    driver_options: {connect: "tls/127.0.0.1:7450"}
    model: ../models/lidar_detector.onnx
    optimization: offload

actuator: {driver: can_actuator}      # steering/throttle/brake command frame every tick
ground_truth:                         # the plant's status (collisions, end of road); omit on a vehicle
  driver: zenoh_truth
  driver_options: {connect: "tls/127.0.0.1:7450"}
# Drivers (seod.drivers registry; `python -c "import seod.drivers as d; print(d.available())"`):
#   in-process simulator: sim_radar, sim_camera, sim_lidar, sim_truth, sim_actuator (config/inprocess.yaml)
#   separate plant process (seo-plant): can_radar + can_actuator (bus: `can:`), zenoh_camera, zenoh_lidar,
#   zenoh_truth (driver_options: connect: tls/127.0.0.1:PORT); recordings: replay_radar, replay_camera,
#   replay_lidar, replay_truth (driver_options: recording: DIR, pace: recorded | asap).

can:                    # radar object frames in, actuator commands out (SEO.md §8; config/seod.dbc)
  interface: remote     # socketcan (vcan0: config/vcan.yaml) | virtual (in-process) | remote (seod's CAN hub)
  channel: unix         # vcan0 | a virtual channel name | remote: unix (socket in seo-run's 0700 dir) or tcp/127.0.0.1:0
  secoc: true           # actuator command and radar frames authenticated (SecOC-style, CAN FD; keys: seo-pki secoc)

scenario: scenarios/straight_2.yaml   # the simulator's world (sim_* drivers, seo-plant): SEO.md §9

offload:                # offloading to seo-edge over Zenoh (SEO.md §7; seod.offload)
  zenoh: zenoh/vehicle.json5   # loopback peer session, no listener; connects to seo-edge on tls/127.0.0.1:7447
  edge_zenoh: zenoh/edge.json5 # seo-edge's session: listens on tls/127.0.0.1:7447 (mutual TLS)
  key_prefix: seo       # requests on seo/<vehicle>/offload/<model>
  encoding: zlib        # raw | zlib: bits sent set E_tx (zlib ≈ 0.4× of raw on camera frames)
  zlib_level: 1
  channel: emulated     # emulated: Rayleigh uplink rate + held-back T_tx; measured: a real link
  rayleigh_scale_mbps: 20.0
  seed: 0
  estimate_window: 8    # δ̂: moving averages over the last 8 observations
  margin_ms: 2.0        # added to δ̂ before rounding up to ticks
  retry_after_ms: 1000  # after a failed offload the model runs locally this long, then probes again
  late_grace_ms: 20     # query kept open past the deadline so late replies are counted (never used)
  edge_id: edge0
  discovery: static     # static: the edge the session reaches | liveliness: every live edge (a fleet, seo-fleet)
  health_period_ms: 250 # liveliness: how often the edges' load figures are polled

controller:             # main controller π (seod.controller); gains: see ControllerConfig
  kind: neural          # classical | neural (the behaviour-cloned ONNX policy)
  model: ../models/policy.onnx
  target_speed_mps: 11.1

security:               # every Zenoh link is mutual TLS with access control (seod.pki, seod.roster)
  # pki: DIR            # ca.pem + <id>.pem/.key; default out/pki in the current directory, where `make run`
  #                     # creates a development PKI (never inside the installed package); $SEOD_PKI overrides
  roster: fleet.yaml    # who may join and what each may do ($SEOD_ROSTER overrides)
