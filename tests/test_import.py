"""rig import: TDMS files written with npTDMS's own writer (and a torn one), CSV."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from nptdms import ChannelObject, TdmsWriter

from daq.importers import import_file
from daq.store import FLAG_CLIPPED, open_session, validate
from rig.cli import main
from rigsim.errors import BadFileError, ConfigError

FS = 25600.0
MAP = """
[import]
bearing = "B7007C"

[[channels]]
source = "Force"
name = "force"
role = "hammer_force"
unit = "N"
sensitivity = 0.00225
sensitivity_unit = "V/N"
scale = "volts"
range_min = -2000.0
range_max = 2000.0

[[channels]]
source = "Disp"
name = "disp_nose_x"
role = "displacement"
unit = "m"
location = "nose"
direction = "x"

[[channels]]
source = "T_front"
role = "bearing_temperature"
unit = "degC"
series = true

[[runs]]
group = "Impact 20C"
kind = "impact"
step = 0
setpoint_temperature_C = 20.0

[[runs]]
group = "Run 5000"
kind = "vibration"
step = 0
setpoint_temperature_C = 20.0
speed_rpm = 5000.0
"""


def _tdms(path: Path, n_segments: int = 3, n: int = 1000) -> dict:
    """Two groups; the force in volts (0.00225 V/N), displacement in m, a slow temperature."""
    rng = np.random.default_rng(5)
    written = {}
    with TdmsWriter(path) as writer:
        for group, offset in (("Impact 20C", 0.0), ("Run 5000", 10.0)):
            for k in range(n_segments):
                force_V = rng.normal(0, 0.5, n)
                force_V[3] = 5.0  # 2222 N: beyond the 2000 N range
                disp = rng.normal(0, 1e-6, n)
                props = {"wf_increment": 1 / FS, "wf_start_offset": offset}
                t_props = {"wf_increment": 1.0, "wf_start_offset": offset}
                writer.write_segment([
                    ChannelObject(group, "Force", force_V, properties=props),
                    ChannelObject(group, "Disp", disp, properties=props),
                    ChannelObject(group, "T_front", np.array([20.0 + k]), properties=t_props)])
                for name, x in (("Force", force_V), ("Disp", disp)):
                    written.setdefault((group, name), []).append(x)
    return {key: np.concatenate(v) for key, v in written.items()}


def test_tdms_import_places_scales_and_flags(tmp_path: Path) -> None:
    written = _tdms(tmp_path / "rec.tdms")
    (tmp_path / "map.toml").write_text(MAP)
    out = tmp_path / "s.h5"
    assert main(["import", str(tmp_path / "rec.tdms"), "--map", str(tmp_path / "map.toml"),
                 "--out", str(out)]) == 0
    assert validate(out) == []
    with open_session(out) as s:
        impact, vibration = s.runs
        assert (impact.kind, vibration.kind, vibration.speed_rpm) == ("impact", "vibration", 5000.0)
        force = impact.signals["force"]
        assert force.sample_rate_Hz == FS and force.unit == "N" and force.sensitivity == 0.00225
        np.testing.assert_allclose(force[:], written[("Impact 20C", "Force")] / 0.00225)
        np.testing.assert_array_equal(vibration.signals["disp_nose_x"][:],
                                      written[("Run 5000", "Disp")])
        assert vibration.signals["disp_nose_x"].t_first_s == 10.0
        assert force.flags_in(0, 1000) & FLAG_CLIPPED
        t, v = s.series_arrays("T_front")
        np.testing.assert_array_equal(t, [0.0, 1.0, 2.0, 10.0, 11.0, 12.0])
        np.testing.assert_array_equal(v, [20.0, 21.0, 22.0, 20.0, 21.0, 22.0])


def test_torn_last_segment_is_truncated_and_reported(tmp_path: Path, capsys) -> None:
    path = tmp_path / "rec.tdms"
    written = _tdms(path, n_segments=3)
    data = path.read_bytes()
    torn = tmp_path / "torn.tdms"
    torn.write_bytes(data[:len(data) - 3000])  # the recorder stopped in mid-segment
    (tmp_path / "map.toml").write_text(MAP)
    out = tmp_path / "s.h5"
    assert main(["import", str(torn), "--map", str(tmp_path / "map.toml"), "--out", str(out)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning: ") and "torn last segment" in err[0]
    assert "group 'Run 5000'" in err[0]
    with open_session(out) as s:
        run = s.runs[1]
        lengths = {name: len(sig) for name, sig in run.signals.items()}
        assert len(set(lengths.values())) == 1 and lengths["force"] < 3000
        n = lengths["force"]
        np.testing.assert_array_equal(run.signals["disp_nose_x"][:], written[("Run 5000", "Disp")][:n])
        events = run.events()
        marker = events[events.kind == "marker"]
        assert len(marker) == 1 and "torn last segment" in marker.note.iloc[0]
        assert marker.value.iloc[0] > 0
        assert all(len(sig) == 3000 for sig in s.runs[0].signals.values())


def test_csv_import(tmp_path: Path) -> None:
    t = np.arange(2000) / 1000.0
    x = np.sin(2 * np.pi * 5 * t)
    lines = ["t_s,acc"] + [f"{a:.6f},{float(b)!r}" for a, b in zip(t, x)]
    (tmp_path / "r.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "m.toml").write_text(
        '[import]\nkind = "vibration"\n[[channels]]\nsource = "acc"\nrole = "acceleration"\n'
        'unit = "m/s^2"\n')
    result = import_file(tmp_path / "r.csv", tmp_path / "c.h5", map_path=tmp_path / "m.toml")
    assert result.run_ids == ["run-0001"] and not result.warnings
    with open_session(tmp_path / "c.h5") as s:
        sig = s.runs[0].signals["acc"]
        assert sig.sample_rate_Hz == pytest.approx(1000.0) and sig.t_first_s == 0.0
        np.testing.assert_array_equal(sig[:], x)


@pytest.mark.parametrize("change, expected", [
    (('source = "Disp"', 'source = "Dsip"'), "runs[0]: no channel 'Dsip' in group 'Impact 20C'"),
    (('role = "displacement"', 'role = "displacment"'), "channels[1]: role = 'displacment'"),
    (('speed_rpm = 5000.0', 'sped_rpm = 5000.0'), "runs[1]: unknown key 'sped_rpm'"),
    (('group = "Run 5000"', 'group = "Run 6000"'), "runs[1]: no group 'Run 6000'"),
])
def test_bad_maps_get_one_clear_error(tmp_path: Path, change, expected) -> None:
    _tdms(tmp_path / "rec.tdms", n_segments=1)
    (tmp_path / "map.toml").write_text(MAP.replace(*change))
    with pytest.raises(ConfigError) as info:
        import_file(tmp_path / "rec.tdms", tmp_path / "s.h5", map_path=tmp_path / "map.toml")
    assert expected in str(info.value)
    assert not (tmp_path / "s.h5").exists()  # checked before the file is created


def test_not_a_tdms_file(tmp_path: Path) -> None:
    (tmp_path / "x.tdms").write_bytes(b"this is not TDMS at all" * 10)
    (tmp_path / "map.toml").write_text(MAP)
    with pytest.raises(BadFileError, match="not a readable TDMS file"):
        import_file(tmp_path / "x.tdms", tmp_path / "s.h5", map_path=tmp_path / "map.toml")
