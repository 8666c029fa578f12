"""Names and endpoints are parsed, not string-matched (issue 12): ids and key prefixes are single
key-expression chunks; listen/connect endpoints and the CAN hub URL must be loopback IP literals."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh
from hypothesis import given
from hypothesis import strategies as st

from seod.config import ConfigError, load_config
from seod.endpoints import EndpointError, parse_hub_url, parse_locator, require_loopback
from seod.names import name_problem
from seod.roster import load_roster

FORBIDDEN = "*$/?#"


@given(st.text(min_size=0, max_size=80))
def test_a_valid_name_is_one_plain_key_chunk(text: str) -> None:
    if name_problem(text) is None:
        assert text and len(text) <= 64
        assert not any(c in text for c in FORBIDDEN) and not text.isspace()
        key = zenoh.KeyExpr(f"seo/{text}/offload/camera")  # Zenoh agrees: a canonical, wildcard-free key
        assert str(key) == f"seo/{text}/offload/camera"
        assert zenoh.KeyExpr("seo/*/offload/camera").intersects(key)
        assert not zenoh.KeyExpr("seo/other/offload/camera").intersects(key) or text == "other"


@pytest.mark.parametrize("bad", ["", "*", "**", "a/b", "$*", "x?y", "a#b", " ego", "ego 1", ".hidden", "é", "a" * 65])
def test_bad_names_are_refused(bad: str) -> None:
    assert name_problem(bad) is not None


@pytest.mark.parametrize(
    ("endpoint", "why"),
    [
        ("tls/0:7999", "wildcard"),
        ("tls/[::0]:7998", "wildcard"),
        ("tls/0.0.0.0:7447", "wildcard"),
        ("tls/[::]:7447", "wildcard"),
        ("tls/127.example.com:7450", "not an IP address"),
        ("tls/localhost:7450", "not an IP address"),
        ("tls/127.1:7450", "short form of 127.0.0.1"),
        ("tls/192.168.1.2:7450", "not a loopback"),
        ("tls/[fe80::1]:7450", "not a loopback"),
        ("udp/127.0.0.1:7450", "expected tls or tcp"),
        ("tls/127.0.0.1", "ADDRESS:PORT"),
        ("tls/127.0.0.1:99999", "not in 0..65535"),
        ("tls/[::1:7447", "IPv6"),
    ],
)
def test_non_loopback_endpoints_are_refused_with_the_reason(endpoint: str, why: str) -> None:
    with pytest.raises(EndpointError, match=why):
        require_loopback(endpoint)


def test_loopback_endpoints_parse() -> None:
    assert str(require_loopback("tls/127.0.0.1:7447")) == "tls/127.0.0.1:7447"
    assert require_loopback("tcp/[::1]:0#iface=lo").host == "::1"
    assert parse_locator("tls/127.3.4.5:1").port == 1


@pytest.mark.parametrize(
    "url", ["ws://127.evil.com/", "ws://0:54701/", "ws://[::0]:54701/", "http://127.0.0.1:1/", "ws://127.0.0.1/",
            "ws://user@127.0.0.1:5/", "ws://127.0.0.1:5/?a=1"],
)  # fmt: skip
def test_bad_can_hub_urls_are_refused(url: str) -> None:
    with pytest.raises(EndpointError):
        parse_hub_url(url)


def variant(tmp_path: Path, **top: object) -> Path:
    """tmp_path/v.yaml: the shipped default config with `top` keys replaced."""
    for name in ("default.yaml", "platforms", "sensors.yaml", "scenarios", "zenoh", "fleet.yaml"):
        if not (tmp_path / name).exists():
            (tmp_path / name).symlink_to(Path(f"config/{name}").resolve())
    path = tmp_path / "v.yaml"
    path.write_text(json.dumps({"extends": "default.yaml", **top}))
    return path


def test_config_load_names_the_file_and_key(tmp_path: Path) -> None:
    cases = [
        ({"vehicle": "**"}, "vehicle"),
        ({"vehicle": "a/b"}, "vehicle"),
        ({"offload": {"key_prefix": "seo/x"}}, "offload.key_prefix"),
        ({"offload": {"edge_id": "*"}}, "offload.edge_id"),
        ({"can": {"interface": "remote", "channel": "ws://127.evil.com/"}}, "can.channel"),
        ({"ground_truth": {"driver": "zenoh_truth", "driver_options": {"connect": "tls/0:7450"}}},
         "ground_truth.driver_options.connect"),
    ]  # fmt: skip
    for top, key in cases:
        with pytest.raises(ConfigError) as info:
            load_config(variant(tmp_path, **top))
        assert info.value.key == key and str(info.value).startswith(str(tmp_path / "v.yaml")), top


def test_roster_ids_are_checked(tmp_path: Path) -> None:
    roster = tmp_path / "fleet.yaml"
    roster.write_text("vehicles: [ego1, '*']\n")
    with pytest.raises(ConfigError, match=r"vehicles\[1\]"):
        load_roster(roster)
    roster.write_text("vehicles: [ego1]\nedges: [ego1]\n")
    with pytest.raises(ConfigError, match="already in vehicles"):
        load_roster(roster)
    assert load_roster().vehicles[0] == "ego1"  # the shipped roster loads


def test_a_tool_refuses_a_wildcard_vehicle_in_one_line(tmp_path: Path) -> None:
    config = variant(tmp_path, vehicle="*")
    result = subprocess.run(
        [sys.executable, "-m", "seod_tools.edge", "--config", str(config)], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2 and result.stderr.count("\n") == 1
    assert "v.yaml: vehicle: expected a key-expression chunk" in result.stderr


def test_seo_plant_refuses_a_wildcard_vehicle_in_one_line() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "seod_tools.plant", "--vehicle", "**", "--no-zenoh"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode == 2 and result.stderr.count("\n") == 1 and "--vehicle '**'" in result.stderr
