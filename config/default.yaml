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

pipelines:
  - name: radar
    subset: critical
    period_ms: 20
    sensor: navtech_cts350x
    driver: sim_radar
  - name: camera
    subset: optimizable
    period_ms: 20
    sensor: zed
    driver: sim_camera
    model: ../models/camera_detector.onnx
    optimization: offload
  - name: lidar
    subset: optimizable
    period_ms: 40
    sensor: velodyne_hdl32e
    driver: sim_lidar
    model: ../models/lidar_detector.onnx
    optimization: offload

controller:             # main controller π (seod.controller); gains: see ControllerConfig
  kind: neural          # classical | neural (the behaviour-cloned ONNX policy)
  model: ../models/policy.onnx
  target_speed_mps: 11.1
