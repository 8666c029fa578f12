"""seod_sim — the simulated world: the §9 road and vehicle, sensor rendering, scenarios, the autopilot,
the plant process (the simulated vehicle on CAN and Zenoh) and the drive recorder.

seod itself never imports this package; it sees the world only through the drivers in `seod_drivers`.
"""
