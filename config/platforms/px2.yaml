# Nvidia Drive PX2 power profile (SEO.md §6): a ResNet-152 detector on TensorRT.
# One entry per model; a pipeline names its entry with `power:` (default: the pipeline's name).
name: nvidia-drive-px2
description: Nvidia Drive PX2, ResNet-152 detector under TensorRT (T_N = 16.211 ms, P_N = 7 W)
models:
  camera: {inference_s: 0.016211, power_w: 7.0, description: camera detector}
  lidar: {inference_s: 0.016211, power_w: 7.0, description: LiDAR detector}
  radar: {inference_s: 0.016211, power_w: 7.0, description: radar object tracker (critical)}
# The runtime's own CPU work (seod's loop and threads) is charged at one busy core's power.
cpu_power_w: 1.5
cpu_power_source: >-
  Estimate, not a measurement on a PX2: the PX2's CPUs are two Tegra X2 (Parker) SoCs, each 2 Denver 2
  + 4 Cortex-A57 cores at up to 2 GHz on 16 nm; the same SoC in the Jetson TX2 runs its whole CPU
  complex on the VDD_SYS_CPU rail, which NVIDIA's TX2 power-management guide lets tegrastats read.
  One fully busy A57-class core at 2 GHz is taken as 1.5 W (an upper figure for the 16 nm part);
  replace it with your own VDD_SYS_CPU reading under one busy thread.
