# The main job with a Continental ARS 408-21 radar (object mode, config/ars408.dbc) instead of the
# project's radar protocol: `seo-run --config config/ars408.yaml` (seo-plant emulates the sensor).
# The ARS 408 has no SecOC: its frames are not authenticated (see README, "CAN"); seod's actuator
# command still is (can.secoc from default.yaml).
extends: default.yaml

pipelines:
  - name: radar
    subset: critical
    period_ms: 20       # the plant's radar cycle (a real ARS 408 cycles at ~72 ms: set 80 and runtime.stale_after_ms ≥ 160)
    sensor: navtech_cts350x
    driver: ars408_radar
    driver_options:
      sensor_id: 0          # message IDs + 0x10·sensor_id
      mount_x_m: 3.7        # sensor position in the car's frame (front bumper), x forward, y left
      mount_y_m: 0.0
      mount_yaw_deg: 0.0    # boresight, left positive
      min_prob_of_exist: 0.75   # drop objects below this probability of existence (Obj_2_Quality)
      accept_predicted: true
      send_quality: true
      send_ext_info: false
      max_distance_m: 196
  - name: camera
    subset: optimizable
    period_ms: 20
    sensor: zed
    driver: zenoh_camera
    driver_options: {connect: "tls/127.0.0.1:7450"}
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
