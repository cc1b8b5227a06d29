"""The project's TOML files — rig descriptions, plans, geometries, channel maps — read one way.

A leaf module like :mod:`rigsim.errors`: no physics, so every package may import it. Every
failure is one line naming the file and what it should have been.
"""
from __future__ import annotations

import tomllib
from collections.abc import Iterable
from pathlib import Path

from rigsim.errors import BadFileError, ConfigError


def read_toml(path: str | Path, what: str) -> dict:
    """The parsed document of ``path``, ``what`` naming the kind of file ("plan file", ...)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise BadFileError(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise BadFileError(f"{path}: is a directory, not a {what}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise BadFileError(f"{path}: cannot read the {what}: {exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise BadFileError(f"{path}: not valid TOML: {exc}") from None


def check_keys(table: object, allowed: Iterable[str], required: Iterable[str], where: str) -> None:
    """Refuse a non-table, an unknown key or a missing required key, naming ``where.key``."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: a table is needed, got {table!r}")
    allowed = set(allowed)
    for key in table:
        if key not in allowed:
            raise ConfigError(f"{where}.{key}: unknown key (expected one of "
                              f"{', '.join(sorted(allowed))})")
    for key in sorted(required):
        if table.get(key) is None:
            raise ConfigError(f"{where}.{key}: missing value")
