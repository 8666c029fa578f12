"""The plant: the simulator as a separate "vehicle" process (seo-plant).

Every tick τ it reads the actuator frames that arrived on CAN (checked: checksum, DLC, range,
counter), steps the simulator with the latest valid command, sends the radar scan (EgoSpeed,
RadarStatus, RadarObject frames) on CAN when the radar is due, and publishes camera / LiDAR frames
(when due) and the ground truth (every tick) over Zenoh.

Commands: until the first valid command arrives the vehicle is driven by `until_command`
("autopilot": the built-in ground-truth policy, "coast": no input, "brake": full brake); after that,
a command older than `command_timeout_s` is replaced by full braking (counted as a timeout) — the
vehicle's own watchdog. When the episode ends (collision, road departure, finish) the vehicle stands
still and sensors keep publishing; `exit_at_end` stops the loop instead.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from typing import Literal

import can
from seod_drivers.can_bus import drain
from seod_drivers.can_codec import ActuatorCodec, CanCodec, ErrorCounts, RadarScanEncoder
from seod_drivers.zenoh_frames import ZenohFramePublisher
from seod_sim.autopilot import GroundTruthPolicy
from seod_sim.worlds import SimulatedWorld

from seod.clock import Clock, Ratekeeper
from seod.drivers import ActuatorCommand, GroundTruth

log = logging.getLogger(__name__)
UntilCommand = Literal["autopilot", "coast", "brake"]
FULL_BRAKE = ActuatorCommand(0.0, 0.0, 1.0)


@dataclass
class PlantStats:
    ticks: int = 0
    commands: int = 0
    command_timeouts: int = 0
    radar_scans: int = 0
    can_frames_sent: int = 0
    published: dict[str, int] = field(default_factory=lambda: dict.fromkeys(("camera", "lidar", "truth"), 0))
    overruns: int = 0
    errors: dict[str, int] = field(default_factory=dict)


class Plant:
    def __init__(
        self,
        sim: SimulatedWorld,
        bus: can.BusABC,
        publisher: ZenohFramePublisher | None,
        clock: Clock,
        tau_s: float,
        codec: CanCodec | None = None,
        command_timeout_s: float = 0.2,
        until_command: UntilCommand = "autopilot",
    ) -> None:
        self.sim = sim
        self.bus = bus
        self.publisher = publisher
        self.clock = clock
        self.tau_s = tau_s
        codec = codec or CanCodec()
        self.errors = ErrorCounts(log)
        self.actuator = ActuatorCodec(codec, self.errors)
        self.radar = RadarScanEncoder(codec)
        self.command_timeout_s = command_timeout_s
        self.until_command = until_command
        self.autopilot = GroundTruthPolicy.for_simulator(sim)
        self.stats = PlantStats()
        self.truth: GroundTruth = sim.ground_truth()
        self.last_command: ActuatorCommand | None = None
        self._last_command_time: float | None = None
        self._timed_out = False
        self.stop_event = threading.Event()

    def current_command(self) -> ActuatorCommand:
        now = self.clock.now()
        if self._last_command_time is None or self.last_command is None:
            if self.until_command == "autopilot":
                return self.autopilot.act(self.truth)
            return FULL_BRAKE if self.until_command == "brake" else ActuatorCommand()
        if now - self._last_command_time > self.command_timeout_s:
            if not self._timed_out:
                self.stats.command_timeouts += 1
                log.warning(
                    "no actuator command for %.0f ms: braking", 1000 * (now - self._last_command_time)
                )
                self._timed_out = True
            return FULL_BRAKE
        return self.last_command

    def _receive(self) -> None:
        try:
            frames = drain(self.bus)
        except (can.CanError, OSError) as exc:
            self.errors.add("bus_error", f"receive: {exc}")
            return
        for msg in frames:
            command = self.actuator.decode(msg)
            if command is not None:
                self.last_command = command
                self._last_command_time = self.clock.now()
                self._timed_out = False
                self.stats.commands += 1

    def tick(self) -> GroundTruth:
        self._receive()
        out = self.sim.step(self.current_command(), self.tau_s)
        self.truth = out.truth
        if out.radar is not None:
            self.stats.radar_scans += 1
            for frame in self.radar.encode(out.radar, timestamp=self.clock.now()):
                try:
                    self.bus.send(frame, timeout=0.005)
                    self.stats.can_frames_sent += 1
                except (can.CanError, OSError) as exc:
                    self.errors.add("bus_error", f"send: {exc}")
        if self.publisher is not None:
            for name in ("camera", "lidar"):
                frame = getattr(out, name)
                if frame is not None:
                    self.publisher.publish(name, frame)
                    self.stats.published[name] += 1
            self.publisher.publish("truth", out.truth)
            self.stats.published["truth"] += 1
        self.stats.ticks += 1
        return out.truth

    def run(self, duration_s: float | None = None, exit_at_end: bool = False) -> PlantStats:
        """Tick in real time on `clock` until `duration_s`, a stop request or (optionally) the end."""
        keeper = Ratekeeper(self.tau_s, self.clock)
        start = self.clock.now()
        while not self.stop_event.is_set():
            truth = self.tick()
            if exit_at_end and truth.done:
                break
            if duration_s is not None and self.clock.now() - start >= duration_s:
                break
            keeper.keep_time()
        self.stats.overruns = keeper.stats.overruns
        self.stats.errors = self.errors.as_dict()
        return self.stats
