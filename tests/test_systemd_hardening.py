"""The systemd units' sandbox (issue 12): `systemd-analyze security --offline=yes` exposure ≤ 2.5."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
GOAL = 2.5


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed here")
@pytest.mark.parametrize("unit", ["seod.service", "seo-edge.service"])
def test_exposure_level_is_at_most_the_goal(unit: str) -> None:
    result = subprocess.run(
        ["systemd-analyze", "security", "--offline=yes", "--no-pager", str(ROOT / "systemd" / unit)],
        capture_output=True,
        text=True,
        check=False,
        timeout=60,
    )
    match = re.search(r"Overall exposure level for \S+: ([0-9.]+)", result.stdout + result.stderr)
    assert match, result.stdout + result.stderr
    assert float(match.group(1)) <= GOAL, result.stdout


@pytest.mark.parametrize("unit", ["seod.service", "seo-edge.service"])
def test_units_keep_the_directives_the_issue_names(unit: str) -> None:
    lines = set((ROOT / "systemd" / unit).read_text().splitlines())
    for directive in (
        "SystemCallFilter=@system-service", "ProtectKernelLogs=yes", "ProtectProc=invisible", "ProcSubset=pid",
        "PrivateDevices=yes", "UMask=0077", "IPAddressDeny=any", "IPAddressAllow=localhost",
    ):  # fmt: skip
        assert directive in lines, directive
    assert any(line.startswith("MemoryMax=") for line in lines)
    assert any(line.startswith("TasksMax=") for line in lines)
