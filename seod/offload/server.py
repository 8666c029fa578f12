"""seo-edge: serves ONNX models to vehicles over Zenoh (SEO.md §7).

One queryable per served model on `<prefix>/*/offload/<model>` (any vehicle), plus a health queryable
on `<prefix>/edge/<id>/health` that answers JSON counters. Zenoh delivers queries on its own threads;
the callback only queues them (answering "overloaded" when a model's queue is full), and a pool of
worker threads per model validates, runs and replies, so a slow model never stalls Zenoh or the other
models. Every query is closed on every path (an unclosed query makes the vehicle wait its full timeout).

A request is checked before any work: payload size, header (version, kind, encoding), vehicle and
model against the key, tensor names/dtypes/shapes against the model's inputs, exact payload length
(zlib inflated under a cap). A bad one gets an error reply, JSON {"error": code, "detail": …, tag}.
A request that waited in the queue longer than its budget gets "expired" without running the model.

Fault injection (tests only; off unless asked for): `delay_ms` holds each reply back, `mode` replies
garbage, error replies, or valid outputs tagged with the wrong window.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import threading
import time
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import zenoh

from seod.inference import InferenceError, OnnxRunner
from seod.offload import codec
from seod.offload.codec import CodecError, Header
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
    queue_size: int = 64  # per model; beyond it, "overloaded"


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


def offload_key(prefix: str, vehicle: str, model: str) -> str:
    return f"{prefix}/{vehicle}/offload/{model}"


_STOP = object()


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
    ) -> None:
        if not models:
            raise ValueError("seo-edge needs at least one model to serve")
        if workers < 1:
            raise ValueError("workers must be >= 1")
        self.session = session
        self.models = dict(models)
        self.edge_id = edge_id
        self.prefix = key_prefix.strip("/")
        self.workers = workers
        self.limits = limits
        self.faults = faults
        self._queues: dict[str, queue.Queue[Any]] = {m: queue.Queue(limits.queue_size) for m in self.models}
        self._threads: list[threading.Thread] = []
        self._declared: list[Any] = []
        self._lock = threading.Lock()
        self._counts: Counter[str] = Counter()
        self._errors: Counter[str] = Counter()
        self._per_model: dict[str, Counter[str]] = {m: Counter() for m in self.models}
        self._server_ms_total: dict[str, float] = dict.fromkeys(self.models, 0.0)
        self._log = _RateLimitedLog()
        self._started_at = time.monotonic()
        self._running = False
        if faults.active:
            log.warning("fault injection is ON (%s): for tests only", faults)

    # --- lifecycle -----------------------------------------------------------------------------------

    def start(self) -> None:
        self._running = True
        for name, runner in self.models.items():
            for i in range(self.workers):
                t = threading.Thread(
                    target=self._work, args=(name, runner), name=f"edge-{name}-{i}", daemon=True
                )
                t.start()
                self._threads.append(t)
            key = f"{self.prefix}/*/offload/{name}"
            # The callback only queues (microseconds): let Zenoh's thread run it directly.
            handler = direct_callback(self._enqueuer(name))
            self._declared.append(self.session.declare_queryable(key, handler))
            log.info("serving %s on %s (%s)", name, key, runner)
        self._declared.append(
            self.session.declare_queryable(health_key(self.prefix, self.edge_id), self._health)
        )

    def stop(self) -> None:
        """Undeclare the queryables; requests in service finish, queued ones get "shutting_down"."""
        if not self._running:
            return
        self._running = False
        for q in self._declared:
            q.undeclare()
        self._declared.clear()
        for pending in self._queues.values():
            for _ in range(self.workers):
                pending.put(_STOP)
        for t in self._threads:
            t.join(timeout=5.0)
        self._threads.clear()
        # Whatever slipped in behind the stop marks: answer it, never leave a query open.
        for name, pending in self._queues.items():
            while True:
                try:
                    item = pending.get_nowait()
                except queue.Empty:
                    break
                if item is not _STOP:
                    self._reply_error(item[0], name, None, "shutting_down", "the server is stopping")

    def healthy(self) -> bool:
        """Serving, with every worker thread alive."""
        return self._running and bool(self._threads) and all(t.is_alive() for t in self._threads)

    @property
    def keys(self) -> list[str]:
        return [f"{self.prefix}/*/offload/{m}" for m in self.models]

    # --- Zenoh callbacks (Zenoh's threads: queue and return) -------------------------------------------

    def _enqueuer(self, name: str) -> Any:
        pending = self._queues[name]

        def on_query(query: Any) -> None:
            self._count("received", name)
            if not self._running:
                self._reply_error(query, name, None, "shutting_down", "the server is stopping")
                return
            try:
                pending.put_nowait((query, time.monotonic()))
            except queue.Full:
                self._reply_error(
                    query, name, None, "overloaded", f"more than {self.limits.queue_size} queued"
                )

        return on_query

    def _health(self, query: Any) -> None:
        try:
            query.reply(
                query.key_expr, json.dumps(self.counters()).encode(), encoding=zenoh.Encoding.APPLICATION_JSON
            )
        except Exception:  # the asker went away: nothing to answer
            log.debug("health reply failed", exc_info=True)
        finally:
            query.drop()

    # --- workers ------------------------------------------------------------------------------------------

    def _work(self, name: str, runner: OnnxRunner) -> None:
        pending = self._queues[name]
        while True:
            item = pending.get()
            if item is _STOP:
                return
            query, received = item
            if not self._running:  # stopping: refuse at once what is still queued (the vehicle falls back)
                self._reply_error(query, name, None, "shutting_down", "the server is stopping")
                continue
            try:
                self._serve(name, runner, query, received)
            except Exception as exc:  # never die on a request: answer it and keep serving
                # Rate-limited, with the traceback of the first one only: a fuzzer must not flood the log.
                detail = f"{type(exc).__name__}: {str(exc)[:200]}"
                self._log.warn("internal", f"{name}: internal error: {detail}", exc_info=True)
                self._reply_error(query, name, None, "internal", detail, logged=True)

    def _serve(self, name: str, runner: OnnxRunner, query: Any, received: float) -> None:
        header: Header | None = None
        try:
            header, feeds = self._validate(name, runner, query, received)
            try:
                outputs = runner.run(feeds)
            except InferenceError as exc:
                raise CodecError("inference_failed", str(exc)) from None
            if self.faults.delay_ms > 0:
                time.sleep(self.faults.delay_ms / 1000.0)
            server_ms = (time.monotonic() - received) * 1000.0
            self._reply_ok(query, name, header, outputs, server_ms)
        except CodecError as exc:
            self._reply_error(query, name, header, exc.code, exc.detail)

    def _validate(
        self, name: str, runner: OnnxRunner, query: Any, received: float
    ) -> tuple[Header, dict[str, Any]]:
        zbytes = query.payload
        if zbytes is None:
            raise CodecError("no_payload", "the request carries no payload")
        if len(zbytes) > self.limits.max_bytes:  # before copying it out of Zenoh's buffers
            raise CodecError("too_large", f"payload of {len(zbytes)} bytes exceeds {self.limits.max_bytes}")
        payload = zbytes.to_bytes()
        attachment = query.attachment.to_bytes() if query.attachment is not None else None
        header = codec.parse_header(attachment, max_bytes=self.limits.max_bytes)
        if header.kind != "request":
            raise CodecError("bad_header", "expected a request")
        vehicle, model = self._key_parts(str(query.key_expr))
        if header.model != model or header.model != name:
            raise CodecError("wrong_model", f"header names model {header.model!r}, the key {model!r}")
        if header.vehicle != vehicle:
            raise CodecError("wrong_vehicle", f"header names vehicle {header.vehicle!r}, the key {vehicle!r}")
        codec.check_tensors(header.tensors, {s.name: s for s in runner.inputs})
        if header.budget_ms is not None and (time.monotonic() - received) * 1000.0 > header.budget_ms:
            raise CodecError("expired", f"waited past the request's budget of {header.budget_ms:.1f} ms")
        return header, codec.decode_payload(header, payload, max_bytes=self.limits.max_bytes)

    def _key_parts(self, key: str) -> tuple[str, str]:
        rest = key[len(self.prefix) + 1 :].split("/")
        if len(rest) != 3 or rest[1] != "offload":
            raise CodecError("bad_key", f"unexpected key {key}")
        return rest[0], rest[2]

    # --- replies (each closes its query) ------------------------------------------------------------------

    def _reply_ok(
        self, query: Any, name: str, header: Header, outputs: Mapping[str, Any], server_ms: float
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
                server_ms=server_ms,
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
        self, query: Any, name: str, header: Header | None, code: str, detail: str, *, logged: bool = False
    ) -> None:
        try:
            if not logged:
                self._log.warn(code, f"{name}: rejected request: {detail}")
            self._send_error(query, header.tag if header else None, code, detail)
            with self._lock:
                self._errors[code] += 1
                self._per_model[name]["errors"] += 1
        except Exception:
            log.debug("error reply to %s failed", name, exc_info=True)
            self._count("reply_failed", name)
        finally:
            query.drop()

    @staticmethod
    def _send_error(query: Any, tag: tuple[str, str, int, int] | None, code: str, detail: str) -> None:
        body: dict[str, Any] = {"error": code, "detail": detail}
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

    def counters(self) -> dict[str, Any]:
        with self._lock:
            models = {
                name: dict(c)
                | {
                    "mean_server_ms": self._server_ms_total[name] / c["ok"] if c["ok"] else None,
                    "queued": self._queues[name].qsize(),
                }
                for name, c in self._per_model.items()
            }
            return {
                "edge": self.edge_id,
                "pid": os.getpid(),
                "uptime_s": time.monotonic() - self._started_at,
                "received": self._counts["received"],
                "ok": self._counts["ok"],
                "errors": sum(self._errors.values()),
                "errors_by_code": dict(self._errors),
                "reply_failed": self._counts["reply_failed"],
                "models": models,
                "faults": {"delay_ms": self.faults.delay_ms, "mode": self.faults.mode},
            }
