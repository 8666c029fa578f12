"""A short fuzz campaign over every input boundary (the long one is `make fuzz`, python -m tests.fuzz),
and hypothesis properties for the decoders: any input is a counted, dropped input, never a crash."""

from __future__ import annotations

import contextlib
import json
import random
from pathlib import Path

import can
import pytest
from fuzz.boundaries import BOUNDARIES
from hypothesis import given, settings
from hypothesis import strategies as st
from seod_drivers.can_codec import CanCodec, ErrorCounts, RadarScanDecoder
from seod_drivers.frame_codec import FrameFormatError, decode_frame

from seod.offload import codec

pytestmark = pytest.mark.integration

SHORT = 300  # inputs per boundary in make test


@pytest.mark.parametrize("name", list(BOUNDARIES))
def test_short_fuzz_campaign(name: str, tmp_path: Path) -> None:
    boundary = BOUNDARIES[name]()
    boundary.setup(tmp_path)
    try:
        counts, examples = boundary.run(SHORT, random.Random(f"make-test:{name}"))
        problem = boundary.check()
    finally:
        boundary.close()
    bad = {k: v for k, v in counts.items() if k.startswith(("CRASH", "HANG"))}
    assert not bad, (bad, examples)
    assert problem is None
    assert sum(counts.values()) == SHORT
    assert len(counts) >= 2  # the mutations reach both accepted and rejected inputs


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=256))
def test_property_any_bytes_are_a_frame_or_a_format_error(payload: bytes) -> None:
    with contextlib.suppress(FrameFormatError):
        decode_frame(b"SEOF\x01" + payload)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda children: (
        st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=10), children, max_size=4)
    ),
    max_leaves=20,
)
header_fields = st.fixed_dictionaries(
    {},
    optional={
        "seod": json_values | st.just(1),
        "kind": json_values | st.sampled_from(["request", "reply"]),
        "encoding": json_values | st.sampled_from(["raw", "zlib"]),
        "vehicle": json_values | st.just("ego1"),
        "model": json_values | st.just("camera"),
        "window": json_values,
        "seq": json_values,
        "tensors": st.lists(
            st.fixed_dictionaries(
                {},
                optional={
                    "name": json_values | st.just("image"),
                    "dtype": json_values | st.just("|u1"),
                    "shape": json_values | st.lists(st.integers(-2, 2**40), max_size=9),
                },
            ),
            max_size=3,
        )
        | json_values,
        "budget_ms": json_values,
        "server_ms": json_values,
    },
)


@settings(max_examples=300, deadline=None)
@given(header_fields, st.binary(max_size=64))
def test_property_any_header_is_a_message_or_a_codec_error(body: dict[str, object], payload: bytes) -> None:
    import json

    try:
        attachment = json.dumps(body).encode()
    except ValueError:
        return
    try:
        header, _ = codec.decode(attachment, payload, kind="request")
    except codec.CodecError:
        return
    assert header.kind == "request"


CODEC = CanCodec()


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from([*CODEC._by_id, 0, 0x7FF, 0x1FFFFFFF]), st.binary(max_size=12), st.booleans()
        ),
        max_size=20,
    )
)
def test_property_any_frames_decode_to_scans_or_counted_errors(frames: list[tuple[int, bytes, bool]]) -> None:
    decoder = RadarScanDecoder(CODEC, ErrorCounts())
    for arbitration_id, data, extended in frames:
        msg = can.Message(
            arbitration_id=arbitration_id, data=data, is_extended_id=extended, dlc=len(data), check=False
        )
        scan = decoder.feed(msg, 0.0)
        assert scan is None or scan.ego_speed_mps == scan.ego_speed_mps  # never NaN


# --- regressions of the full `make fuzz` run (issue 20) -------------------------------------------------------


@pytest.mark.parametrize("name", ["a" * 300, "a" * 5000, "x\x00.yaml"])
def test_an_extends_name_the_file_system_refuses_is_a_config_error(tmp_path: Path, name: str) -> None:
    """make fuzz, config boundary: 39 of 10⁵ inputs crashed with OSError(36, 'File name too long')."""
    from seod.config import ConfigError, load_config

    path = tmp_path / "site.yaml"
    path.write_text(f"extends: {json.dumps(name)}\n")
    with pytest.raises(ConfigError, match=r"site\.yaml: extends: expected"):
        load_config(path)


def test_a_hang_is_the_input_s_own_time_not_the_time_it_waited_for_a_cpu() -> None:
    """make fuzz runs at nice 19 on a shared machine, where an input may wait seconds for a CPU: the hang
    timer subtracts that wait (the kernel's schedstat); an input blocked for HANG_S is still a hang."""
    import time

    from fuzz import boundaries

    class Sleeper(boundaries.Boundary):
        name = "sleeper"

        def generate(self, rng: random.Random) -> float:
            return 0.2

        def feed(self, x: float) -> str:
            time.sleep(x)
            return "ok"

    old = boundaries.HANG_S
    try:
        boundaries.HANG_S = 0.1  # _HangTimer reads it at start()
        counts, _ = Sleeper().run(2, random.Random(0))
    finally:
        boundaries.HANG_S = old
    assert counts == {"HANG": 2}  # blocked past HANG_S of its own (not waiting for a CPU): a hang


def test_the_edge_s_wait_for_a_cpu_is_measured_not_guessed() -> None:
    """offload_edge excuses a slow reply by the time the edge's (or the fuzzer's) threads waited for a
    CPU: a process kept off the CPU (SIGSTOP is not a wait; two busy processes on one pinned CPU are —
    two threads would not be: the GIL lets one run at a time, the other sleeps) shows that wait; an
    idle one shows none."""
    import subprocess
    import sys
    import time

    from fuzz import boundaries

    idle = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    busy = subprocess.Popen(
        [sys.executable, "-c", "import os\nos.sched_setaffinity(0, {min(os.sched_getaffinity(0))})\n"
         "parent = os.getpid()\nif os.fork() == 0:\n    while os.getppid() == parent: pass\n    os._exit(0)\n"
         "while True: pass"]
    )  # fmt: skip  (the forked spinner shares the pinned CPU and ends with its parent)
    try:
        time.sleep(1.5)  # past their start-up (imports: CPU they may wait for on a loaded machine)
        t0 = time.monotonic()
        watched = [boundaries.Starvation(p.pid, period_s=0.05) for p in (idle, busy)]
        time.sleep(1.0)
        for w in watched:
            w.sample()
            w.close()
        idle_wait, busy_wait = (w.during(t0) for w in watched)
    finally:
        for p in (idle, busy):
            p.kill()
            p.wait()
    assert idle_wait < 0.05
    assert busy_wait > 0.2  # two spinning processes on one CPU: each waits about half the time
