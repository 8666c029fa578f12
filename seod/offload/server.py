"""seo-edge: serves ONNX models to vehicles over Zenoh (SEO.md §7).

Keys: per served model `<prefix>/*/offload/<model>` (any vehicle; the single-edge setup) and
`<prefix>/*/offload/<model>/<id>` (a request addressed to this edge in a fleet); a health queryable on
`<prefix>/edge/<id>/health` answering JSON counters and the load figure; and a liveliness token
`<prefix>/edge/<id>/alive`, which vanishes when this process does, so vehicles drop the edge at once.

Deadline-aware (SEO.md §7, "many vehicles"): Zenoh delivers queries on its own threads; the callback
parses the header and offers the request to one earliest-deadline-first queue shared by every vehicle
and model (seod.offload.edf): the request's `budget_ms` (the time left to the vehicle's fallback tick)
sets its deadline; a request the queue cannot serve in time is answered `would_miss` at once (with the
edge's backlog), a full queue `overloaded`, a vehicle over its per-vehicle quota `quota`. `workers`
threads (the edge's servers) take jobs in EDF order with per-vehicle fairness, validate, run and
reply; a job whose deadline passed while queued is answered `expired` without running. Every query is
closed on every path (an unclosed query makes the vehicle wait its full timeout).

A request is checked before any work: payload size, header (version, kind, encoding), vehicle and
model against the key, tensor names/dtypes/shapes against the model's inputs, exact payload length
(zlib inflated under a cap). A bad one gets an error reply, JSON {"error": code, "detail": …, tag}.

`service_ms` (emulation, e.g. the platform's T_N) makes each service last at least that long, so an
edge on this machine has the capacity of the accelerator it stands for.

Identity: seod.offload.edge_identity; admission: seod.offload.admission (the virtual fleet's edges' too).

Fault injection (tests only; off unless asked for): `delay_ms` holds each reply back, `mode` replies
garbage, error replies, or valid outputs tagged with the wrong window.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import zenoh

from seod import keyspace
from seod.inference import InferenceError, OnnxRunner
from seod.keyspace import KeySpace
from seod.offload import codec
from seod.offload.admission import EdgeAdmission, Refusal, ServerLimits
from seod.offload.channel import MovingAverage
from seod.offload.codec import CodecError, Header
from seod.offload.edf import Job
from seod.offload.edge_identity import asking_vehicle, check_identity, sender_of
from seod.offload.edge_replies import FaultInjection, FaultMode, send_error, send_outputs
from seod.offload.ratelog import RateLimitedLog
from seod.offload.session import direct_callback
from seod.roster import Roster

__all__ = ["EdgeServer", "FaultInjection", "FaultMode", "ServerLimits", "health_key", "offload_key"]

log = logging.getLogger("seod.offload.server")

# The key builders, from the one key space (kept here for the code that imports them from the edge).
_DEFAULT_LIMITS, _NO_FAULTS = ServerLimits(), FaultInjection()
health_key, offload_key = keyspace.health_key, keyspace.offload_key


@dataclass
class _Work:
    """A queued request: the open query and its parsed header."""

    query: Any
    header: Header


class EdgeServer:
    """Serve `models` (name → runner) on an open Zenoh `session` until `stop()`."""

    def __init__(
        self,
        session: Any,
        models: Mapping[str, OnnxRunner],
        *,
        edge_id: str = "edge0",
        key_prefix: str = "seo",
        workers: int = 1,
        limits: ServerLimits = _DEFAULT_LIMITS,
        faults: FaultInjection = _NO_FAULTS,
        service_ms: float = 0.0,
        clock: Any = time.monotonic,
        check_identity: bool = True,
        roster: Roster | None = None,
    ) -> None:
        if not models:
            raise ValueError("seo-edge needs at least one model to serve")
        if workers < 1:
            raise ValueError("workers must be >= 1")
        if not (math.isfinite(service_ms) and service_ms >= 0):
            raise ValueError("service_ms must be a finite number >= 0")
        self.session = session
        self.models = dict(models)
        self.edge_id = edge_id
        self.prefix = key_prefix.strip("/")
        self.key_space = KeySpace(self.prefix)
        self.workers = workers
        self.limits = limits
        self.faults = faults
        self.check_identity = check_identity
        # Issue 23: state and quota only for the roster's vehicles; "routed" only over a router's certificate.
        self.vehicles: frozenset[str] | None = frozenset(roster.vehicles) if roster is not None else None
        self.routers: frozenset[str] = frozenset(roster.routers) if roster is not None else frozenset()
        self.service_s = service_ms / 1000.0
        self._clock = clock
        self._admission: EdgeAdmission[_Work] = EdgeAdmission(workers, limits)
        self._queue = self._admission.queue
        self._service_estimate = {m: MovingAverage(16, max(self.service_s, 0.002)) for m in self.models}
        self._threads: list[threading.Thread] = []
        self._declared: list[Any] = []
        self._token: Any = None
        self._lock = threading.Lock()
        self._ready = threading.Condition(self._lock)  # workers wait on it for a job
        self._counts: Counter[str] = Counter()
        self._errors: Counter[str] = Counter()
        self._per_model: dict[str, Counter[str]] = {m: Counter() for m in self.models}
        self._server_ms_total: dict[str, float] = dict.fromkeys(self.models, 0.0)
        self._log = RateLimitedLog(log)
        self._started_at = clock()
        self._running = False
        if faults.active:
            log.warning("fault injection is ON (%s): for tests only", faults)

    # --- lifecycle -----------------------------------------------------------------------------------

    def start(self) -> None:
        self._running = True
        for i in range(self.workers):
            t = threading.Thread(target=self._work, name=f"edge-worker-{i}", daemon=True)
            t.start()
            self._threads.append(t)
        for name, runner in self.models.items():
            # The callback parses a small header and queues (microseconds): Zenoh's thread runs it.
            for key in self.key_space.served(name, self.edge_id):
                handler = direct_callback(self._enqueuer(name))
                self._declared.append(self.session.declare_queryable(key, handler))
            log.info(
                "serving %s on %s (%s)", name, " and ".join(self.key_space.served(name, self.edge_id)), runner
            )
        self._declared.append(
            self.session.declare_queryable(self.key_space.health(self.edge_id), self._health)
        )
        # Last: vehicles learn of this edge only once it serves.
        self._token = self.session.liveliness().declare_token(self.key_space.alive(self.edge_id))

    def stop(self) -> None:
        """Withdraw the token and the queryables; requests in service finish, queued ones get
        "shutting_down"."""
        if not self._running:
            return
        if self._token is not None:  # first: vehicles stop choosing this edge
            self._token.undeclare()
            self._token = None
        with self._ready:
            self._running = False
            self._ready.notify_all()
        for q in self._declared:
            q.undeclare()
        self._declared.clear()
        for t in self._threads:
            t.join(timeout=5.0)
        self._threads.clear()
        # Whatever is still queued: answer it, never leave a query open.
        with self._lock:
            left = self._queue.drain()
        for job in left:
            self._reply_error(
                job.item.query, job.model, job.item.header, "shutting_down", "the server is stopping"
            )

    def healthy(self) -> bool:
        """Serving, with every worker thread alive."""
        return self._running and bool(self._threads) and all(t.is_alive() for t in self._threads)

    @property
    def keys(self) -> list[str]:
        return [self.key_space.served(m, self.edge_id)[0] for m in self.models]

    # --- Zenoh callbacks (Zenoh's threads: parse the header, queue or refuse, return) -----------------

    def _enqueuer(self, name: str) -> Any:
        def on_query(query: Any) -> None:
            received = self._clock()
            self._count("received", name)
            if not self._running:
                self._reply_error(query, name, None, "shutting_down", "the server is stopping")
                return
            try:
                header = self._admission_header(name, query)
            except CodecError as exc:
                self._reply_error(query, name, None, exc.code, exc.detail)
                return
            except Exception as exc:  # never let a request take Zenoh's thread down
                # Rate-limited, with the traceback of the first one only: a fuzzer must not flood the log.
                detail = f"{type(exc).__name__}: {str(exc)[:200]}"
                self._log.warn("internal", f"{name}: internal error while queueing: {detail}", exc_info=True)
                self._reply_error(query, name, None, "internal", detail, logged=True)
                return
            with self._ready:
                admitted, refusals = self._admission.offer(
                    header.vehicle, name, received, header.budget_ms, self._service_estimate[name].value,
                    _Work(query, header),
                )  # fmt: skip
                if admitted:
                    self._ready.notify()
            for refusal in refusals:  # its own, or of those a vehicle served less displaced (fair share)
                self._refuse(refusal)

        return on_query

    def _admission_header(self, name: str, query: Any) -> Header:
        """What admission needs, checked cheaply on Zenoh's thread: size, header, key."""
        zbytes = query.payload
        if zbytes is None:
            raise CodecError("no_payload", "the request carries no payload")
        if len(zbytes) > self.limits.max_bytes:  # before copying it out of Zenoh's buffers
            raise CodecError("too_large", f"payload of {len(zbytes)} bytes exceeds {self.limits.max_bytes}")
        attachment = query.attachment.to_bytes() if query.attachment is not None else None
        header = codec.parse_header(attachment, max_bytes=self.limits.max_bytes)
        if header.kind != "request":
            raise CodecError("bad_header", "expected a request")
        vehicle, model = self._key_parts(str(query.key_expr))
        if self.check_identity:
            check_identity(self.session, query, vehicle, self.vehicles, self.routers)
        if header.model != model or header.model != name:
            raise CodecError("wrong_model", f"header names model {header.model!r}, the key {model!r}")
        if header.vehicle != vehicle:
            raise CodecError("wrong_vehicle", f"header names vehicle {header.vehicle!r}, the key {vehicle!r}")
        return header

    def _health(self, query: Any) -> None:
        try:
            query.reply(
                query.key_expr,
                json.dumps(self.health_for(*self._health_asker(query))).encode(),
                encoding=zenoh.Encoding.APPLICATION_JSON,
            )
        except Exception:  # the asker went away: nothing to answer
            log.debug("health reply failed", exc_info=True)
        finally:
            query.drop()

    # --- workers ------------------------------------------------------------------------------------------

    def _work(self) -> None:
        while True:
            with self._ready:
                while True:
                    if not self._running:
                        return
                    job, expired = self._admission.take(self._clock())
                    if job is not None or expired:
                        break
                    self._ready.wait(0.5)
            for refusal in expired:  # its deadline passed while queued: no edge time for a useless reply
                self._refuse(refusal)
            if job is None:
                continue
            try:
                self._serve(job)
            except Exception as exc:  # never die on a request: answer it and keep serving
                detail = f"{type(exc).__name__}: {str(exc)[:200]}"  # rate-limited, one traceback
                self._log.warn("internal", f"{job.model}: internal error: {detail}", exc_info=True)
                self._reply_error(job.item.query, job.model, job.item.header, "internal", detail, logged=True)
            finally:
                with self._ready:
                    self._queue.done(job, self._clock())
                    self._ready.notify()

    def _serve(self, job: Job[_Work]) -> None:
        name, query, header = job.model, job.item.query, job.item.header
        runner = self.models[name]
        started = job.started if job.started is not None else self._clock()
        try:
            feeds = self._validate(runner, query, header)
            try:
                outputs = runner.run(feeds)
            except InferenceError as exc:
                raise CodecError("inference_failed", str(exc)) from None
            if self.service_s > 0:  # emulate the accelerator: a service lasts at least T_N
                rest = started + self.service_s - self._clock()
                if rest > 0:
                    time.sleep(rest)
            service_s = self._clock() - started
            with self._lock:
                self._service_estimate[name].add(service_s)
            if self.faults.delay_ms > 0:
                time.sleep(self.faults.delay_ms / 1000.0)
            now = self._clock()
            server_ms = (now - job.received) * 1000.0
            queue_ms = (started - job.received) * 1000.0
            with self._lock:
                backlog_ms = self._queue.backlog_s(now, header.vehicle) * 1000.0
            self._reply_ok(query, name, header, outputs, server_ms, queue_ms, backlog_ms)
        except CodecError as exc:
            self._reply_error(query, name, header, exc.code, exc.detail)

    def _validate(self, runner: OnnxRunner, query: Any, header: Header) -> dict[str, Any]:
        codec.check_tensors(header.tensors, {s.name: s for s in runner.inputs})
        payload = query.payload.to_bytes()
        return codec.decode_payload(header, payload, max_bytes=self.limits.max_bytes)

    def _key_parts(self, key: str) -> tuple[str, str]:
        parsed = self.key_space.parse_offload(key, edge=self.edge_id)
        if parsed is None:
            raise CodecError("bad_key", f"unexpected key {key}")
        return parsed.vehicle, parsed.model

    # --- replies (each closes its query) ------------------------------------------------------------------

    def _reply_ok(
        self,
        query: Any,
        name: str,
        header: Header,
        outputs: Mapping[str, Any],
        server_ms: float,
        queue_ms: float = 0.0,
        backlog_ms: float = 0.0,
    ) -> None:
        try:
            sent = send_outputs(
                query, header, outputs, mode=self.faults.mode, server_ms=server_ms, queue_ms=queue_ms,
                backlog_ms=backlog_ms,
            )  # fmt: skip
            self._count(sent, name, server_ms=server_ms if sent == "ok" else None)
        except Exception:
            log.debug("reply to %s failed (the vehicle left?)", name, exc_info=True)
            self._count("reply_failed", name)
        finally:
            query.drop()

    def _refuse(self, refusal: Refusal[_Work]) -> None:
        work = refusal.item
        self._reply_error(
            work.query, refusal.model, work.header, refusal.code, refusal.detail,
            backlog_ms=refusal.backlog_s * 1000.0, service_ms=refusal.service_s * 1000.0,
        )  # fmt: skip

    def _reply_error(
        self,
        query: Any,
        name: str,
        header: Header | None,
        code: str,
        detail: str,
        *,
        backlog_ms: float | None = None,
        service_ms: float | None = None,
        logged: bool = False,
    ) -> None:
        try:
            if not logged and code not in (
                "would_miss",
                "expired",
            ):  # the edge being full is load, not a fault
                self._log.warn(code, f"{name}: rejected request: {detail}")
            send_error(query, header.tag if header else None, code, detail, backlog_ms, service_ms)
            with self._lock:
                self._errors[code] += 1
                self._per_model[name]["errors"] += 1
        except Exception:
            log.debug("error reply to %s failed", name, exc_info=True)
            self._count("reply_failed", name)
        finally:
            query.drop()

    # --- counters -------------------------------------------------------------------------------------

    def _count(self, what: str, name: str, server_ms: float | None = None) -> None:
        with self._lock:
            self._counts[what] += 1
            self._per_model[name][what] += 1
            if server_ms is not None:
                self._server_ms_total[name] += server_ms

    def load(self, vehicle: str | None = None) -> dict[str, Any]:
        """The load figure vehicles choose by: the wait a new request (of `vehicle`) sees now, and
        what makes it."""
        with self._lock:
            now = self._clock()
            uptime = max(1e-9, now - self._started_at)
            return {
                "backlog_ms": round(self._queue.backlog_s(now, vehicle) * 1000.0, 3),
                "queued": len(self._queue),
                "busy": self._queue.busy,
                "workers": self.workers,
                "utilisation": min(1.0, self._queue.stats.busy_s / (uptime * self.workers)),
                "service_ms": {m: round(a.value * 1000.0, 3) for m, a in self._service_estimate.items()},
            }

    def _health_asker(self, query: Any) -> tuple[str | None, str | None]:
        """(the roster vehicle whose certificate asks, on a direct link, or None; the vehicle whose view
        of the load is asked for: that one, else the `?vehicle=ID` hint if it is a roster name)."""
        try:
            cn, _ = sender_of(self.session, query, self.routers)
        except (AttributeError, zenoh.ZError):
            cn = None
        known = self.vehicles

        def roster_name(name: str | None) -> str | None:
            return name if name is not None and (known is None or name in known) else None

        authenticated = roster_name(cn)
        return authenticated, authenticated or roster_name(asking_vehicle(query))

    def health_for(self, asker: str | None, view: str | None = None) -> dict[str, Any]:
        """The health reply (issue 23): the load as `view` sees it, the count of `asker`'s own requests
        served (an authenticated vehicle only), no other vehicle's name or count and no PID;
        `counters()` keeps everything for the edge itself."""
        figures = self.counters(view)
        del figures["pid"]
        served = figures.pop("served_by_vehicle")
        figures["served_to_you"] = served.get(asker, 0) if asker is not None else None
        return figures

    def counters(self, vehicle: str | None = None) -> dict[str, Any]:
        load = self.load(vehicle)
        with self._lock:
            models = {
                name: dict(c) | {"mean_server_ms": self._server_ms_total[name] / c["ok"] if c["ok"] else None}
                for name, c in self._per_model.items()
            }
            q = self._queue.stats
            return {
                "edge": self.edge_id,
                "pid": os.getpid(),
                "uptime_s": self._clock() - self._started_at,
                "received": self._counts["received"],
                "ok": self._counts["ok"],
                "served": q.served,
                "would_miss": q.would_miss,
                "expired": q.expired,
                "overloaded": q.overloaded + q.quota,
                "served_by_vehicle": dict(q.served_by_vehicle),
                "errors": sum(self._errors.values()),
                "errors_by_code": dict(self._errors),
                "reply_failed": self._counts["reply_failed"],
                "load": load,
                "models": models,
                "faults": {"delay_ms": self.faults.delay_ms, "mode": self.faults.mode},
            }
