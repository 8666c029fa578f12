"""seo-service install into a scratch root from the real wheel, and the edge's health probe against a
real seo-edge on 127.0.0.1 (issue 20 item 5, issue 23's unit items)."""

from __future__ import annotations

import os
import re
import resource
import shutil
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from seod_tools.service_install import render_unit

from seod.config import load_config
from seod.offload.process import EdgeProcess
from seod.ports import free_port

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
needs_systemd = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None or shutil.which("systemd-sysusers") is None,
    reason="systemd-analyze / systemd-sysusers are not installed here",
)
# The base system of a target that verify loads beside our units (a scratch root has none of it).
BASE_UNITS = ("sysinit.target", "basic.target", "shutdown.target", "network-online.target", "multi-user.target")


def _passwd(root: Path) -> dict[str, int]:
    return {f[0]: int(f[2]) for f in (line.split(":") for line in (root / "etc/passwd").read_text().splitlines())}


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The wheel built from this checkout, installed into a scratch root (no dependencies: the venv's
    console scripts are what the units need; `make wheel-check` installs with them)."""
    if shutil.which("systemd-sysusers") is None:
        pytest.skip("systemd-sysusers is not installed here")
    if os.geteuid() != 0:
        pytest.skip("the install gives files to the service users: needs root (here: a scratch root)")
    dist = tmp_path_factory.mktemp("dist")
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--disable-pip-version-check", "-w", str(dist), str(ROOT)],
        check=True, timeout=600,
    )  # fmt: skip
    wheel = next(dist.glob("seod-*.whl"))
    root = tmp_path_factory.mktemp("root")
    run = subprocess.run(
        [str(BIN / "seo-service"), "install", "--root", str(root), "--wheel", str(wheel), "--pip-arg=--no-deps"],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert "PKI" in run.stdout and "unit" in run.stdout
    return root


@pytest.mark.integration
def test_install_creates_users_venv_site_config_pki_and_state(installed: Path) -> None:
    users = _passwd(installed)
    assert users["seod"] != users["seo-edge"]
    for script in ("seod", "seo-edge", "seo-service"):
        assert os.access(installed / "opt/seod/.venv/bin" / script, os.X_OK), script
    assert (installed / "opt/seod/README.md").read_text().startswith("# seod")
    # the wheel itself ships what the installer needs (a target installs from it alone)
    share = next((installed / "opt/seod/.venv/lib").glob("python3*/site-packages/seod/share"))
    for shipped in ("systemd/seod.service", "systemd/seo-edge.service", "systemd/seod.sysusers",
                    "config/site/vehicle.yaml"):  # fmt: skip
        assert (share / shipped).is_file(), shipped
    assert list((installed / "opt/seod/.venv/lib").glob("python3*/site-packages/seod-*.dist-info/**/LICENSE"))
    pki = installed / "etc/seod/pki"
    for name, owner in (("ego1", "seod"), ("edge0", "seo-edge")):
        for path, mode in ((pki / name, 0o700), (pki / name / f"{name}.key", 0o600)):
            st = path.stat()
            assert stat.S_IMODE(st.st_mode) == mode and st.st_uid == users[owner], path
        assert (pki / name / "ca.pem").is_file() and (pki / name / f"{name}.pem").is_file()
    assert not list(pki.glob("**/ca.key")), "the CA key is kept apart from the node keys"
    ca = installed / "etc/seod/ca"
    assert stat.S_IMODE(ca.stat().st_mode) == 0o700 and (ca / "ca" / "ca.key").is_file()
    assert not list(ca.glob("**/ego1.key")), "one copy of each node key"
    for state, owner in (("var/lib/seod", "seod"), ("var/lib/seo-edge", "seo-edge")):
        st = (installed / state).stat()
        assert stat.S_IMODE(st.st_mode) == 0o700 and st.st_uid == users[owner]


def test_the_installed_site_config_is_a_real_vehicle_on_the_shipped_default(installed: Path) -> None:
    site = installed / "etc/seod/site.yaml"
    assert site.read_text().splitlines()[2] == "extends: default.yaml"
    config = load_config(site)
    assert (config.can.interface, config.can.channel) == ("socketcan", "can0")
    assert config.ground_truth is None and config.vehicle == "ego1"
    assert config.security.pki == Path("/etc/seod/pki") and config.security.remote_endpoints == []
    # run by hand against the installed PKI, the loader finds the vehicle's files (seod.pki's layout)
    from seod.pki import Identity, check_identity

    assert check_identity(Identity.of(installed / "etc/seod/pki", "ego1"), "vehicle").name == "ego1"
    assert check_identity(Identity.of(installed / "etc/seod/pki", "edge0"), "edge").name == "edge0"
    assert config.offload.zenoh is not None and "tls/127.0.0.1:7447" in config.offload.zenoh.read_text()


def _unit_paths(text: str) -> list[str]:
    paths = []
    for line in text.splitlines():
        key, _, value = line.partition("=")
        if key in ("ExecStart", "ExecStartPre", "ExecStartPost", "ExecReload") and value:
            paths.append(value.split()[0])
        elif key == "LoadCredential":
            paths.append(value.split(":", 1)[1])
        elif key in ("ReadOnlyPaths", "Environment") and value.startswith("/"):
            paths += value.split()
        elif key == "Environment" and "=/" in value:
            paths.append(value.split("=", 1)[1])
    return paths


@needs_systemd
def test_the_installed_units_paths_exist_and_verify_passes(installed: Path) -> None:
    units = installed / "etc/systemd/system"
    for unit in ("seod.service", "seo-edge.service"):
        text = (units / unit).read_text()
        # /bin/* is the base system's; /run/<unit> is the RuntimeDirectory systemd makes at start
        paths = [p for p in _unit_paths(text) if not p.startswith(("/bin/", "/run/"))]
        assert paths and all((installed / p.lstrip("/")).exists() for p in paths), paths
    base = installed / "usr/lib/systemd/system"
    base.mkdir(parents=True, exist_ok=True)
    for target in BASE_UNITS:
        (base / target).write_text(f"[Unit]\nDescription={target}\n")
    (installed / "bin").mkdir(exist_ok=True)
    for tool in ("kill", "ln"):
        shutil.copy2(f"/bin/{tool}", installed / "bin" / tool)
    result = subprocess.run(
        ["systemd-analyze", "verify", f"--root={installed}", "seod.service", "seo-edge.service"],
        capture_output=True, text=True, env={**os.environ, "SYSTEMD_LOG_LEVEL": "warning"}, check=False, timeout=60,
    )  # fmt: skip
    assert result.returncode == 0 and not result.stderr.strip(), result.stderr
    # and it would notice: without the venv the same verify fails on ExecStart
    venv = installed / "opt/seod/.venv"
    venv.rename(venv.with_name("moved"))
    try:
        broken = subprocess.run(
            ["systemd-analyze", "verify", f"--root={installed}", "seod.service"],
            capture_output=True, text=True, check=False, timeout=60,
        )  # fmt: skip
    finally:
        venv.with_name("moved").rename(venv)
    assert broken.returncode != 0 and "/opt/seod/.venv/bin/seod" in broken.stderr


def _exposure(path: Path) -> float:
    result = subprocess.run(
        ["systemd-analyze", "security", "--offline=yes", "--no-pager", str(path)],
        capture_output=True, text=True, check=False, timeout=60,
    )  # fmt: skip
    match = re.search(r"Overall exposure level for \S+: ([0-9.]+)", result.stdout + result.stderr)
    assert match, result.stdout + result.stderr
    return float(match.group(1))


@needs_systemd
@pytest.mark.parametrize("unit", ["seod.service", "seo-edge.service"])
def test_installed_units_keep_the_hardening_and_separate_users(installed: Path, unit: str) -> None:
    path = installed / "etc/systemd/system" / unit
    assert _exposure(path) <= 2.5
    lines = path.read_text().splitlines()
    user = "seod" if unit == "seod.service" else "seo-edge"
    node = "ego1" if unit == "seod.service" else "edge0"
    assert f"User={user}" in lines and f"Environment=SEOD_PKI=/run/{user}" in lines and "LimitNOFILE=65536" in lines
    assert f"ExecStartPre=/bin/ln -sfn %d /run/{user}/{node}" in lines  # SEOD_PKI/<id> is the credentials
    assert [line for line in lines if line.startswith("LoadCredential=")] == [
        f"LoadCredential=ca.pem:/etc/seod/pki/{node}/ca.pem",
        f"LoadCredential={node}.pem:/etc/seod/pki/{node}/{node}.pem",
        f"LoadCredential={node}.key:/etc/seod/pki/{node}/{node}.key",
    ]


def test_reinstall_keeps_the_site_config_and_the_keys(installed: Path) -> None:
    site = installed / "etc/seod/site.yaml"
    key = installed / "etc/seod/pki/ego1/ego1.key"
    site.write_text(site.read_text() + "# edited on site\n")
    before = key.read_bytes()
    run = subprocess.run(
        [str(BIN / "seo-service"), "install", "--root", str(installed), "--no-venv"],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert site.read_text().endswith("# edited on site\n") and key.read_bytes() == before


def test_render_unit_moves_the_prefix_and_the_credential_ids() -> None:
    text = (ROOT / "systemd/seod.service").read_text()
    out = render_unit(text, Path("/srv/seod"), {"ego1": "truck-7", "edge0": "edge0"})
    assert "ExecStart=/srv/seod/.venv/bin/seod" in out and "/opt/seod/" not in out
    assert "LoadCredential=truck-7.key:/etc/seod/pki/truck-7/truck-7.key" in out.splitlines()
    assert "ExecStartPre=/bin/ln -sfn %d /run/seod/truck-7" in out.splitlines()


def test_units_name_only_flags_the_commands_accept() -> None:
    """The comments and command lines of the units use the loader's flags (`--zenoh-listen`, not `--listen`)."""
    from seod_tools import daemon, edge, service

    accepted = {
        "seod": {o for a in daemon.parser()._actions for o in a.option_strings},
        "seo-edge": {o for a in edge.parser()._actions for o in a.option_strings},
    }
    probe = next(a for a in service.parser()._actions if a.dest == "command").choices["probe"]  # type: ignore[index]
    accepted["seo-service"] = {o for a in probe._actions for o in a.option_strings}
    files = [ROOT / "systemd" / u for u in ("seod.service", "seo-edge.service")]
    files += sorted((ROOT / "config").glob("**/*.yaml")) + sorted((ROOT / "config" / "zenoh").glob("*.json5"))
    checked = 0
    for path in files:
        for line in path.read_text().splitlines():
            for cmd, flags in accepted.items():
                match = re.search(rf"(?:bin/|`){cmd} (.*)", line)
                if match:
                    used = set(re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", match.group(1)))
                    assert used <= flags, (path.name, line, used - flags)
                    checked += 1
    assert checked >= 5


# --- the probe against a real seo-edge on loopback ---------------------------------------------------


def _probe(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(BIN / "seo-service"), "probe", "--config", str(ROOT / "config/default.yaml"), *args],
        capture_output=True, text=True, timeout=timeout, check=False,
    )  # fmt: skip


@pytest.fixture(scope="module")
def model() -> Path:
    return ROOT / "models" / "camera_detector.onnx"


@pytest.mark.integration
def test_probe_opens_a_fresh_session_to_a_real_edge_and_fails_when_it_is_gone(model: Path) -> None:
    with EdgeProcess({"camera": model}) as edge:
        as_edge = _probe("--endpoint", edge.endpoint)
        assert as_edge.returncode == 0, as_edge.stdout + as_edge.stderr
        assert "ok: a new session" in as_edge.stdout
        as_vehicle = _probe("--endpoint", edge.endpoint, "--role", "vehicle")
        assert as_vehicle.returncode == 0, as_vehicle.stdout + as_vehicle.stderr
        assert "seo/edge/edge0/health answered" in as_vehicle.stdout
        endpoint = edge.endpoint
    start = time.monotonic()
    gone = _probe("--endpoint", endpoint, "--timeout-s", "1")
    assert gone.returncode == 1 and "FAILED" in gone.stdout
    assert time.monotonic() - start < 30
    refused = _probe("--endpoint", "tls/192.0.2.10:7447", "--timeout-s", "1")  # never dialled: refused at parse
    assert refused.returncode == 1 and "only loopback" in refused.stdout


def _pets(listener: socket.socket, seconds: float) -> int:
    deadline, pets = time.monotonic() + seconds, 0
    while time.monotonic() < deadline:
        listener.settimeout(max(0.01, deadline - time.monotonic()))
        try:
            pets += listener.recv(4096).count(b"WATCHDOG=1")
        except TimeoutError:
            break
    return pets


@pytest.mark.integration
def test_an_edge_no_new_session_reaches_stops_petting_the_watchdog(tmp_path: Path, model: Path) -> None:
    """Descriptor exhaustion (issue 23, the CLOSE-WAIT churn): the edge's file limit lowered below what
    it holds, so a new session cannot open; the in-process probe misses and the pets stop (systemd would
    restart it); with the limit back the pets resume."""
    address = str(tmp_path / "notify.sock")
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    listener.bind(address)
    env = dict(os.environ, NOTIFY_SOCKET=address, WATCHDOG_USEC="400000")
    args = ["--health-probe-s", "0.3", "--health-probe-failures", "2"]
    try:
        with EdgeProcess({"camera": model}, env=env, extra_args=args) as edge:
            assert edge.pid is not None
            assert _pets(listener, 2.0) >= 3
            limits: Any = resource.prlimit(edge.pid, resource.RLIMIT_NOFILE)
            # no new descriptor at all (the limit bounds the number, and 0-2 are taken): the sockets it
            # holds keep working, as under the attack, but nothing new can open
            resource.prlimit(edge.pid, resource.RLIMIT_NOFILE, (3, limits[1]))
            try:
                _pets(listener, 2.0)  # the probe misses twice (0.3 s apart), pets still queued meanwhile
                assert _pets(listener, 2.0) == 0
            finally:
                resource.prlimit(edge.pid, resource.RLIMIT_NOFILE, limits)
            assert _pets(listener, 3.0) >= 1
    finally:
        listener.close()


def test_the_edge_probe_needs_mutual_tls(model: Path) -> None:
    run = subprocess.run(
        [str(BIN / "seo-edge"), "--model", f"camera={model}", "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}",
         "--health-probe-s", "1", "--allow-plaintext"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert run.returncode == 2 and "--health-probe-s needs mutual TLS" in run.stderr
