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
                   "Paper against this session",
                   "Bearing model table (one bearing; SCHEMA section 3)",
                   "The rig's bearing state at standstill (one bearing): what each impact run meets",
                   "Vibration change between temperatures (rig analyze)"):
        assert wanted in captions
    # hits and FRF per impact run, the trend and its residuals, the vibration trends, spectra per
    # speed, the bearing model at the session's preload and the rig's own arrangement, the paper
    assert len(parsed.images) == 3 * 2 + 2 + 1 + 2 + 2 + 1
    visible = " ".join(parsed.text)
    assert "Verdict: the data" in visible
    session = next(t for t in parsed.tables if t["caption"] == "Session")
    values = dict(row for row in session["rows"])
    assert values["exit status"] == "success" and len(values["session uuid"]) == 36


def test_report_from_the_result_json_uses_the_session_beside_it(demo, tmp_path) -> None:
    _, folder = demo
    out = tmp_path / "again.html"
    assert main(["report", str(folder / "result.json"), "--out", str(out),
                 "--target-vibration-change", "-99"]) == 0
    parsed = parse_report(out.read_text(encoding="utf-8"))
    assert_complete(parsed)
    setpoints = next(t for t in parsed.tables if t["caption"].startswith("Bearing temperature"))
    assert setpoints["rows"] and all(row[2] == "no" for row in setpoints["rows"])   # -99 %
    hits = next(t for t in parsed.tables if t["caption"].endswith("hits and their verdicts"))
    assert all(row[1] != "—" for row in hits["rows"])   # hit times recomputed from the session


def test_recommend_prints_a_setpoint_or_says_out_of_reach(demo, capsys) -> None:
    _, folder = demo
    result = json.loads((folder / "result.json").read_text())
    k = sorted(r["static_stiffness_N_per_m"] for r in result["runs"] if r["kind"] == "impact")
    target = 0.5 * (k[0] + k[-1])
    assert main(["recommend", str(folder / "result.json"), "--target-stiffness", str(target),
                 "--target-vibration-change", "-99"]) == 0
    out = capsys.readouterr().out
    setpoint = float(out.split("set the bearing temperature to ")[1].split(" C")[0])
    assert 20.0 < setpoint < 45.0
    assert "95 % interval" in out and "out of reach" in out


@pytest.mark.parametrize("args, message", [
    (["report", "nope.h5", "--out", "r.html"], "nope.h5: no such file"),
    (["report", "{json}", "--out", "r.txt"], "the report is an HTML file"),
    (["recommend", "{json}"], "give --target-stiffness"),
    (["recommend", "{plan}", "--target-stiffness", "7e6"], "not a readable JSON file"),
    (["demo", "{tmp}/d", "--plan", "no-such-plan"], "no-such-plan"),
])
def test_bad_input_is_one_line_and_exit_2(demo, tmp_path, capsys, args, message) -> None:
    _, folder = demo
    args = [a.format(json=folder / "result.json", plan=folder.parent / "reduced.toml",
                     tmp=tmp_path) for a in args]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and err.count("\n") == 1
