"""The plant: the simulator as a separate "vehicle" process (seo-plant).

Every tick τ it reads the actuator frames that arrived on CAN (checked: checksum, DLC, range,
counter), steps the simulator with the latest valid command, sends the radar scan (EgoSpeed,
RadarStatus, RadarObject frames) on CAN when the radar is due, and publishes camera / LiDAR frames
(when due) and the ground truth (every tick) over Zenoh.

Commands: until the first valid command arrives the vehicle is driven by `until_command`
("autopilot": the built-in ground-truth policy, "coast": no input, "brake": full brake); after that,
when no valid (with SecOC: authentic) command arrived for `command_timeout_s` the vehicle makes a
controlled stop — wheels straight, `stop_brake` of full braking to standstill (counted as a
timeout): the vehicle's own watchdog.

The radar protocol is the project's (`RadarScanEncoder`, config/seod.dbc) or an emulated
Continental ARS 408-21 (`seod_drivers.ars408_emulator`, which also takes the RadarCfg seod sends).
With a `SecOcNode` the actuator command must come secured and the radar frames go out secured;
freshness requests and answers are exchanged every tick (seod_drivers.can_secoc). When the episode ends (collision, road departure, finish) the vehicle stands
still and sensors keep publishing; `exit_at_end` stops the loop instead.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from typing import Literal, Protocol

import can
from seod_drivers.can_bus import drain
from seod_drivers.can_codec import ActuatorCodec, CanCodec, ErrorCounts, FrameError, RadarScanEncoder
from seod_drivers.can_secoc import SecOcNode
from seod_drivers.zenoh_frames import ZenohFramePublisher
from seod_sim.autopilot import GroundTruthPolicy
from seod_sim.worlds import SimulatedWorld

from seod.clock import Clock, Ratekeeper
from seod.config import Config
from seod.drivers import ActuatorCommand, GroundTruth, RadarScan

log = logging.getLogger(__name__)
UntilCommand = Literal["autopilot", "coast", "brake"]
FULL_BRAKE = ActuatorCommand(0.0, 0.0, 1.0)


class RadarProtocol(Protocol):
    """What the plant's radar speaks: scans → frames; `on_frame` takes what the radar receives."""

    def encode(self, scan: RadarScan, timestamp: float) -> list[can.Message]: ...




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
        radar: RadarProtocol | None = None,
        secoc: SecOcNode | None = None,
        stop_brake: float = 0.5,
    ) -> None:
        self.sim = sim
        self.bus = bus
        self.publisher = publisher
        self.clock = clock
        self.tau_s = tau_s
        codec = codec or CanCodec()
        self.errors = ErrorCounts(log)
        self.secoc = secoc
        self.actuator = ActuatorCodec(codec, self.errors, secoc.receive if secoc is not None else None)
        self.radar: RadarProtocol = radar if radar is not None else RadarScanEncoder(codec)
        self.stop_command = ActuatorCommand(0.0, 0.0, stop_brake)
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
                    "no %sactuator command for %.0f ms: controlled stop",
                    "authentic " if self.secoc is not None else "", 1000 * (now - self._last_command_time),
                )  # fmt: skip
                self._timed_out = True
            return self.stop_command
        return self.last_command

    def _receive(self) -> None:
        try:
            frames = drain(self.bus)
        except (can.CanError, OSError) as exc:
            self.errors.add("bus_error", f"receive: {exc}")
            return
        for msg in frames:
            if self._radar_receives(msg):
                continue
            command = self.actuator.decode(msg)
            if command is not None:
                self.last_command = command
                self._last_command_time = self.clock.now()
                self._timed_out = False
                self.stats.commands += 1

    def _radar_receives(self, msg: can.Message) -> bool:
        """Frames for the radar (an ARS 408's RadarCfg): True when the radar took `msg`."""
        on_frame = getattr(self.radar, "on_frame", None)
        if on_frame is None:
            return False
        try:
            return bool(on_frame(msg))
        except FrameError as exc:
            self.errors.add(exc.kind, exc.detail)
            return True

    def _radar_frames(self, scan: RadarScan | None) -> list[can.Message]:
        """This tick's frames: SecOC's freshness requests and answers, then the radar scan."""
        frames = self.secoc.outgoing() if self.secoc is not None else []
        if scan is not None:
            self.stats.radar_scans += 1
            scan_frames = self.radar.encode(scan, self.clock.now())
            if self.secoc is not None:
                scan_frames = [self.secoc.protect(f) for f in scan_frames]
            frames += scan_frames
        return frames

    def tick(self) -> GroundTruth:
        self._receive()
        out = self.sim.step(self.current_command(), self.tau_s)
        self.truth = out.truth
        for frame in self._radar_frames(out.radar):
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


def radar_protocol(config: Config, choice: str | None = None) -> RadarProtocol | None:
    """The radar the plant emulates: `choice` ("seod" | "ars408"), else the config's radar pipeline's
    driver (``ars408_radar`` → an ARS 408 with that pipeline's options). None: the project's protocol."""
    from seod_drivers.ars408_codec import Ars408Options
    from seod_drivers.ars408_emulator import Ars408Emulator

    radar = next((p for p in config.pipelines if p.subset == "critical"), None)
    if choice is None:
        choice = "ars408" if radar is not None and radar.driver == "ars408_radar" else "seod"
    if choice == "seod":
        return None
    raw = radar.driver_options if radar is not None and radar.driver == "ars408_radar" else {}
    where = f"pipelines[{radar.name if radar else 'radar'}].driver_options"
    options = Ars408Options.parse(raw, where, file=str(config.source))
    log.info("emulating a Continental ARS 408-21 (sensor ID %d; no SecOC on its frames)", options.sensor_id)
    return Ars408Emulator(options)


def secoc_node(config: Config, codec: CanCodec, clock: Clock, radar: RadarProtocol | None) -> SecOcNode | None:
    """The vehicle's and radar's SecOC node when `can.secoc` is on (keys: can.secoc_keys or PKI/secoc).
    An emulated ARS 408 has no SecOC: then only the actuator command is verified."""
    from seod_drivers.can_secoc import node_for

    from seod.offload.session import pki_dir

    plain_radar = radar is not None
    node = node_for(codec, config.can, pki_dir(config), ("VEHICLE", "RADAR"), clock.now, send=not plain_radar)
    if node is not None:
        log.info(
            "SecOC on: actuator command verified%s (CAN FD)",
            "; the ARS 408's frames are not authenticated" if plain_radar else ", radar frames authenticated",
        )
    return node
