"""seod_sim — the simulated world: the §9 road and vehicle, sensor rendering, scenarios, the autopilot,
the plant process (the simulated vehicle on CAN and Zenoh), the drive recorder and the in-process
drivers.

seod itself never imports this package; it sees the world only through drivers: the in-process ones
(`sim_*`) live here, in `seod_sim.drivers`.
"""
