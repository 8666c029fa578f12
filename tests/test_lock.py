"""The lock file (lock/requirements.txt, `make lock`): complete, hashed, torch-free, and what is installed.

`make run`/`make test` install from the lock (Makefile); pyproject keeps ranges for the wheel. These tests
fail when pyproject names a dependency the lock lacks or pins outside its range (run `make lock`), and
when the venv's versions are not the lock's (the install stamp did not come from the lock).
"""

from __future__ import annotations

import importlib.metadata
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parent.parent
LOCK = ROOT / "lock" / "requirements.txt"
NOT_LOCKED_EXTRAS = {"train"}  # torch: `make models` only


def _pins() -> list[tuple[Requirement, list[str]]]:
    """(name==version ; marker, its hashes) per entry of the lock."""
    pins: list[tuple[Requirement, list[str]]] = []
    for line in LOCK.read_text(encoding="utf-8").splitlines():
        text = line.strip().rstrip("\\").strip()
        if not text or text.startswith("#"):
            continue
        if line[0].isspace():
            if text.startswith("--hash="):
                pins[-1][1].append(text.removeprefix("--hash="))
            continue
        pins.append((Requirement(text), []))
    return pins


def _declared() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    lines = list(project["dependencies"])
    for extra, reqs in project.get("optional-dependencies", {}).items():
        if extra not in NOT_LOCKED_EXTRAS:
            lines += reqs
    for name in ("tools.in", "uv.in"):
        lines += [
            s for s in (raw.split("#")[0].strip() for raw in (ROOT / "lock" / name).read_text().splitlines()) if s
        ]
    return [Requirement(s) for s in lines]


def _pinned_versions() -> dict[str, list[Version]]:
    versions: dict[str, list[Version]] = {}
    for req, _ in _pins():
        (spec,) = req.specifier
        assert spec.operator == "==", f"{req}: the lock pins exact versions"
        versions.setdefault(canonicalize_name(req.name), []).append(Version(spec.version))
    return versions


def test_every_declared_dependency_is_pinned_in_its_range() -> None:
    pinned = _pinned_versions()
    for req in _declared():
        versions = pinned.get(canonicalize_name(req.name))
        assert versions, f"{req.name} is declared but not locked: run `make lock`"
        assert any(req.specifier.contains(v, prereleases=True) for v in versions), (
            f"{req}: the lock pins {[str(v) for v in versions]}; run `make lock`"
        )


def test_every_pin_has_hashes_and_torch_is_not_locked() -> None:
    pins = _pins()
    assert len(pins) > 50
    for req, hashes in pins:
        assert hashes and all(h.startswith("sha256:") and len(h) == 71 for h in hashes), req
    names = {canonicalize_name(req.name) for req, _ in pins}
    assert not {n for n in names if n == "torch" or n.startswith("nvidia-")}


def test_the_venv_has_the_locked_versions() -> None:
    mismatched = []
    for req, _ in _pins():
        if req.marker is not None and not req.marker.evaluate():
            continue  # another Python or platform
        (spec,) = req.specifier
        try:
            installed = importlib.metadata.version(req.name)
        except importlib.metadata.PackageNotFoundError:
            mismatched.append(f"{req.name}: not installed, locked {spec.version}")
            continue
        if Version(installed) != Version(spec.version):
            mismatched.append(f"{req.name}: installed {installed}, locked {spec.version}")
    if mismatched:
        pytest.fail("the venv is not the lock's (rm .venv/.installed; make): " + "; ".join(mismatched))
