"""seod.offload.codec: round trips, and every kind of damage is a CodecError (never anything else)."""

from __future__ import annotations

import contextlib
import json
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from seod.inference import TensorSpec
from seod.offload import codec
from seod.offload.codec import CodecError


def _request(tensors: dict[str, np.ndarray], encoding: codec.Encoding = "raw") -> codec.Message:
    return codec.encode(
        "request", tensors, vehicle="ego1", model="camera", window=3, seq=7, encoding=encoding
    )


@pytest.mark.parametrize("encoding", codec.ENCODINGS)
def test_round_trip_keeps_names_dtypes_shapes_values_and_tag(encoding: codec.Encoding) -> None:
    tensors = {
        "image": np.random.default_rng(0).standard_normal((1, 3, 8, 8)).astype(np.float32),
        "ids": np.arange(5, dtype=np.int64),
        "mask": np.array([[True, False]]),
    }
    m = codec.encode(
        "request", tensors, vehicle="ego1", model="camera", window=3, seq=7, encoding=encoding, budget_ms=12.5
    )
    header, got = codec.decode(m.attachment, m.payload, kind="request")
    assert header.tag == ("ego1", "camera", 3, 7) and header.encoding == encoding and header.budget_ms == 12.5
    assert list(got) == list(tensors)
    for name, value in tensors.items():
        assert got[name].dtype == value.dtype and got[name].shape == value.shape
        np.testing.assert_array_equal(got[name], value)
    assert m.raw_bytes == sum(v.nbytes for v in tensors.values())
    assert m.wire_bytes == len(m.attachment) + len(m.payload)


def test_zlib_shrinks_a_smooth_frame_and_raw_does_not() -> None:
    frame = (np.round(np.linspace(0, 1, 3 * 64 * 64) * 255) / 255).astype(np.float32).reshape(1, 3, 64, 64)
    raw, packed = _request({"image": frame}, "raw"), _request({"image": frame}, "zlib")
    assert len(raw.payload) == frame.nbytes
    assert len(packed.payload) < 0.5 * frame.nbytes


def test_big_endian_input_is_sent_little_endian() -> None:
    value = np.arange(4, dtype=">f4")
    m = _request({"x": value})
    header, got = codec.decode(m.attachment, m.payload, kind="request")
    assert header.tensors[0].dtype.str == "<f4"
    np.testing.assert_array_equal(got["x"], value)


def test_unsendable_dtype_and_unknown_encoding_are_refused() -> None:
    with pytest.raises(ValueError, match="cannot be sent"):
        _request({"x": np.array(["a"], dtype=object)})
    with pytest.raises(ValueError, match="unknown encoding"):
        _request({"x": np.zeros(1)}, "lz4")  # type: ignore[arg-type]


def _header(**changes: object) -> bytes:
    body: dict[str, object] = {
        "seod": 1,
        "kind": "request",
        "vehicle": "ego1",
        "model": "camera",
        "window": 0,
        "seq": 0,
        "encoding": "raw",
        "tensors": [{"name": "x", "dtype": "<f4", "shape": [2, 2]}],
    }
    body.update(changes)
    return json.dumps(body).encode()


GOOD_PAYLOAD = np.zeros((2, 2), np.float32).tobytes()


@pytest.mark.parametrize(
    ("attachment", "payload", "code"),
    [
        (None, GOOD_PAYLOAD, "no_header"),
        (b"\xff\xfe", GOOD_PAYLOAD, "bad_header"),
        (b"[1, 2]", GOOD_PAYLOAD, "bad_header"),
        (_header(seod=2), GOOD_PAYLOAD, "bad_version"),
        (_header(seod=True), GOOD_PAYLOAD, "bad_version"),  # found by the fuzz test: True == 1
        (_header(kind="reply"), GOOD_PAYLOAD, "bad_header"),
        (_header(encoding="gzip"), GOOD_PAYLOAD, "bad_encoding"),
        (_header(window=-1), GOOD_PAYLOAD, "bad_header"),
        (_header(window=True), GOOD_PAYLOAD, "bad_header"),
        (_header(seq="1"), GOOD_PAYLOAD, "bad_header"),
        (_header(vehicle=""), GOOD_PAYLOAD, "bad_header"),
        (_header(tensors=[{"name": "x", "dtype": "|O", "shape": [2, 2]}]), GOOD_PAYLOAD, "bad_dtype"),
        (_header(tensors=[{"name": "x", "dtype": ">f4", "shape": [2, 2]}]), GOOD_PAYLOAD, "bad_dtype"),
        (_header(tensors=[{"name": "x", "dtype": "<f4", "shape": [2, -2]}]), GOOD_PAYLOAD, "bad_shape"),
        (_header(tensors=[{"name": "x", "dtype": "<f4", "shape": [[2]]}]), GOOD_PAYLOAD, "bad_shape"),
        (
            _header(tensors=[{"name": "x", "dtype": "<f4", "shape": [2**20, 2**20]}]),
            GOOD_PAYLOAD,
            "too_large",
        ),
        (_header(tensors=[{"name": "x", "dtype": "<f4", "shape": [2, 2]}] * 2), GOOD_PAYLOAD, "bad_header"),
        (_header(tensors=["x"]), GOOD_PAYLOAD, "bad_header"),
        (_header(budget_ms=-1), GOOD_PAYLOAD, "bad_header"),
        (_header(), GOOD_PAYLOAD[:-1], "bad_payload"),
        (_header(), GOOD_PAYLOAD + b"\0", "bad_payload"),
        (_header(encoding="zlib"), GOOD_PAYLOAD, "bad_payload"),
        (_header(encoding="zlib"), zlib.compress(GOOD_PAYLOAD)[:-3], "bad_payload"),
        (_header(encoding="zlib"), zlib.compress(GOOD_PAYLOAD) + b"tail", "bad_payload"),
        # a decompression bomb: 16 bytes declared, a stream that inflates to 64 MiB
        (_header(encoding="zlib"), zlib.compress(bytes(64 << 20), 9), "bad_payload"),
    ],
)
def test_damage_is_a_codec_error_with_its_code(attachment: bytes | None, payload: bytes, code: str) -> None:
    with pytest.raises(CodecError) as err:
        codec.decode(attachment, payload, kind="request")
    assert err.value.code == code


def test_expected_tensors_are_checked_by_name_dtype_and_shape() -> None:
    m = _request({"x": np.zeros((2, 2), np.float32)})
    ok = {"x": TensorSpec("x", (None, 2), np.dtype(np.float32))}
    codec.decode(m.attachment, m.payload, kind="request", expect=ok)
    for expect, code in [
        ({"y": TensorSpec("y", (2, 2), np.dtype(np.float32))}, "bad_tensors"),
        ({"x": TensorSpec("x", (2, 2), np.dtype(np.float64))}, "bad_dtype"),
        ({"x": TensorSpec("x", (2, 3), np.dtype(np.float32))}, "bad_shape"),
    ]:
        with pytest.raises(CodecError) as err:
            codec.decode(m.attachment, m.payload, kind="request", expect=expect)
        assert err.value.code == code


def test_wrong_kind_is_refused() -> None:
    m = _request({"x": np.zeros(2, np.float32)})
    with pytest.raises(CodecError, match="expected a reply"):
        codec.decode(m.attachment, m.payload, kind="reply")


@settings(max_examples=60, deadline=None)
@given(
    array=hnp.arrays(
        dtype=st.sampled_from([np.float32, np.float64, np.int8, np.uint16, np.int64, np.bool_]),
        shape=hnp.array_shapes(min_dims=0, max_dims=4, max_side=6),
    ),
    encoding=st.sampled_from(codec.ENCODINGS),
)
def test_property_round_trip_is_exact(array: np.ndarray, encoding: codec.Encoding) -> None:
    m = _request({"t": array}, encoding)
    _, got = codec.decode(m.attachment, m.payload, kind="request")
    np.testing.assert_array_equal(got["t"], array)
    assert got["t"].dtype == array.dtype and got["t"].shape == array.shape


@settings(max_examples=300, deadline=None)
@given(attachment=st.one_of(st.none(), st.binary(max_size=300)), payload=st.binary(max_size=300))
def test_property_random_bytes_only_ever_raise_codec_error(attachment: bytes | None, payload: bytes) -> None:
    with contextlib.suppress(CodecError):
        codec.decode(attachment, payload, kind="request")


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_property_mutated_headers_only_ever_raise_codec_error(data: st.DataObject) -> None:
    good = json.loads(_request({"x": np.zeros((2, 2), np.float32)}).attachment)
    key = data.draw(st.sampled_from([*good, "tensors.0.dtype", "tensors.0.shape", "tensors.0.name"]))
    junk = data.draw(
        st.recursive(
            st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
            lambda inner: (
                st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner, max_size=3)
            ),
            max_leaves=6,
        )
    )
    if key.startswith("tensors.0."):
        good["tensors"][0][key.split(".")[-1]] = junk
    else:
        good[key] = junk
    with contextlib.suppress(CodecError):
        codec.decode(json.dumps(good).encode(), GOOD_PAYLOAD, kind="request")
