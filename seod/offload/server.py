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

Identity (defence in depth behind the roster's access control, seod.roster): where Zenoh exposes who
sent a query — the querier's session id in its source info, matched to a directly connected link's
certificate CN — a request on another vehicle's key is refused "identity_mismatch" before any work,
and one whose sender cannot be matched while every link is direct (no router) is refused
"no_identity". Behind a router the router's access control is the check. Either way the ACL lets a
reply go to vehicle V only on V's own keys, so the refusal itself reaches nobody else.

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
from typing import Any, Literal

import zenoh

from seod.inference import InferenceError, OnnxRunner
from seod.offload import codec
from seod.offload.channel import MovingAverage
from seod.offload.codec import CodecError, Header
from seod.offload.edf import EdfLimits, EdfQueue, Job
from seod.offload.session import direct_callback

log = logging.getLogger("seod.offload.server")

FaultMode = Literal["none", "garbage", "error", "wrong-window"]


@dataclass(frozen=True)
class FaultInjection:
    """Test-only faults; the defaults inject nothing."""

    delay_ms: float = 0.0
    mode: FaultMode = "none"

    @property
    def active(self) -> bool:
        return self.delay_ms > 0 or self.mode != "none"


@dataclass(frozen=True)
class ServerLimits:
    max_bytes: int = codec.DEFAULT_MAX_BYTES  # largest payload accepted
    queue_size: int = 64  # queued requests, all vehicles and models; beyond it, "overloaded"
    vehicle_quota: int = 8  # queued requests per vehicle; beyond it, "quota"
    default_budget_ms: float = 1000.0  # a request without a budget (an older client)
    reply_margin_ms: float = 1.0  # a reply must leave this long before the request's deadline


class _RateLimitedLog:
    """Log the first few occurrences of each code, then every 1000th (a fuzzer must not flood the log)."""

    def __init__(self, first: int = 5, every: int = 1000) -> None:
        self.first = first
        self.every = every
        self.seen: Counter[str] = Counter()

    def warn(self, code: str, message: str, *, exc_info: bool = False) -> None:
        self.seen[code] += 1
        n = self.seen[code]
        if n <= self.first or n % self.every == 0:
            log.warning("%s (%s #%d)", message, code, n, exc_info=exc_info and n == 1)


def health_key(prefix: str, edge_id: str) -> str:
    return f"{prefix}/edge/{edge_id}/health"


def offload_key(prefix: str, vehicle: str, model: str, edge: str | None = None) -> str:
    """The request key; with `edge`, addressed to that edge only (a fleet)."""
    key = f"{prefix}/{vehicle}/offload/{model}"
    return key if edge is None else f"{key}/{edge}"


def _parameter(query: Any, name: str) -> str | None:
    """A selector parameter of `query` (`key?name=value`), None if absent or unreadable."""
    try:
        value = query.parameters.get(name)
    except Exception:  # a zenoh version without parameters: no per-vehicle figure
        return None
    return str(value)[:128] if value else None


def alive_key(prefix: str, edge_id: str) -> str:
    """The edge's liveliness token."""
    return f"{prefix}/edge/{edge_id}/alive"


def edge_of_alive_key(prefix: str, key: str) -> str | None:
    """The edge id in a liveliness key `<prefix>/edge/<id>/alive`, None for anything else."""
    parts = key.split("/")
    head = prefix.strip("/").split("/")
    if len(parts) != len(head) + 3 or parts[: len(head)] != head:
        return None
    if parts[len(head)] != "edge" or parts[-1] != "alive" or not parts[-2]:
        return None
    return parts[-2]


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
        limits: ServerLimits = ServerLimits(),
        faults: FaultInjection = FaultInjection(),
        service_ms: float = 0.0,
        clock: Any = time.monotonic,
        check_identity: bool = True,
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
        self.workers = workers
        self.limits = limits
        self.faults = faults
        self.check_identity = check_identity
        self.service_s = service_ms / 1000.0
        self._clock = clock
        self._queue: EdfQueue[_Work] = EdfQueue(
            workers,
            EdfLimits(
                capacity=limits.queue_size,
                vehicle_quota=limits.vehicle_quota,
                reply_margin_s=limits.reply_margin_ms / 1000.0,
            ),
        )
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
        self._log = _RateLimitedLog()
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
            for key in (f"{self.prefix}/*/offload/{name}", f"{self.prefix}/*/offload/{name}/{self.edge_id}"):
                handler = direct_callback(self._enqueuer(name))
                self._declared.append(self.session.declare_queryable(key, handler))
            log.info(
                "serving %s on %s (%s)", name, f"{self.prefix}/*/offload/{name}[/{self.edge_id}]", runner
            )
        self._declared.append(
            self.session.declare_queryable(health_key(self.prefix, self.edge_id), self._health)
        )
        # Last: vehicles learn of this edge only once it serves.
        self._token = self.session.liveliness().declare_token(alive_key(self.prefix, self.edge_id))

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
        return [f"{self.prefix}/*/offload/{m}" for m in self.models]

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
            budget_s = (
                header.budget_ms if header.budget_ms is not None else self.limits.default_budget_ms
            ) / 1000.0
            with self._ready:
                job = Job(
                    header.vehicle,
                    name,
                    received,
                    received + budget_s - self._queue.limits.reply_margin_s,
                    self._service_estimate[name].value,
                    _Work(query, header),
                )
                admission = self._queue.offer(job, received)
                if admission.admitted:
                    self._ready.notify()
            for old in admission.displaced:  # a vehicle served less took their place: they fall back now
                self._reply_error(
                    old.item.query, old.model, old.item.header, "would_miss",
                    "displaced by a vehicle served less (fair share)",
                    backlog_ms=admission.backlog_s * 1000.0, service_ms=old.service_s * 1000.0,
                )  # fmt: skip
            if admission.admitted:
                return
            verdict = admission.verdict
            backlog_ms = admission.backlog_s * 1000.0
            if verdict == "would_miss":
                detail = (
                    f"the queue needs {1000 * (admission.start_s + job.service_s):.1f} ms, "
                    f"the budget is {1000 * budget_s:.1f} ms"
                )
            elif verdict == "quota":
                detail = f"vehicle {header.vehicle} already has {self.limits.vehicle_quota} requests queued"
            else:
                detail = f"more than {self.limits.queue_size} queued"
            code = "overloaded" if verdict == "quota" else verdict
            self._reply_error(
                query, name, header, code, detail, backlog_ms=backlog_ms, service_ms=job.service_s * 1000.0
            )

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
        self._check_identity(query, vehicle)
        if header.model != model or header.model != name:
            raise CodecError("wrong_model", f"header names model {header.model!r}, the key {model!r}")
        if header.vehicle != vehicle:
            raise CodecError("wrong_vehicle", f"header names vehicle {header.vehicle!r}, the key {vehicle!r}")
        return header

    def _health(self, query: Any) -> None:
        try:
            # `?vehicle=ID`: the load figure as that vehicle sees it (its fair share counts; a hint only)
            vehicle = _parameter(query, "vehicle")
            query.reply(
                query.key_expr,
                json.dumps(self.counters(vehicle)).encode(),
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
                    job, expired = self._queue.take(self._clock())
                    if job is not None or expired:
                        break
                    self._ready.wait(0.5)
            for old in expired:  # its deadline passed while queued: no edge time for a useless reply
                self._reply_error(
                    old.item.query,
                    old.model,
                    old.item.header,
                    "expired",
                    "its deadline passed while it was queued",
                )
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

    def _check_identity(self, query: Any, vehicle: str) -> None:
        """Refuse a query whose authenticated sender is not the key's vehicle (see the module doc)."""
        if not self.check_identity:
            return
        try:
            info = self.session.info
            links = {str(link.zid): link.auth_identifier for link in info.links()}
            routed = any(str(t.whatami).lower().endswith("router") for t in info.transports())
            source = query.source_info
            sender = str(source.source_id.zid) if source is not None else None
        except (AttributeError, zenoh.ZError):  # an older Zenoh: nothing exposed, the ACL decides
            return
        if sender is not None and sender in links and links[sender] is not None:
            if links[sender] != vehicle:
                raise CodecError(
                    "identity_mismatch",
                    f"sender authenticated as {links[sender]!r} asked on vehicle {vehicle!r}'s key",
                )
        elif not routed:
            raise CodecError("no_identity", "the sender is not an authenticated, directly connected vehicle")

    def _key_parts(self, key: str) -> tuple[str, str]:
        rest = key[len(self.prefix) + 1 :].split("/")
        if len(rest) == 4 and rest[3] == self.edge_id:
            rest = rest[:3]
        if len(rest) != 3 or rest[1] != "offload":
            raise CodecError("bad_key", f"unexpected key {key}")
        return rest[0], rest[2]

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
        mode = self.faults.mode
        try:
            if mode == "error":
                self._send_error(query, header.tag, "injected", "fault injection: error replies")
                self._count("injected_error", name)
                return
            if mode == "garbage":
                junk = os.urandom(64)
                query.reply(query.key_expr, junk, attachment=os.urandom(16), encoding=codec.ZENOH_ENCODING)
                self._count("injected_garbage", name)
                return
            window = header.window + 1 if mode == "wrong-window" else header.window
            message = codec.encode(
                "reply",
                outputs,
                vehicle=header.vehicle,
                model=header.model,
                window=window,
                seq=header.seq,
                encoding=header.encoding,
                server_ms=round(server_ms, 3),
                queue_ms=round(queue_ms, 3),
                backlog_ms=round(backlog_ms, 3),
            )
            query.reply(
                query.key_expr, message.payload, attachment=message.attachment, encoding=codec.ZENOH_ENCODING
            )
            self._count("ok", name, server_ms=server_ms)
        except Exception:
            log.debug("reply to %s failed (the vehicle left?)", name, exc_info=True)
            self._count("reply_failed", name)
        finally:
            query.drop()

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
            if not logged and code not in ("would_miss", "expired"):  # the edge being full is load, not a fault
                self._log.warn(code, f"{name}: rejected request: {detail}")
            self._send_error(query, header.tag if header else None, code, detail, backlog_ms, service_ms)
            with self._lock:
                self._errors[code] += 1
                self._per_model[name]["errors"] += 1
        except Exception:
            log.debug("error reply to %s failed", name, exc_info=True)
            self._count("reply_failed", name)
        finally:
            query.drop()

    @staticmethod
    def _send_error(
        query: Any,
        tag: tuple[str, str, int, int] | None,
        code: str,
        detail: str,
        backlog_ms: float | None = None,
        service_ms: float | None = None,
    ) -> None:
        body: dict[str, Any] = {"error": code, "detail": detail}
        if backlog_ms is not None:  # a refusal for lack of room says how much room there is
            body["backlog_ms"] = round(backlog_ms, 3)
        if service_ms is not None:
            body["service_ms"] = round(service_ms, 3)
        if tag is not None:
            body.update(vehicle=tag[0], model=tag[1], window=tag[2], seq=tag[3])
        query.reply_err(json.dumps(body).encode(), encoding=zenoh.Encoding.APPLICATION_JSON)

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
