# Nvidia Jetson Orin Nano (15 W mode): a smaller edge platform for the "limited hardware" case.
# Illustrative figures for a ResNet-class detector under TensorRT; measure your own with tegrastats.
name: jetson-orin-nano
description: Jetson Orin Nano 15 W mode, ResNet-class detector under TensorRT (illustrative)
models:
  camera: {inference_s: 0.021, power_w: 9.0, description: camera detector}
  lidar: {inference_s: 0.021, power_w: 9.0, description: LiDAR detector}
  radar: {inference_s: 0.021, power_w: 9.0, description: radar object tracker (critical)}
