# The main job over SocketCAN on a Linux host (hardware-in-the-loop style):
#   sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0
#   seo-run --config config/vcan.yaml
extends: default.yaml
can: {interface: socketcan, channel: vcan0}
