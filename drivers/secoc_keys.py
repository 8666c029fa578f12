"""SecOC keys: one AES-128 key per sender/receiver pair, in files of their own (mode 0600).

    DIR/secoc/<sender>-<receiver>.key      # 32 hex digits, e.g. seod-vehicle.key

The pairs come from the DBC: every ``Secured*`` message names its sender (the transmitter) and its
one receiver. `ensure(directory, pairs)` creates the missing keys (never overwrites one) in a 0700
directory; `load(directory, pairs)` reads them and refuses a key file that others can read.
`seo-pki secoc DIR` provisions them; `seo-run` does on first use, beside the development PKI.
"""

from __future__ import annotations

import os
import secrets
import stat
from collections.abc import Iterable
from pathlib import Path

from seod_drivers.secoc import KEY_BYTES

SUBDIR = "secoc"
Pair = tuple[str, str]


class SecOcKeyError(ValueError):
    pass


def key_path(directory: Path, pair: Pair) -> Path:
    return directory / f"{pair[0].lower()}-{pair[1].lower()}.key"


def ensure(directory: Path | str, pairs: Iterable[Pair]) -> list[str]:
    """Create the keys of `pairs` missing in `directory`; the names of those created."""
    directory = Path(directory)
    if not directory.exists():
        directory.mkdir(parents=True, mode=0o700)
    created: list[str] = []
    for pair in sorted(set(pairs)):
        path = key_path(directory, pair)
        if path.exists():
            continue
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(secrets.token_bytes(KEY_BYTES).hex() + "\n")
        created.append(path.name)
    return created


def load(directory: Path | str, pairs: Iterable[Pair]) -> dict[Pair, bytes]:
    """The keys of `pairs`; SecOcKeyError naming the file when one is missing, bad or readable by others."""
    directory = Path(directory)
    keys: dict[Pair, bytes] = {}
    for pair in set(pairs):
        path = key_path(directory, pair)
        try:
            mode = path.stat().st_mode
            text = path.read_text().strip()
        except OSError as exc:
            raise SecOcKeyError(
                f"{path}: cannot read the SecOC key of {pair[0]} -> {pair[1]} ({exc.strerror}); "
                f"provision it with `seo-pki secoc {directory.parent}`"
            ) from None
        if mode & (stat.S_IRWXG | stat.S_IRWXO):
            raise SecOcKeyError(f"{path}: mode {stat.S_IMODE(mode):04o}, expected 0600 (a key others can read)")
        try:
            key = bytes.fromhex(text)
        except ValueError:
            key = b""
        if len(key) != KEY_BYTES:
            raise SecOcKeyError(f"{path}: expected {2 * KEY_BYTES} hex digits")
        keys[pair] = key
    return keys


def provision(pki_dir: Path | str, dbc: Path | str | None = None, keys_dir: Path | str | None = None) -> list[str]:
    """`ensure` the key of every pair of the DBC's Secured messages in `keys_dir` (default PKI/secoc)."""
    from seod_drivers.can_codec import CanCodec
    from seod_drivers.can_secoc import pairs_of

    target = Path(keys_dir) if keys_dir is not None else Path(pki_dir) / SUBDIR
    return ensure(target, pairs_of(CanCodec(dbc)))
