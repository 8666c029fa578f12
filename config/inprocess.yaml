# One process: the simulator runs inside seod (sim_* drivers, a virtual CAN channel). Tests, quick trials.
extends: default.yaml
pipelines:
  - {name: radar, subset: critical, period_ms: 20, sensor: navtech_cts350x, driver: sim_radar}
  - {name: camera, subset: optimizable, period_ms: 20, sensor: zed, driver: sim_camera,
     model: ../models/camera_detector.onnx, optimization: offload}
  - {name: lidar, subset: optimizable, period_ms: 40, sensor: velodyne_hdl32e, driver: sim_lidar,
     model: ../models/lidar_detector.onnx, optimization: offload}
actuator: {driver: sim_actuator}
ground_truth: {driver: sim_truth}
can: {interface: virtual, channel: seod}
