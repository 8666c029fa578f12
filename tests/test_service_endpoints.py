"""A remote edge only by explicit opt-in (issue 20 item 5): configs are parsed and Zenoh configs built,
never opened — nothing here connects anywhere."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from seod import resources
from seod.config import ConfigError, load_config
from seod.endpoints import EndpointError, check_endpoint, parse_remote_endpoint
from seod.offload.session import EDGE_ZENOH, VEHICLE_ZENOH, ZenohConfigError, load_zenoh_config

REMOTE = "tls/192.0.2.10:7447"  # TEST-NET-1: documentation only, routed nowhere


def _site(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "site.yaml"
    path.write_text("extends: default.yaml\n" + body)
    return path


@pytest.mark.parametrize(
    "name", sorted(p.relative_to(resources.config_dir()).as_posix() for p in resources.config_dir().glob("**/*.yaml")
                   if p.parent.name in ("config", "site") and p.name not in ("fleet.yaml", "sensors.yaml"))
)  # fmt: skip
def test_every_shipped_vehicle_config_is_loopback_only(name: str) -> None:
    config = load_config(resources.config_dir() / name)
    assert config.security.remote_endpoints == [] and config.offload.connect is None


def test_a_remote_edge_without_the_opt_in_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as err:
        load_config(_site(tmp_path, f"offload: {{connect: ['{REMOTE}']}}\n"))
    assert "offload.connect[0]" in str(err.value) and "not a loopback address" in str(err.value)


def test_a_remote_edge_with_the_opt_in_reaches_the_vehicles_zenoh_config(tmp_path: Path, test_pki: Any) -> None:
    config = load_config(
        _site(tmp_path, f"security: {{remote_endpoints: ['{REMOTE}']}}\noffload: {{connect: ['{REMOTE}']}}\n")
    )
    assert config.offload.connect == [REMOTE]
    zconfig = load_zenoh_config(
        VEHICLE_ZENOH, connect=config.offload.connect, security=test_pki.vehicle(), remote=config.security.remote_endpoints
    )
    assert json.loads(zconfig.get_json("connect/endpoints")) == [REMOTE]
    assert json.loads(zconfig.get_json("transport/link/tls/enable_mtls")) is True
    with pytest.raises(ZenohConfigError, match="only loopback"):  # the same endpoint, no opt-in passed
        load_zenoh_config(VEHICLE_ZENOH, connect=[REMOTE], security=test_pki.vehicle())


def test_an_edge_may_listen_on_its_opted_in_roadside_address(test_pki: Any) -> None:
    zconfig = load_zenoh_config(EDGE_ZENOH, listen=[REMOTE], security=test_pki.edge(), remote=[REMOTE])
    assert json.loads(zconfig.get_json("listen/endpoints")) == [REMOTE]
    with pytest.raises(ZenohConfigError, match=r"not one of security\.remote_endpoints"):
        load_zenoh_config(EDGE_ZENOH, listen=["tls/192.0.2.11:7447"], security=test_pki.edge(), remote=[REMOTE])


@pytest.mark.parametrize(
    ("entry", "problem"),
    [
        ("tcp/192.0.2.10:7447", "must be tls/"),
        ("tls/0.0.0.0:7447", "wildcard"),
        ("tls/[::]:7447", "wildcard"),
        ("tls/0:7447", "not an IP address written in full"),
        ("tls/edge.example.com:7447", "not an IP address"),
        ("tls/224.0.0.1:7447", "not a unicast"),
        ("tls/255.255.255.255:7447", "not a unicast"),
        ("tls/127.0.0.1:7447", "needs no opt-in"),
        ("tls/192.0.2.10:0", "explicit port"),
    ],
)
def test_an_opt_in_entry_must_be_one_tls_unicast_address(tmp_path: Path, entry: str, problem: str) -> None:
    with pytest.raises(EndpointError, match=problem):
        parse_remote_endpoint(entry)
    with pytest.raises(ConfigError, match=r"security\.remote_endpoints\[0\]"):
        load_config(_site(tmp_path, f"security: {{remote_endpoints: ['{entry}']}}\n"))


def test_opted_in_endpoints_compare_parsed_not_as_text() -> None:
    assert check_endpoint("tls/[2001:db8::1]:7447", ["tls/[2001:DB8:0::1]:7447"]).port == 7447
    with pytest.raises(EndpointError):
        check_endpoint("tls/192.0.2.10:7448", [REMOTE])  # another port
    with pytest.raises(EndpointError):
        check_endpoint("tcp/192.0.2.10:7447", [REMOTE])  # plain TCP to the same host
    assert check_endpoint("tls/127.0.0.1:7447").host == "127.0.0.1"  # loopback needs nothing
