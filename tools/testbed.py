"""A config tree on free loopback ports, for tests and benchmarks that run the main job side by side."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from seod import resources
from seod.ports import free_port


def config_tree(tmp: Path, **overrides: Any) -> tuple[Path, list[int]]:
    """Write `tmp/config/test.yaml`: the shipped default config (`extends: default.yaml`) with every
    Zenoh endpoint (plant, edge) on a free port of 127.0.0.1 and the CAN hub on an AF_UNIX socket in
    seo-run's private directory. Returns it and the ports.
    `overrides` are more top-level keys of the variant (e.g. ``scenario=...``)."""
    config = tmp / "config"
    config.mkdir(parents=True)
    plant, edge = free_port(), free_port()
    (config / "test_vehicle.json5").write_text(
        json.dumps(
            {
                "mode": "peer",
                "listen": {"endpoints": []},
                "connect": {"endpoints": [f"tls/127.0.0.1:{edge}"]},
                "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
                "transport": {"link": {"rx": {"max_message_size": 1048576}}, "shared_memory": {"enabled": False}},
            }
        )
    )
    connect = {"connect": f"tls/127.0.0.1:{plant}"}

    def optimizable(name: str, period: int, sensor: str) -> dict[str, Any]:
        return {
            "name": name, "subset": "optimizable", "period_ms": period, "sensor": sensor,
            "driver": f"zenoh_{name}", "driver_options": connect,
            "model": str(resources.model(f"{name}_detector.onnx")), "optimization": "offload",
        }  # fmt: skip

    variant = {
        "extends": "default.yaml",
        "pipelines": [
            {
                "name": "radar",
                "subset": "critical",
                "period_ms": 20,
                "sensor": "navtech_cts350x",
                "driver": "can_radar",
            },
            optimizable("camera", 20, "zed"),
            optimizable("lidar", 40, "velodyne_hdl32e"),
        ],
        "ground_truth": {"driver": "zenoh_truth", "driver_options": connect},
        "can": {"interface": "remote", "channel": "unix"},
        "offload": {"zenoh": "test_vehicle.json5"},
        **overrides,
    }
    path = config / "test.yaml"
    path.write_text(json.dumps(variant))  # JSON is YAML
    return path, [plant, edge]
