"""A picture of the Rerun viewer on a recording, taken headless: the viewer's web build served by the
`rerun` CLI on loopback, opened in Debian's Chromium, captured over the DevTools protocol.

    python -m seod_tools.viewer_screenshot out/run.rrd --out docs/viewer.png

Needs `chromium` (Debian: `apt-get install chromium`) and tornado (the `eval` extra) for the DevTools
websocket. Everything listens on 127.0.0.1; Chromium runs with background networking off and a
throw-away profile. The viewer renders with WebGL on SwiftShader (no GPU here): slow but faithful.
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import http.server
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import urllib.parse
import urllib.request
from pathlib import Path
from typing import Any

from seod_tools import cli

from seod.ports import free_port

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--remote-debugging-address=127.0.0.1",
]


def _wait_http(url: str, timeout_s: float) -> bytes:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2) as response:
                body: bytes = response.read()
                return body
        except OSError:
            if time.monotonic() > deadline:
                raise TimeoutError(f"{url} did not answer within {timeout_s:g} s") from None
            time.sleep(0.2)


def _stop_group(proc: subprocess.Popen[bytes]) -> None:
    """Stop a process started with start_new_session=True and everything it spawned (the `rerun`
    wrapper starts the viewer binary; Chromium its renderers)."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=10)
    with contextlib.suppress(ProcessLookupError):  # whatever of the group is left
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


def _serve_file(path: Path, port: int) -> http.server.ThreadingHTTPServer:
    """Serve one file on 127.0.0.1 with a CORS header (the viewer's page is on another port)."""
    body = path.read_bytes()

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            self.send_response(200)
            self.send_header("Content-Type", "application/octet-stream")
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Access-Control-Allow-Origin", "*")
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, format: str, *args: Any) -> None:
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", port), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


def _capture(ws_url: str, page_url: str, settle_s: float, width: int, height: int) -> bytes:
    from tornado.ioloop import IOLoop
    from tornado.websocket import websocket_connect

    async def run() -> bytes:
        conn = await websocket_connect(ws_url, max_message_size=256 * 1024 * 1024)
        next_id = 0

        async def call(method: str, **params: Any) -> dict[str, Any]:
            nonlocal next_id
            next_id += 1
            await conn.write_message(json.dumps({"id": next_id, "method": method, "params": params}))
            while True:
                message = await conn.read_message()
                if message is None:
                    raise ConnectionError("DevTools connection closed")
                reply = json.loads(message)
                if reply.get("id") == next_id:
                    if "error" in reply:
                        raise RuntimeError(f"{method}: {reply['error']}")
                    result: dict[str, Any] = reply.get("result", {})
                    return result

        await call(
            "Emulation.setDeviceMetricsOverride",
            width=width,
            height=height,
            deviceScaleFactor=1,
            mobile=False,
        )
        await call("Page.enable")
        await call("Page.navigate", url=page_url)
        # The viewer is a WebAssembly app: no load event says "drawn". Wait, then capture.
        deadline = time.monotonic() + settle_s
        while time.monotonic() < deadline:
            await call("Runtime.evaluate", expression="1")  # keeps the connection serviced
            time.sleep(0.5)
        shot = await call("Page.captureScreenshot", format="png")
        conn.close()
        return base64.b64decode(shot["data"])

    png: bytes = IOLoop.current().run_sync(run)
    return png


def parser() -> argparse.ArgumentParser:
    p = cli.parser("python -m seod_tools.viewer_screenshot", __doc__.split("\n\n")[0])
    p.add_argument("recording", type=cli.existing_file, help="the .rrd file to open")
    p.add_argument("--out", type=Path, required=True, help="PNG file to write")
    p.add_argument("--size", default="1600x1000", help="viewport WIDTHxHEIGHT in pixels (default: 1600x1000)")
    p.add_argument(
        "--settle-s",
        type=cli.positive_float,
        default=90.0,
        help="time the viewer gets to load and draw (on SwiftShader with other work on the machine, 40 s drew half the panels)",
    )
    p.add_argument("--chromium", default=shutil.which("chromium") or "chromium", help="browser binary")
    return p


def main(argv: list[str] | None = None) -> int:
    return cli.run(parser(), screenshot, argv)


def screenshot(args: argparse.Namespace) -> int:
    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise cli.UsageError(f"--size: expected WIDTHxHEIGHT, got {args.size!r}") from None
    if shutil.which(args.chromium) is None:
        raise cli.UsageError(f"{args.chromium}: not found (Debian: apt-get install chromium)")
    rerun = Path(sys.executable).with_name("rerun")
    web_port, file_port, devtools_port = free_port(), free_port(), free_port()
    with tempfile.TemporaryDirectory(prefix="seod-shot-") as tmp:
        env = {**os.environ, "XDG_CONFIG_HOME": tmp, "XDG_DATA_HOME": tmp}
        subprocess.run([str(rerun), "analytics", "disable"], env=env, capture_output=True, check=False)
        # The recording goes to the viewer as one file over HTTP, its chunks compacted first (~700 → ~60):
        # the viewer ingests it in seconds instead of streaming it slower than real time.
        optimized = Path(tmp) / "recording.rrd"
        subprocess.run(
            [str(rerun), "rrd", "optimize", str(args.recording), "-o", str(optimized)],
            env=env, capture_output=True, check=True,
        )  # fmt: skip
        files = _serve_file(Path(tmp) / "recording.rrd", file_port)
        viewer = subprocess.Popen(
            [str(rerun), "--web-viewer", "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(web_port),
             "--port", str(free_port())],
            env={**env, "BROWSER": "true"},  # nothing to open: the browser below is ours
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
        )  # fmt: skip
        browser = subprocess.Popen(
            [args.chromium, *CHROMIUM_FLAGS, f"--remote-debugging-port={devtools_port}",
             f"--user-data-dir={tmp}/chromium", f"--window-size={width},{height}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
        )  # fmt: skip
        try:
            _wait_http(f"http://127.0.0.1:{file_port}/recording.rrd", 30)
            _wait_http(f"http://127.0.0.1:{web_port}/", 30)
            targets = json.loads(_wait_http(f"http://127.0.0.1:{devtools_port}/json/list", 30))
            page = next(t for t in targets if t.get("type") == "page")
            source = urllib.parse.quote(f"http://127.0.0.1:{file_port}/recording.rrd", safe="")
            url = f"http://127.0.0.1:{web_port}/?url={source}&renderer=webgl"
            png = _capture(page["webSocketDebuggerUrl"], url, args.settle_s, width, height)
        finally:
            files.shutdown()
            for proc in (browser, viewer):  # each in its own session: its helpers go with it
                _stop_group(proc)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_bytes(png)
    print(f"{args.out}: {len(png)} bytes, {width}x{height}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
