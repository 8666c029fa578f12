"""The layers at run time: what importing the core loads (import-linter checks the static graph)."""

from __future__ import annotations

import subprocess
import sys


def loaded_after(imports: str, modules: tuple[str, ...]) -> list[str]:
    code = f"import sys, {imports}; print(' '.join(m for m in {modules!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return out.stdout.split()


def test_the_loop_and_the_daemon_class_load_no_viewer_transport_or_world() -> None:
    heavy = ("rerun", "zenoh", "seod_sim", "seod_drivers", "seod_experiments", "matplotlib", "dask")
    assert loaded_after("seod.loop, seod.tick, seod.records, seod.daemon, seod.runtime", heavy) == []
