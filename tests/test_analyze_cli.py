"""`rig analyze` end to end on sessions written with daq.store (closed-form content)."""
from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from analysis_sessions import ImpactSpec, VibrationSpec, write_session

from analysis.session import AnalysisSettings, analyze_session
from rig.cli import main

HERE = Path(__file__).resolve().parent

# SCHEMA.md section 2: every key of the example must be there (null when not computable)
TOP_KEYS = {"format", "format_version", "session", "software", "runs", "stiffness_trend",
            "vibration_change"}
IMPACT_KEYS = {"run_id", "kind", "temperature_C", "speed_rpm", "hits_detected", "hits_used",
               "rejected", "estimator", "coherence_min", "band_Hz", "static_stiffness_N_per_m",
               "static_stiffness_ci95_N_per_m", "natural_frequency_Hz", "damping_ratio",
               "modal_stiffness_N_per_m", "min_dynamic_stiffness_N_per_m"}
VIBRATION_KEYS = {"run_id", "kind", "temperature_C", "speed_rpm", "signals"}
SIGNAL_KEYS = {"role", "unit", "rms", "peak_to_peak"}
TREND_KEYS = {"slope_N_per_m_per_C", "slope_ci95", "intercept_N_per_m", "r2", "n_points",
              "temperature_range_C", "change_percent"}
CHANGE_KEYS = {"speed_rpm", "signal", "from_C", "to_C", "rms_change_percent",
               "peak_to_peak_change_percent"}

CAMPAIGN = [ImpactSpec(20.0, 6.67e6, double_hit=2), VibrationSpec(20.0, 5000.0, 1.0e-6, 0.8),
            ImpactSpec(30.0, 6.87e6), ImpactSpec(40.0, 7.07e6),
            VibrationSpec(40.0, 5000.0, 0.4e-6, 0.3)]


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("sessions") / "campaign.h5"
    write_session(path, CAMPAIGN)
    return path


@pytest.fixture(scope="module")
def analysed(campaign, tmp_path_factory):
    out = tmp_path_factory.mktemp("out")
    before = digest(campaign)
    code = main(["analyze", str(campaign), "--out", str(out / "result.json"), "--csv", str(out),
                 "--uff", str(out)])
    assert code == 0
    assert digest(campaign) == before        # never writes into the session file
    return out, json.loads((out / "result.json").read_text())


def test_result_has_every_schema_key_and_the_closed_form_values(analysed):
    _, result = analysed
    assert TOP_KEYS <= set(result) and result["format"] == "rig-analysis"
    impact = [r for r in result["runs"] if r["kind"] == "impact"]
    vibration = [r for r in result["runs"] if r["kind"] == "vibration"]
    assert [r["run_id"] for r in result["runs"]] == [f"run-{i:04d}" for i in range(1, 6)]
    for run, spec in zip(impact, [s for s in CAMPAIGN if isinstance(s, ImpactSpec)], strict=True):
        assert IMPACT_KEYS <= set(run)
        assert run["temperature_C"] == pytest.approx(spec.temperature_C)
        assert run["static_stiffness_N_per_m"] == pytest.approx(spec.stiffness_N_per_m, rel=0.01)
        lo, hi = run["static_stiffness_ci95_N_per_m"]
        assert lo < run["static_stiffness_N_per_m"] < hi
        assert run["natural_frequency_Hz"] == pytest.approx(834.0, rel=1e-3)
        assert run["damping_ratio"] == pytest.approx(0.02, rel=0.05)
        assert run["estimator"] == "H1" and run["band_Hz"] == [5.0, 2000.0]
    assert impact[0]["hits_detected"] == 6 and impact[0]["hits_used"] == 5
    assert [(r["hit"], r["reason"]) for r in impact[0]["rejected"]] == [(2, "double_hit")]
    for run in vibration:
        assert VIBRATION_KEYS <= set(run)
        for name, values in run["signals"].items():
            assert SIGNAL_KEYS <= set(values), name
        assert "velocity_rms_10_1000Hz_m_per_s" in run["signals"]["acc_front"]
    # 1x + 0.5 at 3x: rms = A sqrt(0.625), peak-to-peak = 2.25 A... over whole periods
    disp = vibration[0]["signals"]["disp_nose_x"]
    assert disp["rms"] == pytest.approx(1e-6 * np.sqrt(0.5 + 0.125), rel=1e-3)
    trend = result["stiffness_trend"]
    assert TREND_KEYS <= set(trend) and trend["n_points"] == 3
    assert trend["slope_N_per_m_per_C"] == pytest.approx(2.0e4, rel=0.05)
    assert trend["temperature_range_C"] == pytest.approx([20.0, 40.0])
    (acc, dsp) = sorted(result["vibration_change"], key=lambda c: c["signal"])
    assert CHANGE_KEYS <= set(acc)
    assert (dsp["from_C"], dsp["to_C"]) == pytest.approx((20.0, 40.0))
    assert dsp["rms_change_percent"] == pytest.approx(-60.0, abs=0.1)
    assert acc["peak_to_peak_change_percent"] == pytest.approx(-62.5, abs=0.1)


def test_csv_tables_of_runs_and_hits(analysed):
    import pandas as pd
    out, result = analysed
    runs = pd.read_csv(out / "campaign_runs.csv")
    hits = pd.read_csv(out / "campaign_hits.csv")
    vib = pd.read_csv(out / "campaign_vibration.csv")
    assert list(runs["run_id"]) == [r["run_id"] for r in result["runs"]]
    assert len(hits) == 6 + 6 + 6 and hits["accepted"].sum() == 17
    assert hits.loc[(hits.run_id == "run-0001") & (hits.hit == 2), "reason"].item() == "double_hit"
    assert len(vib) == 4 and set(vib["signal"]) == {"acc_front", "disp_nose_x"}


def test_uff_58_with_units_readable_by_pyuff(analysed, campaign):
    pyuff = pytest.importorskip("pyuff")
    out, _ = analysed
    sets = pyuff.UFF(str(out / "campaign_run-0001.uff")).read_sets()
    assert [s["type"] for s in sets] == [164, 58, 58]
    assert sets[0]["units_code"] == 1
    frf_set, coh_set = sets[1], sets[2]
    assert frf_set["func_type"] == 4 and coh_set["func_type"] == 6
    assert frf_set["ordinate_spec_data_type"] == 8 and frf_set["orddenom_spec_data_type"] == 13
    # the FRF in the file is the run's averaged receptance
    direct = analyze_session(campaign, AnalysisSettings(n_bootstrap=0))
    frf = direct.runs[0].impact.stiffness.frf
    assert np.allclose(frf_set["x"], frf.frequencies_Hz[1:])
    assert np.allclose(frf_set["data"], frf.H1[1:], rtol=1e-5)
    k = 1.0 / frf_set["data"][np.argmin(np.abs(frf_set["x"] - 20.0))].real
    assert k == pytest.approx(6.67e6, rel=0.02)


def test_several_files_and_folders_in_parallel(campaign, tmp_path):
    other = tmp_path / "other.h5"
    write_session(other, [ImpactSpec(25.0, 5.0e6, n_hits=3)])
    out = tmp_path / "results"
    assert main(["analyze", str(campaign), str(tmp_path), "--out", str(out), "--jobs", "2"]) == 0
    result = json.loads((out / "other.analysis.json").read_text())
    assert result["runs"][0]["static_stiffness_N_per_m"] == pytest.approx(5.0e6, rel=0.01)
    assert result["stiffness_trend"] is None and any("stiffness_trend" in w for w in result["warnings"])
    assert (out / "campaign.analysis.json").exists()


def test_estimator_and_band_options(campaign, tmp_path, capsys):
    assert main(["analyze", str(campaign), "--estimator", "H2", "--band", "10,1500"]) == 0
    result = json.loads(capsys.readouterr().out)
    run = result["runs"][0]
    assert run["estimator"] == "H2" and run["band_Hz"] == [10.0, 1500.0]
    assert run["static_stiffness_N_per_m"] == pytest.approx(6.67e6, rel=0.01)
    assert main(["analyze", str(campaign), "--zones", "0.71,1.8,4.5", "--velocity-band", "10,500",
                 "--from-C", "40", "--to-C", "20"]) == 0
    result = json.loads(capsys.readouterr().out)
    acc = result["runs"][1]["signals"]["acc_front"]
    # 0.8 m/s^2 at 1x (83.3 Hz) and 0.4 m/s^2 at 3x: v_rms = 1.095 mm/s, zone B (0.71-1.8)
    f1 = 5000.0 / 60.0
    v = np.hypot(0.8 / (2 * np.pi * f1), 0.4 / (2 * np.pi * 3 * f1)) / np.sqrt(2)
    assert acc["velocity_rms_10_500Hz_m_per_s"] == pytest.approx(v, rel=0.01)
    assert acc["velocity_zone"] == "B"
    assert {(c["from_C"], c["to_C"]) for c in result["vibration_change"]} == {(40.0, 20.0)}
    assert main(["analyze", str(campaign), "--band", "1500"]) == 2
    assert "--band" in capsys.readouterr().err
    assert main(["analyze", str(campaign), "--estimator", "H3"]) == 2


def test_session_without_impact_runs_and_run_without_force(tmp_path, capsys):
    from analysis_sessions import DISP, FORCE, SERIES, VibrationSpec

    from daq.store import SessionWriter

    path = tmp_path / "vib_only.h5"
    write_session(path, [VibrationSpec(20.0, 10000.0, 1e-6, 0.5, duration_s=1.0)])
    assert main(["analyze", str(path)]) == 0
    captured = capsys.readouterr()
    result = json.loads(captured.out)
    assert result["stiffness_trend"] is None and result["vibration_change"] == []
    assert "no impact runs" in captured.err and "Traceback" not in captured.err

    path = tmp_path / "no_force.h5"
    w = SessionWriter.create(path, rig={}, series=SERIES)
    run = w.begin_run("impact", [DISP], t_start_s=0.0)
    run.append("disp_nose_x", np.zeros(5000))
    run.end(t_end_s=1.0)
    w.close()
    assert main(["analyze", str(path)]) == 0
    captured = capsys.readouterr()
    run = json.loads(captured.out)["runs"][0]
    assert IMPACT_KEYS <= set(run) and run["static_stiffness_N_per_m"] is None
    assert any("without a hammer_force signal" in w for w in run["warnings"])
    assert "Traceback" not in captured.err

    path = tmp_path / "no_hits.h5"     # a hammer that never struck: zero hits, not unknown
    w = SessionWriter.create(path, rig={}, series=SERIES)
    run = w.begin_run("impact", [FORCE, DISP], t_start_s=0.0)
    run.append_many({"force": np.zeros(5000), "disp_nose_x": np.zeros(5000)})
    run.end(t_end_s=1.0)
    w.close()
    assert main(["analyze", str(path)]) == 0
    run = json.loads(capsys.readouterr().out)["runs"][0]
    assert (run["hits_detected"], run["hits_used"], run["static_stiffness_N_per_m"]) == (0, 0, None)
    assert any("no hit found" in w for w in run["warnings"])


def test_crashed_session_is_analysed_up_to_its_commit_log(tmp_path, capsys):
    path = tmp_path / "crashed.h5"
    proc = subprocess.run([sys.executable, str(HERE / "analysis_sessions.py"), str(path)],
                          cwd=HERE, capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 3, proc.stderr
    before = digest(path)
    assert main(["analyze", str(path)]) == 0
    captured = capsys.readouterr()
    result = json.loads(captured.out)
    assert digest(path) == before
    assert any("exit_status" in w or "not closed" in w for w in result["warnings"])
    first, last = result["runs"]
    assert first["static_stiffness_N_per_m"] == pytest.approx(6.67e6, rel=0.01)
    # the dead run holds the hits committed before the crash, the cut one rejected as "other"
    assert 1 <= last["hits_used"] < 8
    assert "Traceback" not in captured.err


def test_bad_inputs_are_one_line_errors(tmp_path, capsys):
    not_hdf5 = tmp_path / "notes.h5"
    not_hdf5.write_text("not a session")
    assert main(["analyze", str(not_hdf5)]) == 2
    err = capsys.readouterr().err
    assert err.strip().splitlines()[-1].startswith("error:") and "Traceback" not in err
    assert main(["analyze", str(tmp_path / "missing.h5")]) == 2
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["analyze", str(empty)]) == 2
    assert "no *.h5" in capsys.readouterr().err
