"""`seo-service install`: seod and seo-edge as systemd services on a target, from the wheel.

Every path is under `root` (`/` on the target; a scratch directory in tests), nothing outside it is
touched:

- users `seod` and `seo-edge` (sysusers.d, made by `systemd-sysusers --root`): one per service, so
  neither can read the other's key;
- PREFIX/.venv: a venv with the wheel installed (`pip install WHEEL`), PREFIX/README.md;
- /etc/seod/site.yaml: the site config, `extends: default.yaml` (the shipped one) for a real vehicle:
  SocketCAN can0, no plant status, the edge over mutual TLS (never replaced once written);
- /etc/seod/pki/NAME/: ca.pem and each service's certificate and key (directory 0700, key 0600, owned
  by the service's user), copied from `pki_from`/NAME/ (the fleet's CA issued them) or, without it,
  issued by a new CA whose key stays in /etc/seod/ca (root only) — existing files are kept;
- /var/lib/seod, /var/lib/seo-edge: state, 0700, owned by the service users;
- /etc/systemd/system/seod.service, seo-edge.service: the shipped units, with PREFIX and the ids.
"""

from __future__ import annotations

import os
import pwd
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from importlib import metadata
from importlib.resources import files
from pathlib import Path

from seod import pki, resources

UNITS_PACKAGE = "seod.share.systemd"
SERVICES = {"seod": "vehicle", "seo-edge": "edge"}  # unit → the role of its identity
DEFAULT_PREFIX = Path("/opt/seod")


class InstallError(Exception):
    pass


@dataclass(frozen=True)
class InstallOptions:
    root: Path
    wheel: Path | None  # None: no venv (a target where PREFIX/.venv is made otherwise)
    prefix: Path = DEFAULT_PREFIX
    vehicle: str = "ego1"
    edge: str = "edge0"
    pki_from: Path | None = None
    pip_args: tuple[str, ...] = ()
    python: str = sys.executable
    edge_sans: tuple[str, ...] = ()  # the edge's roadside address(es) for its certificate
    done: list[str] = field(default_factory=list, compare=False)


def units_dir() -> Path:
    root = files(UNITS_PACKAGE)
    if not isinstance(root, Path):
        raise InstallError(f"{UNITS_PACKAGE} is not installed as files")
    return root


def under(root: Path, path: Path | str) -> Path:
    return root / Path(path).relative_to("/")


def install(opts: InstallOptions) -> list[str]:
    """Install; returns what was done, one line each."""
    if not opts.prefix.is_absolute():
        raise InstallError(f"--prefix {opts.prefix}: expected an absolute path")
    if not opts.root.is_dir():
        raise InstallError(f"--root {opts.root}: no such directory")
    users = _users(opts)
    if opts.wheel is not None:
        _venv(opts)
    _site_config(opts)
    _pki(opts, users)
    for unit, user in (("seod", "seod"), ("seo-edge", "seo-edge")):
        state = under(opts.root, f"/var/lib/{unit}")
        state.mkdir(parents=True, exist_ok=True)
        os.chown(state, users[user], users[user])
        state.chmod(0o700)
        opts.done.append(f"state {state} (owner {user}, 0700)")
    _units(opts)
    return opts.done


def _users(opts: InstallOptions) -> dict[str, int]:
    """Create the service users (systemd-sysusers) and return their uids (gid = uid, sysusers' rule)."""
    conf = under(opts.root, "/usr/lib/sysusers.d/seod.conf")
    conf.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(units_dir() / "seod.sysusers", conf)
    under(opts.root, "/etc").mkdir(parents=True, exist_ok=True)  # a scratch root: sysusers locks etc/
    tool = shutil.which("systemd-sysusers")
    if tool is None:
        raise InstallError("systemd-sysusers is not installed: it creates the service users")
    cmd = [tool, str(conf)] if opts.root == Path("/") else [tool, f"--root={opts.root}", str(conf)]
    run = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if run.returncode != 0:
        raise InstallError(f"systemd-sysusers failed: {run.stderr.strip()}")
    passwd = under(opts.root, "/etc/passwd")
    uids: dict[str, int] = {}
    for line in passwd.read_text().splitlines():
        fields = line.split(":")
        if len(fields) >= 4 and fields[0] in ("seod", "seo-edge"):
            uids[fields[0]] = int(fields[2])
            if int(fields[3]) != int(fields[2]):
                raise InstallError(f"{passwd}: {fields[0]}'s group id differs from its user id")
    if set(uids) != {"seod", "seo-edge"}:
        raise InstallError(f"{passwd}: systemd-sysusers did not create seod and seo-edge")
    if opts.root == Path("/"):
        uids = {name: pwd.getpwnam(name).pw_uid for name in uids}
    opts.done.append(f"users seod ({uids['seod']}) and seo-edge ({uids['seo-edge']}) ({conf})")
    return uids


def _venv(opts: InstallOptions) -> None:
    assert opts.wheel is not None
    if not opts.wheel.is_file() or opts.wheel.suffix != ".whl":
        raise InstallError(f"--wheel {opts.wheel}: not a wheel file")
    prefix = under(opts.root, opts.prefix)
    venv = prefix / ".venv"
    for cmd in (
        [opts.python, "-m", "venv", str(venv)],
        [str(venv / "bin" / "pip"), "install", "--quiet", "--disable-pip-version-check",
         str(opts.wheel.resolve()), *opts.pip_args],
    ):  # fmt: skip
        run = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if run.returncode != 0:
            raise InstallError(f"{' '.join(cmd[:3])} failed: {run.stderr.strip()[-2000:]}")
    readme = metadata.metadata("seod").get_payload()  # type: ignore[attr-defined]
    (prefix / "README.md").write_text(str(readme or "seod\n"))
    opts.done.append(f"venv {venv} with {opts.wheel.name}")


def _site_config(opts: InstallOptions) -> None:
    site = under(opts.root, "/etc/seod/site.yaml")
    site.parent.mkdir(parents=True, exist_ok=True)
    site.parent.chmod(0o755)
    if site.exists():
        opts.done.append(f"site config {site} kept (exists)")
        return
    text = (resources.config_dir() / "site" / "vehicle.yaml").read_text()
    text = re.sub(r"^vehicle: \S+", f"vehicle: {opts.vehicle}", text, count=1, flags=re.M)
    if opts.edge != "edge0":
        text += f"offload: {{edge_id: {opts.edge}}}\n"
    site.write_text(text)
    site.chmod(0o644)
    opts.done.append(f"site config {site} (extends the shipped default.yaml; SocketCAN can0)")


def _pki(opts: InstallOptions, users: dict[str, int]) -> None:
    """/etc/seod/pki/NAME/{ca.pem, NAME.pem, NAME.key} per service (seod.pki's layout), the directory
    0700 and the key 0600, both owned by that service's user."""
    target = under(opts.root, "/etc/seod/pki")
    target.mkdir(parents=True, exist_ok=True)
    target.chmod(0o755)
    nodes = {"seod": opts.vehicle, "seo-edge": opts.edge}
    files = {unit: [f"{pki.CA_NAME}.pem", f"{name}.pem", f"{name}.key"] for unit, name in nodes.items()}
    missing = [u for u, n in nodes.items() if not all((target / n / f).is_file() for f in files[u])]
    if missing:
        source = opts.pki_from if opts.pki_from is not None else _new_ca(opts, {u: nodes[u] for u in missing})
        for unit in missing:
            name = nodes[unit]
            (target / name).mkdir(mode=0o700, exist_ok=True)
            for f in files[unit]:
                src = source / name / f
                if not src.is_file():
                    raise InstallError(f"--pki-from {source}: {name}/{f} is missing")
                shutil.copyfile(src, target / name / f)
            if opts.pki_from is None:  # the new CA issued it: one copy of the key, not two
                shutil.rmtree(source / name)
    for unit, name in nodes.items():
        node = target / name
        for path in (node, node / f"{name}.key", node / f"{name}.pem", node / f"{pki.CA_NAME}.pem"):
            os.chown(path, users[unit], users[unit])
        node.chmod(0o700)
        (node / f"{name}.key").chmod(0o600)
        (node / f"{name}.pem").chmod(0o644)
        (node / f"{pki.CA_NAME}.pem").chmod(0o644)
    opts.done.append(
        f"PKI {target}: {opts.vehicle}/ (owner seod, key 0600), {opts.edge}/ (owner seo-edge, key 0600)"
    )


def _new_ca(opts: InstallOptions, nodes: dict[str, str]) -> Path:
    """No fleet CA given: a CA of this host in /etc/seod/ca (root only; its key in ca/ca.key, never
    beside a node key); it issues the missing identities, which are then moved to /etc/seod/pki."""
    ca_dir = under(opts.root, "/etc/seod/ca")
    if not (ca_dir / f"{pki.CA_NAME}.pem").exists():
        pki.init_ca(ca_dir, common_name="seod site CA")
        opts.done.append(f"new CA {ca_dir} (root only; a fleet passes --pki-from instead)")
    for unit, name in nodes.items():
        if (ca_dir / name).exists():
            shutil.rmtree(ca_dir / name)  # an earlier, unfinished install
        sans = opts.edge_sans if unit == "seo-edge" else ()
        pki.issue(ca_dir, name, role=SERVICES[unit], sans=sans)  # type: ignore[arg-type]
    return ca_dir


def render_unit(text: str, prefix: Path, ids: dict[str, str]) -> str:
    """A shipped unit for PREFIX and these ids (`ego1`/`edge0` in the shipped units' credentials)."""
    if prefix != DEFAULT_PREFIX:
        text = text.replace(f"{DEFAULT_PREFIX}/", f"{prefix}/")
    out = []
    for line in text.splitlines():
        if line.startswith(("LoadCredential=", "ExecStartPre=/bin/ln ")):
            for old, new in ids.items():
                line = re.sub(rf"(?<![\w-]){re.escape(old)}(?![\w-])", new, line)
        out.append(line)
    return "\n".join(out) + "\n"


def _units(opts: InstallOptions) -> None:
    target = under(opts.root, "/etc/systemd/system")
    target.mkdir(parents=True, exist_ok=True)
    ids = {"ego1": opts.vehicle, "edge0": opts.edge}
    for unit in SERVICES:
        path = target / f"{unit}.service"
        path.write_text(render_unit((units_dir() / f"{unit}.service").read_text(), opts.prefix, ids))
        path.chmod(0o644)
        opts.done.append(f"unit {path}")
