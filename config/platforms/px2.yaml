# Nvidia Drive PX2 power profile (SEO.md §6): a ResNet-152 detector on TensorRT.
# One entry per model; a pipeline names its entry with `power:` (default: the pipeline's name).
name: nvidia-drive-px2
description: Nvidia Drive PX2, ResNet-152 detector under TensorRT (T_N = 16.211 ms, P_N = 7 W)
models:
  camera: {inference_s: 0.016211, power_w: 7.0, description: camera detector}
  lidar: {inference_s: 0.016211, power_w: 7.0, description: LiDAR detector}
  radar: {inference_s: 0.016211, power_w: 7.0, description: radar object tracker (critical)}
