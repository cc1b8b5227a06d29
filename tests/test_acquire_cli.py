"""``rig acquire`` as a real process: killed, interrupted, given bad input."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from daq.store import open_session, repair, validate
from daq.superblock import clear_status_flags
from rig.cli import main
from rigsim.errors import BadFileError

PLAN = """
name = "kill-test"
[defaults.soak]
duration_s = 10.0
settle_band_C = 5.0
settle_time_s = 5.0
timeout_s = 600.0
[[defaults.runs]]
kind = "impact"
n_hits = 3
record_length_s = 0.25
hit_interval_s = 0.3
[[defaults.runs]]
kind = "vibration"
speed_rpm = 5000
duration_s = 0.4
[[steps]]
setpoint_C = 21.0
[[steps]]
setpoint_C = 23.0
"""
RIG = [sys.executable, "-m", "rig.cli"]


@pytest.fixture(scope="module")
def plan(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("plan") / "plan.toml"
    path.write_text(PLAN)
    return path


@pytest.fixture(scope="module")
def reference(plan: Path, tmp_path_factory) -> tuple[Path, float]:
    """The whole session, recorded to the end: what every killed recording must be a prefix of."""
    out = tmp_path_factory.mktemp("ref") / "ref.h5"
    process = _start(plan, out)
    _wait_for(out, process)
    created = time.monotonic()
    _, err = process.communicate(timeout=300)
    assert process.returncode == 0, err
    return out, time.monotonic() - created  # how long the file is being written


def _start(plan: Path, out: Path) -> subprocess.Popen:
    return subprocess.Popen(RIG + ["acquire", "--plan", str(plan), "--out", str(out), "--seed",
                                   "3", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _stored_lengths(path: Path) -> dict[tuple[str, str], int]:
    """What the signal datasets hold, committed or not, read with h5py itself from a copy whose
    superblock flags are cleared (the crashed writer left them set)."""
    copy = path.with_name(path.name + ".raw-copy")
    shutil.copyfile(path, copy)
    try:
        clear_status_flags(copy)
        with h5py.File(copy, "r") as raw:
            return {(run_id, name): raw[f"runs/{run_id}/signals/{name}"].shape[0]
                    for run_id in raw["runs"] for name in raw[f"runs/{run_id}/signals"]}
    finally:
        copy.unlink()


def _wait_for(path: Path, process: subprocess.Popen, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.01)


def test_sigkill_at_random_moments_keeps_every_committed_sample(plan, reference, tmp_path):
    ref_path, ref_seconds = reference
    rng = np.random.default_rng(20261212)
    checked_samples = killed_while_recording = 0
    with open_session(ref_path) as ref:
        ref_runs = {r.run_id: {n: s[:] for n, s in r.signals.items()} for r in ref.runs}
        ref_series = {n: ref.series_arrays(n) for n in ref.series_names}
    for trial in range(4):
        out = tmp_path / f"killed-{trial}.h5"
        process = _start(plan, out)
        _wait_for(out, process)
        time.sleep(float(rng.uniform(0.0, 0.9 * ref_seconds)))
        process.send_signal(signal.SIGKILL)
        process.communicate()
        assert process.returncode == -signal.SIGKILL
        if not out.exists():  # killed while the store was creating it: nothing was committed
            continue
        stored = _stored_lengths(out)
        try:
            session = open_session(out)
            repaired = False
        except BadFileError as exc:  # killed between runs, outside SWMR: repair() is the cure
            assert "rig repair" in str(exc)
            repair(out)
            session = open_session(out)
            repaired = True
        with session as s:
            if repaired:
                assert s.attrs["exit_status"] == "fail" and "repaired" in s.attrs["reason"]
                killed_while_recording += 1
            elif s.attrs.get("exit_status") == "success":
                pass  # it finished in the meantime (a loaded machine): compared all the same
            else:  # the recorder died: no exit status, and the reader warns
                assert "exit_status" not in s.attrs and s.warnings
                killed_while_recording += 1
            for run in s.runs:
                commits = run.commits()
                for name, sig in run.signals.items():
                    committed = int(commits["n_samples"][commits["signal"] == name.encode()].sum())
                    # nothing uncommitted is returned
                    assert len(sig) == committed <= stored[(run.run_id, name)]
                    x = sig[:]
                    assert x.size == committed
                    # every committed sample is the sample the full recording has there
                    np.testing.assert_array_equal(x, ref_runs[run.run_id][name][:x.size])
                    checked_samples += x.size
            for name in s.series_names:
                t, v = s.series_arrays(name)
                np.testing.assert_array_equal(t, ref_series[name][0][:t.size])
                np.testing.assert_array_equal(v, ref_series[name][1][:v.size])
    assert checked_samples > 0 and killed_while_recording >= 2


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_sigint_and_sigterm_end_with_abort_and_a_normal_file(plan, tmp_path, signum):
    out = tmp_path / "interrupted.h5"
    process = _start(plan, out)
    _wait_for(out, process)
    time.sleep(0.5)
    process.send_signal(signum)
    _, err = process.communicate(timeout=60)
    assert process.returncode == 130, err
    name = signal.Signals(signum).name
    assert f"aborted: interrupted by {name}" in err
    assert validate(out) == []
    with h5py.File(out, "r") as f:  # opens normally: the status flags were cleared
        assert f.attrs["exit_status"] == "abort"
        assert f.attrs["reason"] == f"interrupted by {name}"
    with open_session(out) as s:
        assert all("recorder died" not in w for w in s.warnings)


def _one_error_line(capsys, argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


def test_bad_input_is_one_clear_line(capsys, tmp_path, plan):
    out = str(tmp_path / "x.h5")
    bad_plan = tmp_path / "plan.toml"
    bad_plan.write_text(PLAN.replace("n_hits = 3", "hitz = 3"))
    line = _one_error_line(capsys, ["acquire", "--plan", str(bad_plan), "--out", out])
    assert line == f"error: {bad_plan}: defaults.runs[0]: unknown key 'hitz'"
    bad_rig = tmp_path / "rig.toml"
    bad_rig.write_text("this is = not = toml\n")
    line = _one_error_line(capsys, ["acquire", "--plan", str(plan), "--rig", str(bad_rig),
                                    "--out", out])
    assert str(bad_rig) in line
    line = _one_error_line(capsys, ["acquire", "--plan", str(plan), "--out", out,
                                    "--min-free-mb", "1e12"])
    assert line.startswith("error: disk nearly full: ") and " MB free on " in line
    assert not Path(out).exists()
    Path(out).write_bytes(b"keep me")
    line = _one_error_line(capsys, ["acquire", "--plan", str(plan), "--out", out])
    assert "exists already; refusing to overwrite it (give --overwrite)" in line
    assert Path(out).read_bytes() == b"keep me"
    line = _one_error_line(capsys, ["acquire", "--plan", str(plan), "--duration", "3", "--out",
                                    str(tmp_path / "y.h5")])
    assert line == "error: give --plan or --duration, not both"
    line = _one_error_line(capsys, ["acquire", "--source", "replay", "--out", str(tmp_path / "z.h5")])
    assert line == "error: --source replay needs --file SESSION.h5"
    line = _one_error_line(capsys, ["acquire", "--source", "can", "--interface", "virtual",
                                    "--file", "a.h5", "--out", str(tmp_path / "z.h5")])
    assert line == "error: --file does not apply to --source can"


def test_unreachable_device_is_one_clear_line(capsys, tmp_path, monkeypatch):
    config = tmp_path / "ni.toml"
    config.write_text('[task]\nsample_rate_Hz = 25600.0\n[[channels]]\nphysical = "Dev1/ai0"\n'
                      'name = "acc"\nrole = "acceleration"\nsensitivity = 0.01\nrange_min = -50.0\n'
                      'range_max = 50.0\n')
    monkeypatch.setitem(sys.modules, "nidaqmx", None)
    line = _one_error_line(capsys, ["acquire", "--source", "nidaqmx", "--ni-config", str(config),
                                    "--duration", "1", "--out", str(tmp_path / "n.h5")])
    assert line.startswith("error: the nidaqmx source needs the nidaqmx package")
    assert not (tmp_path / "n.h5").exists()


def test_free_recording_and_replay_through_the_cli(tmp_path, capsys):
    first = tmp_path / "free.h5"
    assert main(["acquire", "--duration", "0.5", "--out", str(first), "--seed", "1",
                 "--quiet"]) == 0
    assert "1 run(s)" in capsys.readouterr().out
    with open_session(first) as s:
        (run,) = s.runs
        assert run.kind == "soak"
        fs = run.signals["force"].sample_rate_Hz
        assert all(len(sig) == round(0.5 * fs) for sig in run.signals.values())
        original = {n: sig[:] for n, sig in run.signals.items()}
    copy = tmp_path / "copy.h5"
    assert main(["acquire", "--source", "replay", "--file", str(first), "--out", str(copy),
                 "--quiet"]) == 0
    with open_session(copy) as s:
        (run,) = s.runs
        for name, x in original.items():
            np.testing.assert_array_equal(run.signals[name][:], x)
        assert s.attrs["rig"]["replayed_from"] == str(first)


def test_acquire_help_lists_the_source_options():
    env = dict(os.environ, COLUMNS="200")
    done = subprocess.run(RIG + ["acquire", "--help"], capture_output=True, text=True, env=env,
                          timeout=60, check=True)
    for option in ("--plan", "--duration", "--rig", "--source", "--seed", "--realtime",
                   "--interface", "--channel", "--bitrate", "--bus-option", "--can-config"):
        assert option in done.stdout


def test_slow_writer_in_a_real_process(tmp_path):
    """The simulator at wall-clock pace and a writer made slow (test aid): the queue stays within
    its bound and every loss is a gap event (memory: tests/test_recorder.py, with far more data
    than the simulator makes in real time)."""
    out = tmp_path / "slow.h5"
    process = subprocess.Popen(RIG + ["acquire", "--duration", "3", "--realtime", "--out",
                                      str(out), "--quiet", "--queue-items", "2",
                                      "--test-writer-delay", "0.4"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stdout, stderr = process.communicate(timeout=120)
    assert process.returncode == 0, stderr
    assert "queue peak 2/2" in stdout
    with open_session(out) as s:
        run = s.runs[0]
        events = run.events()
        gaps = events[events.kind == "gap"]
        assert len(gaps) > 0 and all("recorder queue full" in n for n in gaps.note)
        for name, sig in run.signals.items():
            lost = gaps[gaps.channel == name]
            inside = ~lost.note.str.contains("at the end of the run")
            assert lost.value[inside].sum() == np.isnan(sig[:]).sum()


def test_a_full_disk_mid_session_is_one_line_and_a_valid_file(plan, tmp_path):
    """The file-size limit (RLIMIT_FSIZE) stands in for a full disk: the store stops before the
    last bytes are gone, the session closes with "fail", the command says so in one line."""
    import resource

    def small_disk() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (8_800_000, 8_800_000))

    out = tmp_path / "full.h5"
    done = subprocess.run(RIG + ["acquire", "--plan", str(plan), "--out", str(out), "--quiet",
                                 "--min-free-mb", "0"], preexec_fn=small_disk,
                          capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "disk full" in lines[0]
    assert validate(out) == []
    with open_session(out) as s:
        assert s.attrs["exit_status"] == "fail" and "disk full" in s.attrs["reason"]
