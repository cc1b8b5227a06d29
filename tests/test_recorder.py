"""The recorder against fake sources whose samples are known exactly (tests/acq_fakes.py)."""
from __future__ import annotations

import threading
import time
import tomllib
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from acq_fakes import FS, PULSE_S, ProducingSource, SlowSource, StreamingSource, hammer_block

from daq.monitor import HitDetector, SoakTracker
from daq.plan import Soak, parse_plan
from daq.recorder import Recorder
from daq.sources.base import SourceEvent
from daq.store import FLAG_CLIPPED, FLAG_GAP_BEFORE, DiskFullError, open_session, validate
from rigsim.errors import ConfigError

PLAN = """
[defaults.soak]
duration_s = 20.0
settle_band_C = 1.0
settle_time_s = 10.0
timeout_s = 600
[[defaults.runs]]
kind = "impact"
n_hits = 3
record_length_s = 0.3
hit_interval_s = 0.5
trigger_level_N = 50.0
[[defaults.runs]]
kind = "vibration"
speed_rpm = 5000
duration_s = 0.5
[[steps]]
setpoint_C = 20.0
[[steps]]
setpoint_C = 40.0
"""


def _plan(text: str = PLAN):
    return parse_plan(tomllib.loads(text), source="test-plan.toml")


def test_plan_with_a_source_that_makes_its_runs(tmp_path: Path) -> None:
    path = tmp_path / "s.h5"
    source = ProducingSource(peak_N=800.0)
    summary = Recorder([source], path).record_plan(_plan())
    assert summary.exit_status == "success", summary.reason
    assert source.started and source.stopped
    assert validate(path) == []
    with open_session(path) as s:
        assert s.attrs["exit_status"] == "success" and not s.warnings
        kinds = [(r.kind, r.step, r.setpoint_temperature_C, r.speed_rpm) for r in s.runs]
        assert kinds == [("soak", 0, 20.0, 0.0), ("impact", 0, 20.0, 0.0),
                         ("vibration", 0, 20.0, 5000.0), ("soak", 1, 40.0, 0.0),
                         ("impact", 1, 40.0, 0.0), ("vibration", 1, 40.0, 5000.0)]
        assert all(r.exit_status == "success" for r in s.runs)
        impact = s.runs[4]
        # the fake makes 3 hits 0.1 s + k * 0.5 s into the run, half-sines of 800 N
        hits = impact.events()
        hits = hits[hits.kind == "hit"]
        assert list(hits.note) == ["ok"] * 3
        np.testing.assert_allclose(hits.value, 800.0)
        expected_peaks = impact.t_start_s + 0.1 + np.arange(3) * 0.5 + PULSE_S / 2
        np.testing.assert_allclose(hits.t_s, expected_peaks, atol=1.5 / FS)
        disp = impact.signals["disp_x"]
        assert len(disp) == 3 * 0.5 * FS and disp.t_first_s == impact.t_start_s
        np.testing.assert_array_equal(disp[:], np.arange(len(disp)))  # the fake's counter
        assert len(s.runs[5].signals["hammer"]) == 0.5 * FS
        assert len(s.runs[0].signals["hammer"]) == 0  # a soak logs the slow channels only
        # the soak of step 1 ends once the mean bearing temperature is in the band for 10 s
        t, v = s.series_arrays("temp_front")
        soak = s.runs[3]
        assert soak.t_end_s - soak.t_start_s >= 20.0
        in_soak = (t > soak.t_start_s) & (t <= soak.t_end_s)
        assert abs(v[in_soak][-1] - 0.05 - 40.0) <= 1.0
        events = s.events()
        setpoints = events[events.kind == "setpoint"]
        assert list(setpoints.value) == [0.0, 20.0, 5000.0, 0.0, 40.0, 5000.0, 0.0]
    assert summary.n_hits == 6 and summary.samples_lost == 0 and summary.n_gaps == 0


def test_counter_jump_is_a_gap_filled_with_nan_and_overload_is_flagged(tmp_path: Path) -> None:
    path = tmp_path / "gap.h5"
    source = StreamingSource(skip={3: 250}, overload_block=5, armed_by_run=True)
    summary = Recorder([source], path).record_free(1.0)
    assert summary.exit_status == "success", summary.reason
    with open_session(path) as s:
        run = s.runs[0]
        assert run.kind == "soak"
        disp = run.signals["disp_x"]
        x = disp[:]
        first = int(x[0])  # the source's counter of the run's first sample
        counter = first + np.arange(len(x))
        lost = np.isnan(x)
        assert lost.sum() == 250
        gap_start = int(np.flatnonzero(lost)[0])
        ok = ~lost
        clipped = x == 2e9
        # every real sample sits at the index its counter says: t_first_s + n / fs holds
        np.testing.assert_array_equal(x[ok & ~clipped], counter[ok & ~clipped])
        events = run.events()
        gaps = events[(events.kind == "gap") & (events.channel == "disp_x")]
        assert list(gaps.value) == [250.0] and "lost by the source" in gaps.note.iloc[0]
        assert gaps.t_s.iloc[0] == pytest.approx(disp.t_first_s + gap_start / FS)
        assert disp.flags_in(gap_start, gap_start + 1) & FLAG_GAP_BEFORE
        assert not disp.flags_in(0, gap_start) & FLAG_GAP_BEFORE
        overloads = events[events.kind == "overload"]
        assert list(overloads.channel) == ["disp_x"] and overloads.value.iloc[0] == 2e9
        k = int(np.flatnonzero(clipped)[0])
        assert clipped.sum() == 10 and disp.flags_in(k, k + 1) & FLAG_CLIPPED
        assert overloads.t_s.iloc[0] == pytest.approx(disp.t_first_s + k / FS)
    assert summary.n_gaps == 2  # disp_x and hammer


def test_operator_is_asked_and_hits_are_captured_with_verdicts(tmp_path: Path) -> None:
    plan = _plan("""
[defaults.soak]
duration_s = 0.3
[[defaults.runs]]
kind = "impact"
n_hits = 3
record_length_s = 0.2
trigger_level_N = 50.0
[[steps]]
setpoint_C = 30.0
""")
    asked: list[tuple[str, bool]] = []
    seen_hits = []
    source = StreamingSource(hits_every_s=0.25)
    recorder = Recorder([source], tmp_path / "op.h5", prompt=lambda m, w: asked.append((m, w)),
                        live=lambda status: seen_hits.extend(status.new_hits),
                        live_interval_s=0.05)
    summary = recorder.record_plan(plan)
    assert summary.exit_status == "success", summary.reason
    assert asked[:3] == [("stop the spindle and press Enter", True),
                         ("set the heater to 30 C and press Enter", True),
                         ("strike the hammer: 3 hits", False)]
    assert len(seen_hits) >= 3 and all(h.verdict == "ok" for h in seen_hits)
    assert all(h.peak_N == pytest.approx(800.0) for h in seen_hits)
    with open_session(tmp_path / "op.h5") as s:
        impact = s.runs[1]
        hits = impact.events()
        assert (hits.kind == "hit").sum() >= 3
        assert len(impact.signals["hammer"]) / FS >= 2 * 0.25 + 0.2


def test_hit_detector_verdicts_do_not_depend_on_block_size() -> None:
    fs = FS
    x = hammer_block(0, 20000, [0.1, 0.5, 0.504, 1.0], 900.0, fs=fs)  # 0.504: a bounce
    x[int(1.0 * fs):int(1.0 * fs) + 5] = 5000.0  # the last hit clips at the range
    results = []
    for block in (7, 1000, 20000):
        detector = HitDetector(50.0, fs, record_length_s=0.2, range_max_N=5000.0)
        for start in range(0, x.size, block):
            detector.feed(x[start:start + block], start / fs)
        detector.flush()
        results.append([(h.number, round(h.t_s, 6), h.peak_N, h.verdict) for h in detector.hits])
    assert results[0] == results[1] == results[2]
    assert [r[3] for r in results[0]] == ["ok", "double hit", "overload"]
    assert results[0][0][2] == pytest.approx(900.0)
    assert detector.n_good == 1


def test_soak_tracker_band_and_timeout() -> None:
    tracker = SoakTracker(Soak(duration_s=10.0, settle_band_C=0.5, settle_time_s=5.0,
                               timeout_s=30.0), 40.0, 0.0)
    t = np.arange(1.0, 8.0)
    tracker.update(t, np.full(t.size, 39.8))
    assert not tracker.done  # in the band for 6 s but only 7 s elapsed
    tracker.update([9.0, 10.0], [41.0, 40.1])  # leaves the band at 9 s, back at 10 s
    assert not tracker.done and tracker.in_band_since_s == 10.0
    tracker.update([15.0], [40.2])
    assert tracker.done and not tracker.timed_out
    never = SoakTracker(Soak(duration_s=1.0, settle_band_C=0.1, settle_time_s=1.0,
                             timeout_s=30.0), 40.0, 0.0)
    never.update(np.arange(31.0), np.full(31, 30.0))
    assert never.timed_out and "soak timed out" in never.timeout_note()


def test_slow_writer_drops_with_gaps_bounded_queue_flat_memory(tmp_path: Path) -> None:
    """The writer is made slow: the source is never blocked, its queue stays within bounds,
    what was dropped is a gap event of exactly that many samples, memory does not grow."""
    fs, block, queue_items = 200_000.0, 20_000, 4  # 8 channels: 1.3 MB of float64 per read
    source = StreamingSource(block=block, fs=fs, n_signals=8, hits_every_s=10.0)
    memory = []

    def slow() -> None:  # slower than the source even when it takes the whole queue at once
        time.sleep(0.6)
        memory.append(tracemalloc.get_traced_memory()[0])

    tracemalloc.start()
    try:
        summary = Recorder([source], tmp_path / "slow.h5", queue_items=queue_items,
                           writer_hook=slow).record_free(2.0)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert summary.exit_status == "success", summary.reason
    assert summary.samples_lost > 0 and summary.max_queue_depth <= queue_items
    produced = 2.0 * fs * 8 * 8  # bytes the source made
    item = block * 8 * 8
    assert peak < (queue_items + 6) * item and peak < produced / 2
    late = memory[len(memory) // 2:]
    assert max(late) < (queue_items + 6) * item
    with open_session(tmp_path / "slow.h5") as s:
        run = s.runs[0]
        for name, signal in run.signals.items():
            x = signal[:]
            events = run.events()
            gaps = events[(events.kind == "gap") & (events.channel == name)]
            inside = ~gaps.note.str.contains("at the end of the run")
            assert gaps.value[inside].sum() == np.isnan(x).sum() > 0  # NaN where samples were lost
            assert (~inside).sum() <= 1  # and what the queue lost after the last block, counted
            assert all("recorder queue full" in note for note in gaps.note)
            if name == "disp_x":
                real = ~np.isnan(x)
                np.testing.assert_array_equal(x[real], (x[0] + np.arange(len(x)))[real])


def test_stop_ends_the_session_with_abort(tmp_path: Path) -> None:
    path = tmp_path / "abort.h5"
    plan = _plan(PLAN.replace("duration_s = 0.5", "duration_s = 500.0"))
    def stop_in_the_long_run(status) -> None:
        if status.run_kind == "vibration":
            threading.Timer(0.2, recorder.stop).start()

    recorder = Recorder([ProducingSource()], path, live=stop_in_the_long_run,
                        live_interval_s=0.05)
    summary = recorder.record_plan(plan)
    assert summary.exit_status == "abort" and summary.reason == "stopped by the operator"
    assert validate(path) == []
    with open_session(path) as s:
        assert s.attrs["exit_status"] == "abort"
        assert all("'abort': stopped by the operator" in w for w in s.warnings)
        last = s.runs[-1]
        assert last.kind == "vibration" and last.exit_status == "abort"
        assert 0 < len(last.signals["disp_x"]) < 500 * FS


def test_free_space_guard_stops_cleanly(tmp_path: Path, monkeypatch) -> None:
    import daq.recorder

    real = daq.recorder.shutil.disk_usage
    calls = {"n": 0}

    def shrinking(path):
        calls["n"] += 1
        usage = real(path)
        free = usage.free if calls["n"] < 3 else 50e6
        return type(usage)(usage.total, usage.used, int(free))

    monkeypatch.setattr(daq.recorder.shutil, "disk_usage", shrinking)
    path = tmp_path / "full.h5"
    summary = Recorder([StreamingSource()], path, min_free_bytes=100e6,
                       disk_check_interval_s=0.05).record_free(30.0)
    assert summary.exit_status == "fail"
    assert summary.reason.startswith("disk nearly full: 50 MB free on ")
    with open_session(path) as s:
        assert s.attrs["exit_status"] == "fail" and "disk nearly full" in s.attrs["reason"]
        assert s.runs[0].exit_status == "fail"
    with pytest.raises(DiskFullError, match="disk nearly full"):  # refused before it starts
        Recorder([StreamingSource()], tmp_path / "never.h5", min_free_bytes=100e6).record_free(1)
    assert not (tmp_path / "never.h5").exists()


def test_a_source_error_fails_the_session_with_its_reason(tmp_path: Path) -> None:
    path = tmp_path / "err.h5"
    source = StreamingSource(fail_after_blocks=3, armed_by_run=True)
    summary = Recorder([source], path).record_free(10.0)
    assert summary.exit_status == "fail"
    assert summary.reason == "source fake-streaming: OSError: device unplugged"
    with open_session(path) as s:
        assert s.attrs["reason"] == summary.reason
        assert len(s.runs[0].signals["disp_x"]) == 3 * 1000


def test_existing_output_is_refused_unless_overwrite(tmp_path: Path) -> None:
    path = tmp_path / "x.h5"
    path.write_bytes(b"precious")
    with pytest.raises(ConfigError, match="exists already; refusing to overwrite it"):
        Recorder([ProducingSource()], path).record_free(0.1)
    assert path.read_bytes() == b"precious"
    summary = Recorder([ProducingSource()], path, overwrite=True).record_free(0.1)
    assert summary.exit_status == "success"
    with open_session(path) as s:
        assert len(s.runs[0].signals["disp_x"]) == 0.1 * FS


def test_two_sources_fast_daq_and_a_slow_bus_that_takes_setpoints(tmp_path: Path) -> None:
    """Real hardware: a DAQ card for the fast channels, a CAN rig for temperatures and the
    heater setpoint; the operator is asked only for what neither accepts (the spindle)."""
    plan = _plan("""
[defaults.soak]
duration_s = 0.2
settle_band_C = 0.5
settle_time_s = 0.2
timeout_s = 30.0
[[defaults.runs]]
kind = "impact"
n_hits = 2
record_length_s = 0.2
trigger_level_N = 50.0
[[steps]]
setpoint_C = 30.0
""")
    asked = []
    slow = SlowSource()
    fast = StreamingSource(hits_every_s=0.25, with_series=False, armed_by_run=True)
    summary = Recorder([fast, slow], tmp_path / "two.h5",
                       prompt=lambda m, w: asked.append(m)).record_plan(plan)
    assert summary.exit_status == "success", summary.reason
    assert slow.setpoints == [30.0]
    assert asked == ["stop the spindle and press Enter", "strike the hammer: 2 hits"]
    with open_session(tmp_path / "two.h5") as s:
        soak, impact = s.runs
        t, v = s.series_arrays("temp_front")
        assert abs(v[t <= soak.t_end_s][-1] - 30.0) <= 0.5  # soaked on the bus's readings
        assert set(impact.signals) == {"hammer", "disp_x"} and len(impact.signals["hammer"]) > 0
        assert s.attrs["rig"]["sources"][1]["source"] == "fake-slow"


def test_a_source_of_slow_channels_only_records_series_and_marks_the_window(tmp_path: Path):
    class Noisy(SlowSource):  # a bus that reports an error frame now and then
        def read(self, timeout_s=0.1):
            out = super().read(timeout_s)
            out.events.append(SourceEvent(self.now_s(), "bus_error", note="error frame"))
            return out

    summary = Recorder([Noisy()], tmp_path / "slow-only.h5").record_free(0.5)
    assert summary.exit_status == "success" and summary.run_ids == []
    with open_session(tmp_path / "slow-only.h5") as s:
        assert s.run_ids == []  # the store makes no run without a signal
        events = s.events()
        markers = events[events.kind == "marker"]
        assert len(markers) == 2 and markers.t_s.iloc[1] - markers.t_s.iloc[0] >= 0.5
        assert (events.kind == "bus_error").sum() >= 5  # the source's events are all written
        t, _ = s.series_arrays("temp_front")
        assert len(t) >= 5 and t[-1] >= markers.t_s.iloc[0] + 0.45


def test_slow_readings_out_of_time_order_are_left_out_not_fatal(tmp_path: Path) -> None:
    class JumpingClock(SlowSource):
        reads = 0

        def now_s(self):  # the clock jumps back 10 s at the fourth read
            JumpingClock.reads += 1
            return super().now_s() - (10.0 if JumpingClock.reads == 4 else 0.0)

    summary = Recorder([JumpingClock()], tmp_path / "jump.h5").record_free(0.4)
    assert summary.exit_status == "success", summary.reason
    with open_session(tmp_path / "jump.h5") as s:
        t, _ = s.series_arrays("temp_front")
        assert np.all(np.diff(t) >= 0)
        markers = s.events()
        notes = markers[markers.channel == "temp_front"].note
        assert list(notes) == ["1 readings out of time order left out"]
