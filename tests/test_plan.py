"""Campaign plans: the shipped plans, and one clear error for every kind of mistake."""
from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

from daq.plan import ImpactRun, VibrationRun, load_plan, parse_plan, shipped_plan_path
from rigsim.errors import BadFileError, ConfigError

GOOD = """
name = "t"
[defaults.soak]
duration_s = 10.0
[[defaults.runs]]
kind = "impact"
n_hits = 3
[[steps]]
setpoint_C = 20.0
[[steps]]
setpoint_C = 30.0
[[steps]]
setpoint_C = 40.0
[[steps.runs]]
kind = "vibration"
speed_rpm = 5000
duration_s = 2
"""


def _error(text: str, tmp_path: Path) -> str:
    path = tmp_path / "plan.toml"
    path.write_text(text)
    with pytest.raises((ConfigError, BadFileError)) as info:
        load_plan(path)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_paper_plan_is_the_papers_campaign() -> None:
    plan = load_plan(shipped_plan_path("paper"))
    assert [step.setpoint_C for step in plan.steps] == [20.0, 30.0, 40.0, 50.0, 60.0]
    for step in plan.steps:
        kinds = [(run.kind, run.speed_rpm) for run in step.runs]
        assert kinds == [("impact", 0.0), ("vibration", 5000.0), ("vibration", 10000.0)]
        assert step.soak.duration_s >= 8 * 3600  # "heated ... for more than 8 h"
    json.dumps(plan.to_dict())  # the session's `plan` attribute


def test_fine_plan_has_5_K_steps_and_quick_plan_is_short() -> None:
    fine = load_plan("paper-fine")
    assert [s.setpoint_C for s in fine.steps] == [20.0 + 5 * i for i in range(9)]
    quick = load_plan("quick")
    assert len(quick.steps) == 2 and quick.nominal_duration_s() < 600


def test_defaults_and_overrides(tmp_path: Path) -> None:
    plan = parse_plan(tomllib.loads(GOOD), source="plan.toml")
    assert isinstance(plan.steps[0].runs[0], ImpactRun) and plan.steps[0].runs[0].n_hits == 3
    assert isinstance(plan.steps[2].runs[0], VibrationRun)
    assert plan.steps[2].runs[0].speed_rpm == 5000.0 and plan.steps[2].runs[0].duration_s == 2.0
    assert plan.steps[1].soak.duration_s == 10.0 and plan.steps[1].index == 1


@pytest.mark.parametrize("change, expected", [
    (("n_hits = 3", "hitz = 3"), "plan.toml: defaults.runs[0]: unknown key 'hitz'"),
    (("duration_s = 2", "duration_s = 2\nspeeed = 1"), "plan.toml: steps[2].runs[0]: unknown key 'speeed'"),
    (("n_hits = 3", "n_hits = 0"), "defaults.runs[0]: n_hits = 0 is impossible"),
    (("n_hits = 3", "n_hits = 2.5"), "n_hits = 2.5 is not a whole number"),
    (("duration_s = 10.0", "duration_s = -1.0"), "defaults.soak: duration_s = -1 is impossible"),
    (("setpoint_C = 30.0", "setpoint_C = 300.0"), "steps[1]: setpoint_C = 300 is impossible"),
    (("setpoint_C = 30.0", "setpoint_C = true"), "setpoint_C = True is not a finite number"),
    (("speed_rpm = 5000", "speed_rpm = -5"), "steps[2].runs[0]: speed_rpm = -5 is impossible"),
    (('kind = "vibration"', 'kind = "sweep"'), "kind = 'sweep': choose one of 'impact', 'vibration'"),
    (("duration_s = 2\n", ""), "steps[2].runs[0]: missing key 'duration_s'"),
    (("setpoint_C = 20.0", "set_point = 20.0"), "steps[0]: unknown key 'set_point'"),
    (('name = "t"', 'name = "t"\ncolour = 1'), "plan.toml: unknown key 'colour'"),
    (("duration_s = 10.0", "timeout_s = 5.0"), "defaults.soak: a soak needs duration_s > 0"),
])
def test_bad_plans_get_one_clear_error(tmp_path: Path, change, expected) -> None:
    old, new = change
    assert old in GOOD
    assert expected in _error(GOOD.replace(old, new, 1), tmp_path)


def test_missing_runs_and_soak(tmp_path: Path) -> None:
    no_runs = GOOD.replace('[[defaults.runs]]\nkind = "impact"\nn_hits = 3\n', "")
    assert "plan.toml: steps[0]: no runs" in _error(no_runs, tmp_path)
    no_soak = GOOD.replace("[defaults.soak]\nduration_s = 10.0\n", "")
    assert "plan.toml: steps[0]: no soak" in _error(no_soak, tmp_path)
    assert "'steps' is empty" in _error('name = "x"\nsteps = []\n', tmp_path)
    assert "missing key 'steps'" in _error('name = "x"\n', tmp_path)


def test_impossible_soak_and_impact_timing(tmp_path: Path) -> None:
    timeout = GOOD.replace("duration_s = 10.0", "duration_s = 10.0\ntimeout_s = 5.0")
    assert "timeout_s = 5 is shorter than the soak" in _error(timeout, tmp_path)
    pretrigger = GOOD.replace("n_hits = 3", "n_hits = 3\nrecord_length_s = 0.5\npretrigger_s = 0.5")
    assert "pretrigger_s = 0.5 is impossible: it must be >= 0 and < 0.5" in _error(pretrigger, tmp_path)


def test_unreadable_files(tmp_path: Path) -> None:
    assert "not valid TOML" in _error("steps = [", tmp_path)
    with pytest.raises(BadFileError, match="no such plan file"):
        load_plan(tmp_path / "missing.toml")
    with pytest.raises(BadFileError, match="is a directory"):
        load_plan(tmp_path)
