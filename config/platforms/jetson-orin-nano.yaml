# Nvidia Jetson Orin Nano (15 W mode): a smaller edge platform for the "limited hardware" case.
# Illustrative figures for a ResNet-class detector under TensorRT; measure your own with tegrastats.
name: jetson-orin-nano
description: Jetson Orin Nano 15 W mode, ResNet-class detector under TensorRT (illustrative)
models:
  camera: {inference_s: 0.021, power_w: 9.0, description: camera detector}
  lidar: {inference_s: 0.021, power_w: 9.0, description: LiDAR detector}
  radar: {inference_s: 0.021, power_w: 9.0, description: radar object tracker (critical)}
# The runtime's own CPU work (seod's loop and threads) is charged at one busy core's power.
cpu_power_w: 1.0
cpu_power_source: >-
  Estimate, not a measurement: the Orin Nano's 6 Cortex-A78AE cores run at 1.5 GHz in the 15 W
  nvpmodel mode (8 nm); one fully busy core is taken as 1.0 W. tegrastats reports the CPU with the
  GPU and CV engines on VDD_CPU_GPU_CV; replace it with that rail's rise under one busy thread.
