"""A short fuzz campaign over every input boundary (the long one is `make fuzz`, python -m tests.fuzz),
and hypothesis properties for the decoders: any input is a counted, dropped input, never a crash."""

from __future__ import annotations

import contextlib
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
