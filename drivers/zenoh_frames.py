"""Camera / LiDAR / ground-truth frames over Zenoh (payloads: seod_drivers.frame_codec).

Keys: ``<prefix>/<vehicle>/sensor/<name>`` (name: camera, lidar, radar) and ``<prefix>/<vehicle>/truth``
(ground truth with collision / road-departure / finish status). The plant (seo-plant) publishes;
the daemon subscribes with the drivers ``zenoh_camera``, ``zenoh_lidar``, ``zenoh_truth``.

Driver options: ``zenoh_config`` (JSON5 file; default config/zenoh/plant_peer.json5), ``connect``
(an endpoint such as ``tls/127.0.0.1:7450`` overriding the file's), ``key`` (default from the config's
vehicle name and the offload key prefix), ``stale_after_ms`` (how long without a frame before
`status().stale`; seod counts the stale ticks per source, `source_stale_ticks`), ``max_queue_bytes``.
The session opens through the project's one loader (seod.offload.session): mutual TLS with the
vehicle's certificate, access control from the fleet roster (frames only from the roster's plants,
on this vehicle's keys), scouting off, loopback only, no listener.
`read()` never blocks: it drains the subscriber's queue, bounded by count and by bytes (a flood
pushes out the oldest frames, counted as ``queue_overflow``); malformed payloads are counted
(``bad_payload``), logged and dropped.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import threading
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh
from seod_drivers.frame_codec import FrameFormatError, decode_frame, encode_frame

from seod.clock import Clock
from seod.config import ConfigError, meta, positive
from seod.counted_log import CountedLog
from seod.drivers import DriverContext, DriverError, DriverKind, DriverSpec, DriverStatus, Frame
from seod.keyspace import KeySpace
from seod.offload.session import FRAMES_ZENOH, PLANT_ZENOH, ZenohConfigError, node_security, open_session

log = logging.getLogger(__name__)

PLANT_CONFIG = PLANT_ZENOH
PEER_CONFIG = FRAMES_ZENOH
#: A camera frame is ~25 KB: 64 frames by count, 4 MiB by bytes, whichever comes first.
DEFAULT_QUEUE_BYTES = 4 * 1024 * 1024


def sensor_key(vehicle: str, sensor: str, prefix: str = "seo") -> str:
    return KeySpace(prefix).sensor(vehicle, sensor)


def truth_key(vehicle: str, prefix: str = "seo") -> str:
    return KeySpace(prefix).truth(vehicle)


class ZenohFrameSource:
    """Subscribes to one key; frames are queued by Zenoh's callback thread and drained by `read()`.

    Frames are restamped with the driver clock's time of arrival, like the CAN radar's scans: the
    sender's clock (the plant's simulated time, another host's monotonic clock) means nothing here,
    and an age computed across clocks would be garbage.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        clock: Clock,
        stale_after_s: float,
        maxlen: int = 64,
        max_bytes: int = DEFAULT_QUEUE_BYTES,
    ) -> None:
        self.key = key
        self.clock = clock
        self.stale_after_s = stale_after_s
        self.errors = CountedLog(log, "dropped Zenoh frame ({kind}, #{n}): {detail}")
        self.maxlen = maxlen
        self.max_bytes = max_bytes
        self._queue: deque[tuple[float, bytes]] = deque()
        self._queued_bytes = 0
        self._lock = threading.Lock()
        self._last: float | None = None
        self.received = 0
        self._overflow = 0
        self._sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        data = sample.payload.to_bytes()
        with self._lock:
            if len(data) > self.max_bytes:
                self._overflow += 1  # larger than the whole queue: never held
                return
            self._queue.append((self.clock.now(), data))
            self._queued_bytes += len(data)
            # Push out the oldest frames (read() is too slow) until both bounds hold again.
            while len(self._queue) > self.maxlen or self._queued_bytes > self.max_bytes:
                _, old = self._queue.popleft()
                self._queued_bytes -= len(old)
                self._overflow += 1

    def read(self) -> list[Frame]:
        with self._lock:
            payloads = list(self._queue)
            self._queue.clear()
            self._queued_bytes = 0
            overflow, self._overflow = self._overflow, 0
        if overflow:
            self.errors.add(
                "queue_overflow", f"{self.key}: {overflow} frames dropped before read()", overflow
            )
        frames: list[Frame] = []
        for arrived, p in payloads:
            try:
                frames.append(dataclasses.replace(decode_frame(p), timestamp=arrived))
            except FrameFormatError as exc:
                self.errors.add("bad_payload", f"{self.key}: {exc}")
        if frames:
            self.received += len(frames)
            self._last = self.clock.now()
        return frames

    def status(self) -> DriverStatus:
        stale = self._last is None or self.clock.now() - self._last > self.stale_after_s
        return DriverStatus(self._last, stale, self.errors.as_dict())

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._sub.undeclare()  # type: ignore[no-untyped-call]


class ZenohFramePublisher:
    """Publishes frames on keys of one vehicle."""

    def __init__(self, session: zenoh.Session, vehicle: str, prefix: str = "seo") -> None:
        self.session = session
        self.vehicle = vehicle
        self.prefix = prefix
        self._pubs: dict[str, Any] = {}
        self.published = 0

    def publish(self, name: str, frame: Frame) -> None:
        key = (
            truth_key(self.vehicle, self.prefix)
            if name == "truth"
            else sensor_key(self.vehicle, name, self.prefix)
        )
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = self.session.declare_publisher(key)
        pub.put(encode_frame(frame))
        self.published += 1

    def close(self) -> None:
        for pub in self._pubs.values():
            pub.undeclare()
        self._pubs.clear()


class _SharedSession:
    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.users = 0

    def release(self) -> None:
        self.users -= 1
        if self.users <= 0:
            self.session.close()  # type: ignore[no-untyped-call]


class _OwnedSource(ZenohFrameSource):
    owner: _SharedSession | None = None

    def close(self) -> None:
        super().close()
        if self.owner is not None:
            self.owner.release()
            self.owner = None


@dataclass(frozen=True)
class ZenohFrameOptions:
    """Options of the ``zenoh_*`` frame drivers."""

    zenoh_config: str | None = field(default=None, metadata=meta(doc="the session's JSON5 file; default: PEER_CONFIG"))
    connect: str | list[str] | None = field(default=None, metadata=meta(doc="endpoint(s) overriding the file's"))
    key: str | None = field(default=None, metadata=meta(doc="default: from the vehicle and the key prefix"))
    stale_after_ms: float | None = field(default=None, metadata=meta(doc="default: max(runtime's, 200)"))
    max_queue_bytes: int = field(default=DEFAULT_QUEUE_BYTES, metadata=meta(check=positive))


def _create(stream: str, context: DriverContext, options: ZenohFrameOptions) -> ZenohFrameSource:
    path = Path(options.zenoh_config) if options.zenoh_config is not None else PEER_CONFIG
    connect = options.connect
    connect_list = [connect] if isinstance(connect, str) else connect
    shared_key = f"zenoh_frames:{path}:{connect_list}"
    owner = context.shared.get(shared_key)
    if not isinstance(owner, _SharedSession):
        try:
            security = node_security(context.config, "vehicle", context.config.vehicle)
            owner = _SharedSession(open_session(path, connect=connect_list, security=security))
        except (ConfigError, ZenohConfigError) as exc:
            raise DriverError(f"zenoh_{stream}: {exc}") from None
        context.shared[shared_key] = owner
    prefix = context.config.offload.key_prefix
    vehicle = context.config.vehicle
    key = options.key or (
        truth_key(vehicle, prefix) if stream == "truth" else sensor_key(vehicle, stream, prefix)
    )
    default_stale = max(context.config.runtime.stale_after_ms, 200.0)
    stale_ms = options.stale_after_ms if options.stale_after_ms is not None else default_stale
    source = _OwnedSource(owner.session, key, context.clock, stale_ms / 1000.0, max_bytes=options.max_queue_bytes)
    owner.users += 1
    source.owner = owner
    return source


def _spec(stream: str) -> DriverSpec[ZenohFrameOptions]:
    def create(context: DriverContext, options: ZenohFrameOptions) -> ZenohFrameSource:
        return _create(stream, context, options)

    return DriverSpec(DriverKind.ZENOH, ZenohFrameOptions, create)


CAMERA = _spec("camera")
LIDAR = _spec("lidar")
TRUTH = _spec("truth")
