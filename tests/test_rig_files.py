"""Rig files: the shipped ones load; bad ones get one clear error naming the key."""
from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from rigsim import description
from rigsim.errors import BadFileError, ConfigError, GeometryError
from rigsim.rig import Rig

RIGS = Path(description.__file__).resolve().parent / "rigs"


def _default() -> dict:
    return tomllib.loads((RIGS / "default.toml").read_text())


def _write(tmp_path, data: dict) -> Path:
    """A TOML writer for the rig file's shapes (tables, arrays of tables, inline lists)."""
    lines: list[str] = []

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace('"', '\\"') + '"'
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        return repr(v)

    def table(prefix, d):
        scalars = {k: v for k, v in d.items()
                   if not (isinstance(v, dict) or (isinstance(v, list) and v
                                                   and isinstance(v[0], dict)
                                                   and k not in ("sections",)))}
        for k, v in scalars.items():
            lines.append(f"{k} = {value(v)}")
        for k, v in d.items():
            if k in scalars:
                continue
            name = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict):
                lines.append(f"[{name}]")
                table(name, v)
            else:
                for item in v:
                    lines.append(f"[[{name}]]")
                    table(name, item)

    table("", data)
    path = tmp_path / "rig.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("name", ["default.toml", "nominal-300N.toml"])
def test_shipped_rig_files_load(name):
    d = description.load(RIGS / name)
    assert d.bearing == "B7007C" and len(d.channels) == 4 and len(d.slow_channels) == 5


def test_the_writer_round_trips(tmp_path):
    assert description.load(_write(tmp_path, _default())).raw == _default()


@pytest.mark.parametrize("edit, error, key", [
    (lambda d: d["supports"].update(housing_stiffnes_N_per_m=1e8), ConfigError,
     "supports.housing_stiffnes_N_per_m: unknown key"),
    (lambda d: d["supports"].pop("housing_stiffness_N_per_m"), ConfigError,
     "supports.housing_stiffness_N_per_m: missing value"),
    (lambda d: d["supports"].update(housing_stiffness_N_per_m=-4e8), ConfigError,
     "supports.housing_stiffness_N_per_m = -4e+08: must be > 0"),
    (lambda d: d["channels"][2].update(range_max=-490.3), ConfigError,
     "channels[2].range_max"),
    (lambda d: d["channels"][0].update(range_min=10.0), ConfigError, "channels[0].range_min"),
    (lambda d: d["rig"].update(bearing="B7007C-table1"), GeometryError, "rig.bearing"),
    (lambda d: d["preload"].update(mode="glued"), ConfigError, "preload.mode"),
    (lambda d: d["preload"].update(assembly_preload_N=0.0), ConfigError,
     "preload.assembly_preload_N"),
    (lambda d: d["hammer"].update(tip="wood"), ConfigError, "hammer.tip"),
    (lambda d: d["channels"][1].update(role="velocity"), ConfigError, "channels[1].role"),
    (lambda d: d["shaft"]["sections"][0].update(outer_diameter_m=-0.03), GeometryError,
     "shaft.sections[0]"),
    (lambda d: d.pop("daq"), ConfigError, "daq: missing value"),
    (lambda d: d["thermal"]["controller"].update(kp_W_per_K=-1.0), ConfigError,
     "thermal.controller.kp_W_per_K"),
])
def test_bad_rig_files_name_the_key(tmp_path, edit, error, key):
    data = _default()
    edit(data)
    path = _write(tmp_path, data)
    with pytest.raises(error) as exc:
        Rig.from_file(path)
    message = str(exc.value)
    assert key in message and str(path) in message
    assert "\n" not in message


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(BadFileError, match="no such rig file"):
        description.load(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[rig\nname = 1")
    with pytest.raises(BadFileError, match="not valid TOML"):
        description.load(bad)
