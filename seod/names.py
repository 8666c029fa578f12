"""Names that end up inside Zenoh key expressions, certificate common names and file names.

A vehicle id, an edge id and a key prefix are each exactly one key-expression chunk: never empty,
never a wildcard (`*`, `**`), no `$` (Zenoh's DSL), `/` (a chunk separator), `?` (the selector) or `#`
(the locator metadata). The rule here is stricter, so that the same name is also a safe file name
(`DIR/NAME.pem`) and an unambiguous certificate CN: letters, digits, `_`, `-`, `.`, starting with a
letter, digit or `_`, at most 64 characters. (`a/b` as a vehicle never matched its own keys, `*`
subscribed to every vehicle's frames: both are refused at config load.)
"""

from __future__ import annotations

import re

_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}")
NAME_RULE = "a key-expression chunk of letters, digits, '_', '-', '.' (no '*', '$', '/', '?', '#'; 1-64 chars)"


def name_problem(value: object) -> str | None:
    """None if `value` is a valid id / key prefix, else what was expected (for ConfigError)."""
    if not isinstance(value, str) or _NAME.fullmatch(value) is None:
        return NAME_RULE
    return None


def check_name(value: str, what: str = "name") -> str:
    """`value` if valid, else ValueError naming `what`."""
    problem = name_problem(value)
    if problem is not None:
        raise ValueError(f"{what} {value!r}: expected {problem}")
    return value
