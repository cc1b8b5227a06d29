"""``rig model``: table, SCHEMA section 3 JSON, Fig. 5 plot, and one-line errors with exit 2."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from rig import cli
from rigsim.bearing import preset, solve

SCHEMA_3_KEYS = {"speed_rpm", "delta_T_C", "preload_mode", "preload_N", "contact_angle_inner_deg",
                 "contact_angle_outer_deg", "contact_load_inner_N", "contact_load_outer_N",
                 "axial_displacement_m", "axial_stiffness_N_per_m", "radial_stiffness_N_per_m",
                 "centrifugal_force_N", "gyroscopic_moment_N_m"}


def test_json_is_schema_section_3(capsys):
    assert cli.main(["model", "--speed", "5000,10000", "--delta-t", "0,40", "--json"]) == 0
    records = json.loads(capsys.readouterr().out)
    assert len(records) == 4 and all(set(r) == SCHEMA_3_KEYS for r in records)
    assert [(r["speed_rpm"], r["delta_T_C"]) for r in records] == [
        (5000.0, 0.0), (5000.0, 40.0), (10000.0, 0.0), (10000.0, 40.0)]
    expected = solve(preset("B7007C"), speed_rpm=10000.0, delta_T_C=40.0, preload_N=300.0)
    assert records[3]["contact_angle_inner_deg"] == pytest.approx(float(expected.contact_angle_inner_deg))
    assert all(r["preload_mode"] == "spring" for r in records)


def test_rigid_mode_and_options(capsys):
    argv = ["model", "--mode", "rigid", "--preload", "200", "--speed", "5000", "--delta-t", "0,30",
            "--ball-expansion", "5e-6", "--json"]
    assert cli.main(argv) == 0
    records = json.loads(capsys.readouterr().out)
    assert records[0]["preload_N"] == pytest.approx(200.0)
    assert records[1]["preload_N"] > 200.0 and records[1]["preload_mode"] == "rigid"


def test_table_lists_every_point():
    result = subprocess.run([sys.executable, "-m", "rig.cli", "model", "--speed", "0,5000",
                             "--delta-t", "0,20"], check=False, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.count("yes") == 4 and "k_a N/um" in result.stdout


def test_plot_writes_the_fig5_panels(tmp_path, capsys):
    out = tmp_path / "fig5.png"
    assert cli.main(["model", "--speed", "5000,10000", "--delta-t", "0,20,40", "--plot", str(out)]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_geometry_file(tmp_path, capsys):
    path = tmp_path / "b.toml"
    path.write_text('[bearing]\nname = "wide"\nball_diameter_m = 6.5e-3\npitch_diameter_m = 48.51e-3\n'
                    "ball_count = 17\ninner_groove_radius_m = 3.38e-3\nouter_groove_radius_m = 3.445e-3\n"
                    "free_contact_angle_deg = 25\n")
    assert cli.main(["model", "--geometry", str(path), "--speed", "0", "--delta-t", "0", "--json"]) == 0
    record = json.loads(capsys.readouterr().out)[0]
    assert record["contact_angle_inner_deg"] > 25.0


@pytest.mark.parametrize("argv, message", [
    (["--preload", "-5"], "preload_N = -5 must be >= 0"),
    (["--speed", "5000,fast"], "--speed: 'fast' is not a number"),
    (["--delta-t", "0,,10"], "--delta-t"),
    (["--bearing", "B9999"], "unknown bearing 'B9999'"),
    (["--bearing", "B7007C-table1"], "do not fit"),
    (["--mode", "loose"], "unknown preload mode 'loose'"),
    (["--mode", "elastic"], "spring_rate"),
    (["--bearing", "B7007C", "--geometry", "x.toml"], "not both"),
    (["--geometry", "no-such-file.toml"], "no such geometry file"),
])
def test_bad_values_one_line_exit_2(argv, message, capsys):
    assert cli.main(["model", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and err.count("\n") == 1


def test_bad_toml_and_impossible_geometry_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[bearing\n")
    assert cli.main(["model", "--geometry", str(bad)]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    assert cli.main(["model", "--bearing", "B7007C-table1", "--allow-impossible-geometry",
                     "--speed", "5000", "--delta-t", "0", "--json"]) == 0
    record = json.loads(capsys.readouterr().out)[0]
    assert np.isfinite(record["contact_angle_inner_deg"])
