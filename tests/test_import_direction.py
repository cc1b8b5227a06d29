"""The import direction of DESIGN.md, checked on the source with ``ast``.

- ``rigsim`` imports none of ``daq``, ``analysis``, ``rig``;
- ``daq`` imports ``rigsim`` only in ``daq/sources/sim.py`` -- except the two leaf modules every
  package shares, ``rigsim.errors`` (the one exception base), ``rigsim.version`` and
  ``rigsim.tomlfile`` (reading TOML files with one-line errors), which hold no physics -- and
  never ``analysis`` or ``rig``;
- ``analysis`` never imports ``rig``;
- nothing imports ``rig`` but ``rig`` itself.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("rigsim", "daq", "analysis", "rig")
SHARED_LEAVES = {"rigsim.errors", "rigsim.version", "rigsim.tomlfile"}


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if "." in node.module:
                found.append((node.lineno, node.module))
            else:  # ``from rigsim import bearing`` imports rigsim.bearing
                found += [(node.lineno, f"{node.module}.{alias.name}") for alias in node.names]
    return found


def _violations(package: str, path: Path) -> list[str]:
    rel = path.relative_to(ROOT).as_posix()
    bad = []
    for lineno, name in _imports(path):
        top = name.split(".")[0]
        if top not in PACKAGES or top == package:
            continue
        where = f"{rel}:{lineno} imports {name}"
        if top == "rig" or package == "rigsim":
            bad.append(where)
        elif package == "daq":
            if top == "analysis":
                bad.append(where)
            elif top == "rigsim" and rel != "daq/sources/sim.py":
                if not any(name == m or name.startswith(m + ".") for m in SHARED_LEAVES):
                    bad.append(where)
    return bad


def _sources(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


@pytest.mark.parametrize("package", PACKAGES)
def test_import_direction(package: str) -> None:
    bad = [v for path in _sources(package) for v in _violations(package, path)]
    assert not bad, "imports against DESIGN.md:\n" + "\n".join(bad)


def test_checker_catches_a_violation(tmp_path: Path) -> None:
    """The scan itself must be able to fail."""
    fake = ROOT / "rigsim" / "_probe_violation.py"
    try:
        fake.write_text("from daq import store\nimport analysis.frf\n")
        assert len(_violations("rigsim", fake)) == 2, _violations("rigsim", fake)
    finally:
        fake.unlink()
    fake = ROOT / "daq" / "_probe_violation.py"
    try:
        fake.write_text("from rigsim.errors import RigError\nfrom rigsim import rotor\n")
        assert [v.split(" imports ")[1] for v in _violations("daq", fake)] == ["rigsim.rotor"]
    finally:
        fake.unlink()
