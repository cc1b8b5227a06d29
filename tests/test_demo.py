"""`rig demo` end to end on a reduced plan: simulate, record, analyse, fit, report."""
from __future__ import annotations

import json

import pytest

from report_fixtures import assert_complete, parse_report
from rig.cli import main

# The paper's campaign reduced to what a test can afford: three temperatures, short soaks, four
# hits and half a second of vibration at each speed.
REDUCED_PLAN = """
name = "reduced"
description = "20, 30 and 40 C: 4 hits, 0.5 s of vibration at 5000 and 10000 rpm"

[defaults.soak]
duration_s = 600.0
settle_band_C = 2.0
settle_time_s = 10.0
timeout_s = 7200.0
on_timeout = "continue"

[[defaults.runs]]
kind = "impact"
n_hits = 4
record_length_s = 0.5
hit_interval_s = 1.0
trigger_level_N = 20.0
pretrigger_s = 0.01

[[defaults.runs]]
kind = "vibration"
speed_rpm = 5000.0
duration_s = 0.5

[[defaults.runs]]
kind = "vibration"
speed_rpm = 10000.0
duration_s = 0.5

[[steps]]
setpoint_C = 20.0

[[steps]]
setpoint_C = 30.0

[[steps]]
setpoint_C = 40.0
"""


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    plan = out / "reduced.toml"
    plan.write_text(REDUCED_PLAN)
    code = main(["demo", str(out / "run"), "--plan", str(plan), "--seed", "3"])
    return code, out / "run"


def test_demo_writes_session_result_and_report(demo) -> None:
    from daq.store import open_session, validate

    code, folder = demo
    assert code == 0
    session = folder / "session.h5"
    assert validate(session) == []
    with open_session(session) as s:
        assert s.attrs["exit_status"] == "success"
        impact = [r for r in s.runs if r.kind == "impact"]
        assert len(impact) == 3
    result = json.loads((folder / "result.json").read_text())
    assert result["format"] == "rig-analysis"
    assert sum(r["kind"] == "impact" and r["static_stiffness_N_per_m"] is not None
               for r in result["runs"]) == 3


def test_demo_report_is_complete(demo) -> None:
    _, folder = demo
    parsed = parse_report((folder / "report.html").read_text(encoding="utf-8"))
    assert_complete(parsed)
    captions = [t["caption"] for t in parsed.tables]
    for wanted in ("Session", "Rig", "Stiffness estimates of every impact run",
                   "Competing explanations of the stiffness trend, best first (AICc)",
                   "Paper against this session", "Bearing model table (one bearing; SCHEMA section 3)",
                   "Vibration change between temperatures (rig analyze)"):
        assert wanted in captions
    # hits and FRF per impact run, the trend and its residuals, the vibration trends, spectra per
    # speed, the bearing model, the paper comparison
    assert len(parsed.images) == 3 * 2 + 2 + 1 + 2 + 1 + 1
    visible = " ".join(parsed.text)
    assert "Verdict: the data" in visible
    session = next(t for t in parsed.tables if t["caption"] == "Session")
    values = dict(row for row in session["rows"])
    assert values["exit status"] == "success" and len(values["session uuid"]) == 36
