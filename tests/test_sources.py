"""The source registry and the sim, replay and nidaqmx sources."""
from __future__ import annotations

import sys
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from acq_fakes import ProducingSource

import daq.sources
from daq.plan import parse_plan
from daq.recorder import Recorder
from daq.sources import SIGNAL, get_source_class, open_source
from daq.sources.nidaqmx import NidaqmxSource
from daq.sources.replay import ReplaySource
from daq.store import open_session, validate
from rigsim.errors import ConfigError, DriverError

TINY = """
[defaults.soak]
duration_s = 30.0
settle_band_C = 5.0
settle_time_s = 10.0
timeout_s = 600.0
[[defaults.runs]]
kind = "impact"
n_hits = 2
record_length_s = 0.25
hit_interval_s = 0.25
[[defaults.runs]]
kind = "vibration"
speed_rpm = 5000
duration_s = 0.2
[[steps]]
setpoint_C = 25.0
"""


def test_registry_imports_only_what_is_chosen() -> None:
    assert set(daq.sources.SOURCES) == {"sim", "can", "nidaqmx", "replay"}
    with pytest.raises(ConfigError, match="unknown source 'usb': choose one of can, nidaqmx, "):
        get_source_class("usb")
    assert get_source_class("replay") is ReplaySource
    with pytest.raises(ConfigError, match="source 'replay' does not take the option.s. colour"):
        open_source("replay", path="x.h5", colour="red")
    import subprocess
    code = ("import sys, daq.sources, daq.recorder; "
            "print(any(m in sys.modules for m in ('nidaqmx', 'rigsim.rig', 'can', "
            "'daq.sources.sim', 'daq.sources.can')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_sim_session_matches_the_rigs_truth_and_is_reproducible(tmp_path: Path) -> None:
    plan = parse_plan(tomllib.loads(TINY), source="tiny.toml")
    paths = [tmp_path / "a.h5", tmp_path / "b.h5"]
    for path in paths:
        summary = Recorder([open_source("sim", seed=7)], path).record_plan(plan)
        assert summary.exit_status == "success", summary.reason
    assert validate(paths[0]) == []
    with open_session(paths[0]) as a, open_session(paths[1]) as b:
        assert [r.kind for r in a.runs] == ["soak", "impact", "vibration"]
        soak, impact, vibration = a.runs
        assert a.attrs["rig"]["source"] == "sim" and a.attrs["plan"]["name"] == "tiny"
        truth = a.truth(impact.run_id)
        assert truth is not None and a.truth(soak.run_id) is None
        # the truth's bearing temperature is the one the thermocouples showed at the run's start
        t, v = a.series_arrays("temp_bearing_front")
        _, v2 = a.series_arrays("temp_bearing_rear")
        k = np.searchsorted(t, impact.t_start_s)
        assert abs(0.5 * (v[k] + v2[k]) - truth["bearing_temperature_C"]) < 0.2
        assert abs(truth["bearing_temperature_C"] - 25.0) <= 5.0  # soaked into the band
        assert a.truth(vibration.run_id)["speed_rpm"] == 5000.0
        fs = impact.signals["force"].sample_rate_Hz
        assert len(impact.signals["force"]) == round(2 * 0.25 * fs)
        assert len(vibration.signals["acc_front"]) == round(0.2 * fs)
        speed_t, speed = a.series_arrays("spindle_speed")
        during = (speed_t >= vibration.t_start_s) & (speed_t < vibration.t_end_s)
        assert np.all(np.abs(speed[during] - 5000.0) < 50.0)  # the ramp ended before the run
        for ra, rb in zip(a.runs, b.runs):  # same rig, seed and plan: the same samples
            for name in ra.signals:
                np.testing.assert_array_equal(ra.signals[name][:], rb.signals[name][:])
        hits = impact.events()
        assert (hits.kind == "hit").sum() == 2
    replay = ReplaySource(paths[0])  # played back with its own plan: the truth comes along
    copy = tmp_path / "c.h5"
    assert Recorder([replay], copy).record_plan(replay.recorded_plan()).exit_status == "success"
    with open_session(paths[0]) as a, open_session(copy) as c:
        assert [a.truth(r) for r in a.run_ids] == [c.truth(r) for r in c.run_ids]
        for ra, rc in zip(a.runs, c.runs):
            for name in ra.signals:
                np.testing.assert_array_equal(ra.signals[name][:], rc.signals[name][:])


def test_sim_source_rejects_bad_rig_files(tmp_path: Path) -> None:
    bad = tmp_path / "rig.toml"
    bad.write_text("[rig]\nname = 'x'\ncolour = 3\n")
    with pytest.raises(ConfigError) as info:
        open_source("sim", rig_path=str(bad))
    assert "\n" not in str(info.value) and str(bad) in str(info.value)


def test_replay_reproduces_a_session_with_its_own_plan(tmp_path: Path) -> None:
    original = tmp_path / "orig.h5"
    plan = parse_plan(tomllib.loads(TINY.replace("settle_band_C = 5.0", "settle_band_C = 1.0")))
    Recorder([ProducingSource()], original).record_plan(plan)
    source = ReplaySource(original)
    assert source.recorded_plan().steps == plan.steps
    copy = tmp_path / "copy.h5"
    summary = Recorder([source], copy).record_plan(source.recorded_plan())
    assert summary.exit_status == "success", summary.reason
    with open_session(original) as a, open_session(copy) as b:
        assert [(r.kind, r.t_start_s, r.t_end_s) for r in a.runs] == \
            [(r.kind, r.t_start_s, r.t_end_s) for r in b.runs]
        for ra, rb in zip(a.runs, b.runs):
            for name, sig in ra.signals.items():
                np.testing.assert_array_equal(sig[:], rb.signals[name][:])
                assert sig.t_first_s == rb.signals[name].t_first_s
            assert ra.events().equals(rb.events())
        for name in a.series_names:
            for x, y in zip(a.series_arrays(name), b.series_arrays(name)):
                np.testing.assert_array_equal(x, y)
    wrong = parse_plan(tomllib.loads(TINY.replace('kind = "impact"\nn_hits = 2\nrecord_length_s = '
                                                  '0.25\nhit_interval_s = 0.25', 'kind = '
                                                  '"vibration"\nspeed_rpm = 1000\nduration_s = 1')))
    summary = Recorder([ReplaySource(original)], tmp_path / "w.h5").record_plan(wrong)
    assert summary.exit_status == "fail"
    assert "replay: the plan asks for a vibration run (step 0) but run-0002" in summary.reason


# ---- nidaqmx with a fake driver --------------------------------------------------------------
NI = """
[task]
sample_rate_Hz = 25600.0
buffer_size = 51200
read_block_s = 0.05

[[channels]]
physical = "cDAQ1Mod1/ai0"
name = "force"
role = "hammer_force"
sensitivity = 0.00225
iepe_current_A = 0.002
range_min = -2222.0
range_max = 2222.0
sensor = "PCB 086C03"

[[channels]]
physical = "cDAQ1Mod1/ai1"
name = "acc_front"
role = "acceleration"
sensitivity = 0.0102
range_min = -490.0
range_max = 490.0

[[channels]]
physical = "cDAQ1Mod2/ai0"
name = "disp_nose_x"
role = "displacement"
sensitivity = 7874.0
range_min = -0.00127
range_max = 0.00127
"""


class _Enum(SimpleNamespace):
    def __getattr__(self, name):  # only the names given exist, like an enum
        raise AttributeError(name)


def _constants(**renamed):
    def enum(type_name, *names):
        return _Enum(__name__=type_name, **{n: SimpleNamespace(name=n) for n in names})
    return SimpleNamespace(
        TerminalConfiguration=enum("TerminalConfiguration", "PSEUDO_DIFF", "DIFF", "RSE", "NRSE",
                                   "DEFAULT"),
        AcquisitionType=enum("AcquisitionType", "CONTINUOUS"),
        ExcitationSource=enum("ExcitationSource", "INTERNAL"),
        ForceUnits=enum("ForceUnits", "NEWTONS"),
        ForceIEPESensorSensitivityUnits=enum("ForceIEPESensorSensitivityUnits",
                                             renamed.get("force", "MILLIVOLTS_PER_NEWTON")),
        AccelUnits=enum("AccelUnits", "METERS_PER_SECOND_SQUARED"),
        AccelSensitivityUnits=enum("AccelSensitivityUnits", renamed.get("accel", "MILLIVOLTS_PER_G")),
        VoltageUnits=enum("VoltageUnits", "VOLTS"))


class FakeTask:
    """Records the calls; ``read`` returns channel k's samples as k * 1000 + counter (volts)."""

    def __init__(self, overflow_at_read=None):
        self.calls = []
        self.ai_channels = SimpleNamespace(**{name: self._recorder(name) for name in (
            "add_ai_force_iepe_chan", "add_ai_accel_chan", "add_ai_voltage_chan")})
        self.timing = SimpleNamespace(cfg_samp_clk_timing=self._recorder("cfg_samp_clk_timing"))
        self.in_stream = SimpleNamespace(input_buf_size=None, avail_samp_per_chan=1280,
                                         total_samp_per_chan_acquired=0)
        self.read_count = 0
        self.position = 0
        self.overflow_at_read = overflow_at_read
        self.started = 0

    def _recorder(self, name):
        def call(*args, **kwargs):
            self.calls.append((name, args, kwargs))
        return call

    def start(self):
        self.started += 1

    def stop(self):
        self.calls.append(("stop", (), {}))

    def close(self):
        self.calls.append(("close", (), {}))

    def read(self, number_of_samples_per_channel, timeout):
        self.read_count += 1
        if self.read_count == self.overflow_at_read:
            self.position += 5000  # the card went on; the buffer lost these
            self.in_stream.total_samp_per_chan_acquired = self.position
            raise type("DaqError", (Exception,), {"error_code": -200279})("buffer overflow")
        n = number_of_samples_per_channel
        counter = self.position + np.arange(n)
        self.position += n
        self.in_stream.total_samp_per_chan_acquired = self.position
        return [list(k * 1000.0 + counter) for k in range(3)]


def _ni(tmp_path: Path, task: FakeTask, **renamed) -> NidaqmxSource:
    (tmp_path / "ni.toml").write_text(NI)
    driver = SimpleNamespace(Task=lambda: task, constants=_constants(**renamed))
    return open_source("nidaqmx", config_path=str(tmp_path / "ni.toml"), driver=driver)


@pytest.mark.parametrize("renamed", [{}, {"force": "M_VOLTS_PER_NEWTON", "accel": "M_VOLTS_PER_G"}])
def test_nidaqmx_configuration_maps_onto_the_driver(tmp_path: Path, renamed) -> None:
    task = FakeTask()
    source = _ni(tmp_path, task, **renamed)
    assert [(c.name, c.role, c.unit, c.kind) for c in source.channels()] == [
        ("force", "hammer_force", "N", SIGNAL), ("acc_front", "acceleration", "m/s^2", SIGNAL),
        ("disp_nose_x", "displacement", "m", SIGNAL)]
    source.start(0)
    calls = {name: kwargs for name, _, kwargs in task.calls}
    force = calls["add_ai_force_iepe_chan"]
    assert force["physical_channel"] == "cDAQ1Mod1/ai0"
    assert force["name_to_assign_to_channel"] == "force"
    assert force["sensitivity"] == pytest.approx(2.25)  # mV/N
    assert force["sensitivity_units"].name == renamed.get("force", "MILLIVOLTS_PER_NEWTON")
    assert force["current_excit_val"] == 0.002 and force["current_excit_source"].name == "INTERNAL"
    assert (force["min_val"], force["max_val"]) == (-2222.0, 2222.0)
    assert force["units"].name == "NEWTONS" and force["terminal_config"].name == "PSEUDO_DIFF"
    accel = calls["add_ai_accel_chan"]
    assert accel["sensitivity"] == pytest.approx(0.0102 * 1e3 * 9.80665)  # mV/g
    assert accel["current_excit_val"] == 0.004  # the default IEPE current
    assert accel["units"].name == "METERS_PER_SECOND_SQUARED"
    disp = calls["add_ai_voltage_chan"]
    assert (disp["min_val"], disp["max_val"]) == pytest.approx((-0.00127 * 7874, 0.00127 * 7874))
    timing = next(args + tuple(kw.items()) for name, args, kw in task.calls
              if name == "cfg_samp_clk_timing")
    assert timing[0] == 25600.0 and ("samps_per_chan", 51200) in timing
    assert task.in_stream.input_buf_size == 51200 and task.started == 1


def test_nidaqmx_reads_counters_scaling_and_overflow(tmp_path: Path) -> None:
    task = FakeTask(overflow_at_read=2)
    source = _ni(tmp_path, task)
    source.start(0)
    first = source.read()
    assert [b.first_sample for b in first.blocks] == [0, 0, 0]
    np.testing.assert_array_equal(first.blocks[1].samples, 1000.0 + np.arange(1280))
    np.testing.assert_allclose(first.blocks[2].samples, (2000.0 + np.arange(1280)) / 7874.0)
    assert source.read().blocks == [] and task.started == 2  # overflow: restarted
    after = source.read()
    assert after.blocks[0].first_sample == 1280 + 5000  # the counter jumps by what was lost
    assert all(b.flags & daq.sources.FLAG_OVERFLOW for b in after.blocks)
    assert not any(b.flags for b in source.read().blocks)
    source.stop()
    assert ("close", (), {}) in task.calls


def test_nidaqmx_without_the_driver_says_so(tmp_path: Path, monkeypatch) -> None:
    (tmp_path / "ni.toml").write_text(NI)
    monkeypatch.setitem(sys.modules, "nidaqmx", None)  # as if not installed
    with pytest.raises(DriverError) as info:
        open_source("nidaqmx", config_path=str(tmp_path / "ni.toml"))
    assert str(info.value).startswith("the nidaqmx source needs the nidaqmx package")
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("change, expected", [
    (("iepe_current_A = 0.002", "iepe_current_A = 0.2"), "channels[0]: iepe_current_A = 0.2 is impossible"),
    (("role = \"acceleration\"", "role = \"velocity\""), "channels[1]: role = 'velocity'"),
    (("buffer_size = 51200", "buffer_size = 100"), "buffer_size = 100 is smaller than one read"),
    (("range_max = 0.00127", "range_max = 0.00127\niepe_current_A = 0.004"),
     "channels[2]: iepe_current_A: a displacement probe driver is not an IEPE sensor"),
    (("sensor = \"PCB 086C03\"", "sensr = 1"), "channels[0]: unknown key 'sensr'"),
])
def test_nidaqmx_bad_configuration(tmp_path: Path, change, expected) -> None:
    (tmp_path / "ni.toml").write_text(NI.replace(*change))
    with pytest.raises(ConfigError) as info:
        open_source("nidaqmx", config_path=str(tmp_path / "ni.toml"))
    assert expected in str(info.value)



def test_realtime_sim_and_replay_keep_pace_with_the_wall_clock(tmp_path: Path) -> None:
    import time

    sim = open_source("sim", seed=1, realtime=True)
    assert sim.paced and not open_source("sim", seed=1).paced
    started = time.monotonic()
    summary = Recorder([sim], tmp_path / "rt.h5").record_free(0.6)
    assert summary.exit_status == "success", summary.reason
    assert time.monotonic() - started >= 0.6 - 0.1  # the first block sets the reference
    replay = ReplaySource(tmp_path / "rt.h5", realtime=True)
    assert replay.paced
    started = time.monotonic()
    summary = Recorder([replay], tmp_path / "rt2.h5").record_free(replay.recorded_duration_s())
    assert summary.exit_status == "success", summary.reason
    assert time.monotonic() - started >= 0.6 - 0.1
    with open_session(tmp_path / "rt.h5") as a, open_session(tmp_path / "rt2.h5") as b:
        for name, sig in a.runs[0].signals.items():
            np.testing.assert_array_equal(sig[:], b.runs[0].signals[name][:])


def test_hit_verdicts_agree_with_the_simulators_truth() -> None:
    """The recorder's trigger on the simulated hammer finds the hits the rig made, and calls
    the double hits and the overloaded ones the rig says it made (its truth lists)."""
    from daq.monitor import HitDetector
    from rigsim.rig import Rig

    rig = Rig.from_file(None, seed=0)
    rig.advance(100.0)
    force = next(c for c in rig.fast_channels if c.role == "hammer_force")
    run = rig.impact_run(10, 1.0, hit_interval_s=3.0)
    detector = HitDetector(20.0, force.sample_rate_Hz, record_length_s=1.0,
                           range_max_N=force.range_max)
    for block in run.blocks(2560):
        detector.feed(block.data[force.name], block.t_first_s)
    detector.flush()
    truth = run.truth()
    verdicts = [h.verdict for h in detector.hits]
    assert len(verdicts) == truth["n_hits"] == 10
    assert [i for i, v in enumerate(verdicts) if v == "double hit"] == list(truth["double_hits"])
    assert [i for i, v in enumerate(verdicts) if v == "overload"] == list(truth["overrange_hits"])
    assert truth["double_hits"] and truth["overrange_hits"]  # this seed has both
