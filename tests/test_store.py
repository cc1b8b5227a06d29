"""Round trips of every part of the session-file contract (SCHEMA.md section 1)."""
from __future__ import annotations

import json
import math
import os
import re
import shutil
import uuid

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from daq.store import (
    CAN_FRAME_DTYPE,
    COMMIT_DTYPE,
    EVENT_DTYPE,
    FLAG_CLIPPED,
    FLAG_GAP_BEFORE,
    FLAG_OVERFLOW,
    FORMAT,
    FORMAT_VERSION,
    SeriesSpec,
    SessionWriter,
    SignalSpec,
    open_session,
    repair,
    validate,
)
from rigsim.errors import BadFileError, ConfigError, RigError
from rigsim.version import SOFTWARE

RIG = {"bearing": {"name": "B7007C", "balls": 18}, "sensors": ["hammer", "probe"]}
PLAN = {"steps": [{"setpoint_C": 30.0}]}
FORCE = SignalSpec("force", "hammer_force", "N", 51200.0, location="nose", direction="radial",
                   sensor="PCB 086C03 #123", sensitivity=0.00225, sensitivity_unit="V/N",
                   range_min=-2200.0, range_max=2200.0)
DISP = SignalSpec("disp_nose_x", "displacement", "m", 51200.0, location="nose", direction="x",
                  sensor="eddy #7", sensitivity=8000.0, sensitivity_unit="V/m",
                  range_min=-1e-3, range_max=1e-3, dtype="float64")
TEMP = SeriesSpec("T_front", "bearing_temperature", "degC", location="front_bearing",
                  sensor="type K", source="TEMP.front")
SPEED = SeriesSpec("speed", "spindle_speed", "rpm", source="DRIVE.speed")


def _frames(n: int) -> np.ndarray:
    frames = np.zeros(n, CAN_FRAME_DTYPE)
    frames["t_s"] = np.arange(n) * 0.01
    frames["arbitration_id"] = 0x18FF0000 + np.arange(n)
    frames["is_extended"] = 1
    frames["dlc"] = 8
    frames["data"][:, :8] = np.arange(8, dtype=np.uint8)
    return frames


@pytest.fixture
def session_path(tmp_path):
    """A complete session: two runs, series, events, CAN frames, truth."""
    path = tmp_path / "session.h5"
    rng = np.random.default_rng(1)
    force = rng.normal(size=5000).astype(np.float32)
    disp = rng.normal(size=3000) * 1e-6
    with SessionWriter.create(path, rig=RIG, plan=PLAN, series=[TEMP, SPEED],
                              can_dbc="VERSION \"1\"", t0_ns=1_797_000_000_000_000_000) as w:
        run = w.begin_run("impact", [FORCE, DISP], t_start_s=10.0,
                          t_first_s={"force": 10.0, "disp_nose_x": 10.5}, step=0,
                          setpoint_temperature_C=30.0, speed_rpm=0.0, preload_N=300.0,
                          label="first impact")
        assert run.append("force", force[:1000], host_time_ns=123) == 0
        assert run.append("force", force[1000:2500], flags=FLAG_CLIPPED) == 1000
        firsts = run.append_many({"force": force[2500:], "disp_nose_x": disp},
                                 flags={"disp_nose_x": FLAG_GAP_BEFORE | FLAG_OVERFLOW})
        assert firsts == {"force": 2500, "disp_nose_x": 0}
        run.append_event(10.2, "hit", channel="force", value=512.5, note="first hit")
        w.append_series("T_front", [10.0, 10.5], [29.9, 30.1])
        w.append_series("speed", [10.0], [0.0])
        w.append_can_frames(_frames(5))
        run.end(t_end_s=11.0)
        w.write_truth("run-0001", {"preload_N": 310.0, "natural_frequency_Hz": 812.4})
        w.append_event(11.5, "setpoint", value=40.0, note="next step")
        run2 = w.begin_run("vibration", [DISP], t_start_s=12.0, speed_rpm=5000.0)
        run2.append("disp_nose_x", disp[:100])
        run2.end(t_end_s=12.1, exit_status="abort", reason="operator stopped")
    return path, force, disp


def test_file_attributes_round_trip(session_path):
    path, _, _ = session_path
    with open_session(path) as s:
        a = s.attrs
        assert a["format"] == FORMAT and a["format_version"] == FORMAT_VERSION == 1
        assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z", a["created_utc"])
        assert a["t0_ns"] == 1_797_000_000_000_000_000
        assert a["software"] == SOFTWARE
        assert a["rig"] == RIG and a["plan"] == PLAN
        assert a["bearing"] == "B7007C"
        uuid.UUID(a["session_uuid"])
        assert a["exit_status"] == "success" and "reason" not in a
        assert s.warnings == ["run-0002 ended with exit_status 'abort': operator stopped"]
    with h5py.File(path, "r") as f:   # the types on disk, as the contract says
        assert f.attrs["format_version"].dtype == np.int64
        assert f.attrs["t0_ns"].dtype == np.int64
        assert isinstance(f.attrs["rig"], str) and json.loads(f.attrs["rig"]) == RIG


def test_runs_and_signals_round_trip(session_path):
    path, force, disp = session_path
    with open_session(path) as s:
        assert s.run_ids == ["run-0001", "run-0002"]
        run = s.run("run-0001")
        assert (run.kind, run.t_start_s, run.t_end_s, run.step) == ("impact", 10.0, 11.0, 0)
        assert (run.setpoint_temperature_C, run.speed_rpm, run.preload_N) == (30.0, 0.0, 300.0)
        assert run.label == "first impact" and run.exit_status == "success"
        f = run.signals["force"]
        assert (f.role, f.unit, f.sample_rate_Hz, f.t_first_s) == ("hammer_force", "N", 51200.0,
                                                                   10.0)
        assert (f.location, f.direction, f.sensor) == ("nose", "radial", "PCB 086C03 #123")
        assert (f.sensitivity, f.sensitivity_unit) == (0.00225, "V/N")
        assert (f.range_min, f.range_max) == (-2200.0, 2200.0)
        assert len(f) == 5000
        np.testing.assert_array_equal(f[:], force)
        assert f[:].dtype == np.float32
        np.testing.assert_array_equal(f[4990:6000], force[4990:])   # stops at the end
        np.testing.assert_array_equal(f[-3:], force[-3:])
        np.testing.assert_array_equal(f[10:2:-3], force[10:2:-3])
        np.testing.assert_array_equal(f[::7], force[::7])
        assert f[7] == force[7] and f[-1] == force[-1]
        with pytest.raises(IndexError):
            f[5000]
        np.testing.assert_allclose(f.times(0, 3), 10.0 + np.arange(3) / 51200.0)
        assert f.times(4999, 10**9).size == 1
        pieces = list(f.iter_chunks(1200))
        assert [p[0] for p in pieces] == [0, 1200, 2400, 3600, 4800]
        np.testing.assert_array_equal(np.concatenate([p[1] for p in pieces]), force)
        assert f.flags_in(0, 1000) == 0
        assert f.flags_in(999, 1001) == FLAG_CLIPPED
        d = run.signals["disp_nose_x"]
        assert d[:].dtype == np.float64 and d.t_first_s == 10.5
        np.testing.assert_array_equal(d[:], disp)
        assert d.flags_in(0, 1) == FLAG_GAP_BEFORE | FLAG_OVERFLOW
        assert [sig.name for sig in run.signals_by_role("displacement")] == ["disp_nose_x"]
        assert run.signals_by_role("acceleration") == []
        run2 = s.runs[1]
        assert run2.kind == "vibration" and run2.speed_rpm == 5000.0 and run2.step == -1
        assert math.isnan(run2.setpoint_temperature_C) and math.isnan(run2.preload_N)
        assert run2.exit_status == "abort" and run2.reason == "operator stopped"
        with pytest.raises(ConfigError):
            s.run("run-0009")


def test_commit_log_round_trip(session_path):
    path, _, _ = session_path
    with open_session(path) as s:
        rows = s.run("run-0001").commits()
    assert rows.dtype == COMMIT_DTYPE
    assert [r.decode() for r in rows["signal"]] == ["force", "force", "force", "disp_nose_x"]
    assert rows["first_sample"].tolist() == [0, 1000, 2500, 0]
    assert rows["n_samples"].tolist() == [1000, 1500, 2500, 3000]
    assert rows["host_time_ns"][0] == 123
    assert rows["flags"].tolist() == [0, FLAG_CLIPPED, 0, FLAG_GAP_BEFORE | FLAG_OVERFLOW]
    with h5py.File(path, "r") as f:   # the dtype on disk is the contract's
        assert f["runs/run-0001/commits"].dtype == COMMIT_DTYPE
        assert f["runs/run-0001/events"].dtype == EVENT_DTYPE
        assert f["events"].dtype == EVENT_DTYPE
        assert f["can/frames"].dtype == CAN_FRAME_DTYPE
        ds = f["runs/run-0001/signals/force"]
        assert ds.maxshape == (None,) and ds.chunks is not None and ds.compression is None


def test_series_events_can_truth_round_trip(session_path):
    path, _, _ = session_path
    with open_session(path) as s:
        assert s.series_names == ["T_front", "speed"]
        df = s.series("T_front")
        assert df["t_s"].tolist() == [10.0, 10.5] and df["value"].tolist() == [29.9, 30.1]
        assert df.attrs["role"] == "bearing_temperature" and df.attrs["unit"] == "degC"
        assert df.attrs["source"] == "TEMP.front" and df.attrs["location"] == "front_bearing"
        t, v = s.series_arrays("speed")
        assert t.tolist() == [10.0] and v.tolist() == [0.0]
        assert s.series_by_role("spindle_speed") == ["speed"]
        ev = s.run("run-0001").events()
        assert ev.to_dict("records") == [{"t_s": 10.2, "kind": "hit", "channel": "force",
                                          "value": 512.5, "note": "first hit"}]
        sev = s.events()
        assert sev["kind"].tolist() == ["setpoint"] and sev["value"].tolist() == [40.0]
        raw = s.events_array()
        assert raw.dtype == EVENT_DTYPE and raw["note"].tolist() == [b"next step"]
        assert s.run("run-0001").events_array()["value"].tolist() == [512.5]
        assert s.run("run-0002").events().empty
        frames = s.can_frames()
        np.testing.assert_array_equal(frames, _frames(5))
        assert s.can_dbc == "VERSION \"1\""
        assert s.truth("run-0001") == {"preload_N": 310.0, "natural_frequency_Hz": 812.4}
        assert s.truth("run-0002") is None


def test_complete_session_validates(session_path):
    assert validate(session_path[0]) == []
    assert repair(session_path[0]) == []      # nothing needed, nothing written


def test_long_strings_are_truncated_not_fatal(tmp_path):
    path = tmp_path / "s.h5"
    with SessionWriter.create(path, rig={}) as w:
        run = w.begin_run("soak", [FORCE], t_start_s=0.0)
        run.append_event(0.1, "marker", channel="c" * 50, note="é" * 100)  # 2 bytes each
        run.end(t_end_s=1.0)
    with open_session(path) as s:
        row = s.run("run-0001").events().iloc[0]
    assert row["channel"] == "c" * 32
    assert row["note"] == "é" * 40     # 80 bytes, no character split


def test_context_manager_statuses(tmp_path):
    with pytest.raises(ValueError), SessionWriter.create(tmp_path / "f.h5", rig={}) as w:
        run = w.begin_run("impact", [FORCE], t_start_s=0.0)
        run.append("force", np.ones(100))
        raise ValueError("sensor fell off")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.h5"]   # no ballast, no temp file
    with open_session(tmp_path / "f.h5") as s:
        assert s.attrs["exit_status"] == "fail"
        assert "sensor fell off" in s.attrs["reason"]
        assert s.runs[0].exit_status == "fail"
        assert s.runs[0].t_end_s == pytest.approx(100 / 51200.0)
    with pytest.raises(KeyboardInterrupt), SessionWriter.create(tmp_path / "a.h5", rig={}):
        raise KeyboardInterrupt
    with open_session(tmp_path / "a.h5") as s:
        assert s.attrs["exit_status"] == "abort"


def test_writer_rejects_contract_violations(tmp_path):
    with SessionWriter.create(tmp_path / "s.h5", rig={}, series=[TEMP]) as w:
        with pytest.raises(ConfigError, match="role"):
            w.begin_run("impact", [SignalSpec("x", "force", "N", 1000.0)], t_start_s=0.0)
        with pytest.raises(ConfigError, match="unit"):
            w.begin_run("impact", [SignalSpec("x", "hammer_force", "V", 1000.0)], t_start_s=0)
        with pytest.raises(ConfigError, match="kind"):
            w.begin_run("sweep", [FORCE], t_start_s=0.0)
        with pytest.raises(ConfigError, match="non-decreasing"):
            w.append_series("T_front", [2.0, 1.0], [1.0, 1.0])
        with pytest.raises(ConfigError, match="event kind"):
            w.append_event(0.0, "explosion")
        run = w.begin_run("impact", [FORCE], t_start_s=0.0)
        with pytest.raises(ConfigError, match="still open"):
            w.begin_run("impact", [FORCE], t_start_s=0.0)
        with pytest.raises(ConfigError, match="between runs"):
            w.write_truth("run-0001", {})
        with pytest.raises(ConfigError, match="no signal"):
            run.append("nope", np.ones(3))
        run.end(t_end_s=0.0)
        with pytest.raises(RigError, match="has ended"):
            run.append("force", np.ones(3))
    with pytest.raises(BadFileError, match="exists already"):
        SessionWriter.create(tmp_path / "s.h5", rig={})


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(sizes=st.lists(st.integers(min_value=0, max_value=3000), min_size=1, max_size=12),
       seed=st.integers(0, 2**32 - 1), swmr=st.booleans())
def test_random_block_sizes_read_back_bit_exact(tmp_path_factory, sizes, seed, swmr):
    path = tmp_path_factory.mktemp("h") / "s.h5"
    rng = np.random.default_rng(seed)
    blocks32 = [rng.standard_normal(n).astype(np.float32) for n in sizes]
    blocks64 = [rng.standard_normal(n // 2 + 1) for n in sizes]
    with SessionWriter.create(path, rig={}, swmr=swmr) as w:
        run = w.begin_run("vibration", [FORCE, DISP], t_start_s=0.0, chunk_samples=1000)
        for b32, b64 in zip(blocks32, blocks64):
            run.append_many({"force": b32, "disp_nose_x": b64})
        run.end(t_end_s=1.0)
    with open_session(path) as s:
        run = s.run("run-0001")
        got32, got64 = run.signals["force"][:], run.signals["disp_nose_x"][:]
    assert got32.tobytes() == np.concatenate(blocks32).tobytes()
    assert got64.tobytes() == np.concatenate(blocks64).tobytes()
    assert validate(path) == []


def test_iter_chunks_into_one_buffer(session_path):
    """``iter_chunks(n, out=buf)``: the same samples as the new-array pieces, each a view of
    ``buf``; another dtype is converted; a buffer that cannot hold a piece is refused."""
    path, force, _ = session_path
    with open_session(path) as s:
        f = s.run("run-0001").signals["force"]
        buf = np.empty(1200, np.float32)
        pieces = [(a, x.copy(), np.shares_memory(x, buf)) for a, x in f.iter_chunks(1200, out=buf)]
        assert [p[0] for p in pieces] == [0, 1200, 2400, 3600, 4800]
        assert all(p[2] for p in pieces) and pieces[-1][1].size == 200
        assert np.concatenate([p[1] for p in pieces]).tobytes() == force.tobytes()
        wide = np.empty(1000)
        got = np.concatenate([x.copy() for _, x in f.iter_chunks(999, out=wide)])
        assert got.dtype == np.float64 and np.array_equal(got, force.astype(np.float64))
        for bad in (np.empty(1199, np.float32), np.empty((2, 1200), np.float32),
                    np.empty(2400, np.float32)[::2]):
            with pytest.raises(ConfigError, match="out must be"):
                next(f.iter_chunks(1200, out=bad))


def test_phantom_block_beyond_commit_log(session_path):
    """A hand-made file: a block of zeros after the last committed one (what a crash leaves)."""
    path, force, _ = session_path
    with h5py.File(path, "r+") as f:
        ds = f["runs/run-0001/signals/force"]
        ds.resize((6000,))
        ds[5000:] = 0.0
    with open_session(path) as s:
        sig = s.run("run-0001").signals["force"]
        assert len(sig) == 5000
        np.testing.assert_array_equal(sig[:], force)
        assert sig[5000:6000].size == 0
        assert sig.times(0, None).size == 5000
        assert sum(len(c) for _, c in sig.iter_chunks(999)) == 5000
        assert sum(len(c) for _, c in sig.iter_chunks(999, out=np.empty(999, sig[:0].dtype))) == 5000
        assert any("1000 samples beyond the commit log" in w for w in s.warnings)
    problems = validate(path)
    assert len(problems) == 1 and problems[0].startswith("/runs/run-0001/signals/force: 6000")
    actions = repair(path)
    assert any("truncated from 6000 to 5000" in a for a in actions)
    assert validate(path) == []
    with h5py.File(path, "r") as f:
        assert f["runs/run-0001/signals/force"].shape == (5000,)
        log = json.loads(f.attrs["repair_log"])
        assert log[0]["actions"] == actions


def test_truth_group_without_runs_is_repaired(session_path):
    """A writer killed inside write_truth, between creating /truth and /truth/runs (seen once in
    the SIGKILL trials): validate names it, repair adds the empty group and says so."""
    path = session_path[0]
    with h5py.File(path, "r+") as f:
        if "truth" in f:
            del f["truth"]
        f.create_group("truth")
    assert validate(path) == ["/truth/runs: missing"]
    actions = repair(path)
    assert actions == ["/truth: no runs group (the writer died creating it); created it empty"]
    assert validate(path) == []
    with open_session(path) as s:
        assert s.truth("run-0001") is None


def test_repair_leaves_other_hdf5_files_alone(tmp_path):
    path, copy = tmp_path / "other.h5", tmp_path / "other-open.h5"
    with h5py.File(path, "w", libver="latest") as f:
        f["x"] = np.arange(4)
        f.flush()
        shutil.copy(path, copy)               # flags set, like a crashed file
    raw = copy.read_bytes()
    with pytest.raises(BadFileError, match="not a rig session"):
        repair(copy)
    assert copy.read_bytes() == raw


def test_newer_format_version_is_refused(session_path):
    path = session_path[0]
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = np.int64(2)
    with pytest.raises(BadFileError, match="format_version 2 is newer"):
        open_session(path)
    with pytest.raises(BadFileError, match="format_version 2"):
        validate(path)


def test_validate_lists_every_violation_with_its_path(session_path):
    path = session_path[0]
    with h5py.File(path, "r+") as f:
        del f.attrs["session_uuid"]
        f.attrs["created_utc"] = "yesterday"
        f.attrs["t0_ns"] = 1.5                                  # float, not int
        f.attrs["exit_status"] = "crashed"
        f["runs/run-0001"].attrs["kind"] = "sweep"
        f["runs/run-0001"].attrs["step"] = np.float64(1.0)      # float, not int
        f["runs/run-0001/signals/force"].attrs["unit"] = "V"
        f["runs/run-0001/signals/force"].attrs["sample_rate_Hz"] = -1.0
        commits = f["runs/run-0001/commits"]
        rows = commits[()]
        rows[1]["first_sample"] = 900                            # overlaps block 0
        rows[2]["first_sample"] = 2600                           # a hole without the gap flag
        rows[3]["signal"] = b"ghost"
        commits[...] = rows
        f["runs"].move("run-0002", "run-0005")
        f["series/T_front/value"].resize((1,))
        ev = f["events"][()]
        ev["kind"][0] = b"explosion"
        f["events"][...] = ev
    problems = validate(path)
    expected = [
        "/: attribute 'session_uuid' missing",
        "/: attribute 't0_ns' should be int",
        "/: created_utc 'yesterday' is not ISO 8601",
        "/: exit_status 'crashed' is not one of",
        "/runs/run-0001: attribute 'step' should be int",
        "/runs/run-0001: kind 'sweep' is not one of",
        "/runs/run-0001/signals/force: unit 'V' is not one of",
        "/runs/run-0001/signals/force: sample_rate_Hz -1.0 is not a positive number",
        "/runs/run-0001/commits[1]: block of force overlaps the previous block",
        "/runs/run-0001/commits[2]: block of force starts after a hole",
        "/runs/run-0001/commits[3]: names signal 'ghost'",
        "/runs/run-0005: run ids must be run-0001, run-0002, ... in order",
        "/series/T_front: t_s has 2 samples, value 1",
        "/events[0]: kind 'explosion' is not one of",
    ]
    for text in expected:
        assert any(p.startswith(text) for p in problems), (text, problems)
    assert all(p.startswith("/") for p in problems)


def test_file_left_open_outside_swmr_is_read_without_repair(session_path, tmp_path):
    """A writer stopped between runs (open for write, not SWMR): HDF5 refuses every open; the
    reader reads it through a cleared copy of the superblock, writing nothing."""
    path, force, _ = session_path
    copy = tmp_path / "left-open.h5"
    with h5py.File(path, "r+") as f:
        f.flush()
        shutil.copy(path, copy)
    raw = copy.read_bytes()
    for swmr in (False, True):
        with pytest.raises(OSError):
            h5py.File(copy, "r", swmr=swmr)
    with open_session(copy) as s:
        np.testing.assert_array_equal(s.run("run-0001").signals["force"][:], force)
        assert any("rig repair" in w for w in s.warnings)
    assert copy.read_bytes() == raw
    assert validate(copy)[0].startswith("/: superblock status flags set")
    assert repair(copy)[0].startswith("/: cleared superblock status flags 0x01")
    assert validate(copy) == []


def test_signals_are_lazy(session_path, monkeypatch):
    """Opening, len(), times() and the attributes read no samples; slicing reads only the slice
    (straight from its chunks in the file: the bytes of the slice and no more)."""
    path, force, _ = session_path
    reads: list[tuple[str, object]] = []
    original = h5py.Dataset.__getitem__
    raw_bytes: list[int] = []
    original_preadv = os.preadv

    def spy(self, key, *args, **kwargs):
        reads.append((self.name, key))
        return original(self, key, *args, **kwargs)

    def spy_preadv(fd, buffers, offset, *args):
        raw_bytes.append(sum(memoryview(b).nbytes for b in buffers))
        return original_preadv(fd, buffers, offset, *args)

    monkeypatch.setattr(h5py.Dataset, "__getitem__", spy)
    monkeypatch.setattr(os, "preadv", spy_preadv)
    with open_session(path) as s:
        sig = s.run("run-0001").signals["force"]
        assert len(sig) == 5000 and sig.times(0, 10).size == 10 and sig.unit == "N"
        assert not [r for r in reads if "/signals/" in r[0]] and not raw_bytes
        np.testing.assert_array_equal(sig[100:200], force[100:200])
    assert not [key for name, key in reads if "/signals/" in name]
    assert sum(raw_bytes) == 100 * 4


ACC = SignalSpec("acc", "acceleration", "m/s^2", 51200.0, location="front_bearing")


def _interleaved_session(path, n_blocks: int = 12, block: int = 2500, seed: int = 3):
    """Two float32 signals appended block by block: their chunks interleave in the file."""
    rng = np.random.default_rng(seed)
    force = rng.standard_normal(n_blocks * block).astype(np.float32)
    acc = rng.standard_normal(n_blocks * block).astype(np.float32)
    with SessionWriter.create(path, rig={}) as w:
        run = w.begin_run("vibration", [FORCE, ACC], t_start_s=0.0, chunk_samples=1000)
        for i in range(n_blocks):
            run.append_many({"force": force[i * block:(i + 1) * block],
                             "acc": acc[i * block:(i + 1) * block]})
        run.end(t_end_s=1.0)
    return force, acc


def test_bulk_reads_come_straight_from_the_chunks_in_the_file(tmp_path, monkeypatch):
    """Slices and iter_chunks(out=) of raw float32 chunks are read with os.preadv, a call per
    run of chunks lying one after the other, and give the same bytes as HDF5, wherever a read
    starts and ends."""
    path = tmp_path / "s.h5"
    force, acc = _interleaved_session(path)
    calls: list[int] = []
    original_preadv = os.preadv

    def spy_preadv(fd, buffers, offset, *args):
        calls.append(offset)
        return original_preadv(fd, buffers, offset, *args)

    monkeypatch.setattr(os, "preadv", spy_preadv)
    rng = np.random.default_rng(0)
    with open_session(path) as s, h5py.File(path, "r", locking=False) as f:
        for name, expected in (("force", force), ("acc", acc)):
            sig = s.run("run-0001").signals[name]
            assert sig[:].tobytes() == expected.tobytes()
            assert sig._chunks._run_first.size > 1      # the chunks do interleave
            for n in (777, 1000, 4096, 30_000):
                buf = np.empty(n, np.float32)
                got = np.concatenate([x.copy() for _, x in sig.iter_chunks(n, out=buf)])
                assert got.tobytes() == expected.tobytes()
            for _ in range(40):
                a = int(rng.integers(0, expected.size - 1))
                b = int(rng.integers(a + 1, expected.size + 1))
                assert sig[a:b].tobytes() == f[f"runs/run-0001/signals/{name}"][a:b].tobytes()
    assert calls, "os.preadv was never called: the reads went through HDF5"


@pytest.mark.parametrize("listed", [2, 1 << 16])   # chunks listed by HDF5 per packing
def test_chunk_reader_leaves_to_hdf5_what_is_not_raw_chunks(tmp_path, monkeypatch, listed):
    """A filter, another byte order or dtype, a chunk never written, no descriptor: the reader
    declines (HDF5 reads those); raw chunks it reads exactly, from any sample on."""
    from daq.store import _ChunkReader

    monkeypatch.setattr(_ChunkReader, "_LISTED", listed)

    path = tmp_path / "plain.h5"
    x = np.arange(5000, dtype=np.float32)
    with h5py.File(path, "w") as f:
        f.create_dataset("gzip", data=x, chunks=(1000,), compression="gzip")
        f.create_dataset("big_endian", data=x.astype(">f4"), chunks=(1000,))
        f.create_dataset("raw", data=x, chunks=(1000,))
        sparse = f.create_dataset("sparse", shape=(5000,), dtype="<f4", chunks=(1000,))
        sparse[:1000] = x[:1000]
        sparse[3000:4000] = x[3000:4000]
    fd = os.open(path, os.O_RDONLY)
    try:
        with h5py.File(path, "r") as f:
            view = np.empty(2000, np.float32)
            assert not _ChunkReader(f["gzip"], fd, np.float32).read_into(0, view)
            assert not _ChunkReader(f["big_endian"], fd, np.float32).read_into(0, view)
            assert not _ChunkReader(f["raw"], fd, np.float64).read_into(0, np.empty(2000))
            assert not _ChunkReader(f["raw"], None, np.float32).read_into(0, view)
            sparse = _ChunkReader(f["sparse"], fd, np.float32)
            assert not sparse.read_into(500, view)        # chunk 1 was never written
            assert not sparse.read_into(2500, view)       # nor chunk 2
            assert not sparse.read_into(4500, view[:500])  # nor chunk 4
            assert sparse.read_into(3000, view[:1000]) and np.array_equal(view[:1000], x[3000:4000])
            assert sparse.read_into(0, view[:1000]) and np.array_equal(view[:1000], x[:1000])
            raw = _ChunkReader(f["raw"], fd, np.float32)
            assert raw.read_into(1234, view) and np.array_equal(view, x[1234:3234])
            assert raw.read_into(4999, view[:1]) and view[0] == 4999
    finally:
        os.close(fd)


def test_a_file_cut_short_under_the_reader_is_a_clear_error(tmp_path):
    path = tmp_path / "s.h5"
    force, _ = _interleaved_session(path)
    with open_session(path) as s:
        sig = s.run("run-0001").signals["force"]
        assert sig[:10].tobytes() == force[:10].tobytes()
        os.truncate(path, path.stat().st_size // 4)      # another program cuts the file
        with pytest.raises(BadFileError, match="cannot read run-0001/signals/force"):
            sig[:]


def test_a_growing_session_is_read_straight_from_its_chunks_after_refresh(tmp_path):
    """Follow mode: the chunk map grows with the record (a writer in this process, SWMR)."""
    path = tmp_path / "live.h5"
    rng = np.random.default_rng(5)
    data = rng.standard_normal(20_000).astype(np.float32)
    with SessionWriter.create(path, rig={}) as w:
        run = w.begin_run("vibration", [ACC], t_start_s=0.0, chunk_samples=1000)
        run.append("acc", data[:7_500])
        with open_session(path, follow=True) as s:
            assert s.run("run-0001").signals["acc"][:].tobytes() == data[:7_500].tobytes()
            run.append("acc", data[7_500:])
            assert s.refresh()
            sig = s.run("run-0001").signals["acc"]
            assert len(sig) == data.size and sig[:].tobytes() == data.tobytes()
        run.end(t_end_s=1.0)
