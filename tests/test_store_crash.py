"""Crash safety and live reading, with the writer in its own process (tests/store_writer_proc.py).

- SIGKILL at random moments: every committed block reads back exactly, nothing beyond the commit
  log is returned, at most the last 0.5 s is lost, and after `repair` the file validates;
- a reader process (this one) follows a writer process live;
- a full disk (RLIMIT_FSIZE, and a real tmpfs when it can be mounted) ends the session with exit
  status "fail" and a DiskFullError, with everything committed readable.
"""
from __future__ import annotations

import json
import resource
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from store_writer_proc import SIGNALS, expected

from daq import superblock
from daq.store import open_session, repair, validate

WRITER = Path(__file__).with_name("store_writer_proc.py")
N_KILL_TRIALS = 24
MAX_LOSS_S = 0.5


class _Writer:
    """The writer subprocess and a thread draining its stdout (so it never blocks on the pipe)."""

    def __init__(self, path: Path, mode: str, seed: int, reserve_bytes: int | None = None,
                 preexec_fn=None) -> None:
        cmd = [sys.executable, str(WRITER), str(path), mode, str(seed)]
        if reserve_bytes is not None:
            cmd.append(str(reserve_bytes))
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, preexec_fn=preexec_fn)  # noqa: PLW1509
        self.ready = threading.Event()
        self.rows = 0
        self.last_host_time_ns = 0
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._drain, daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        for line in self.proc.stdout:
            if line.startswith("commit "):
                _, rows, host = line.split()
                self.rows, self.last_host_time_ns = int(rows), int(host)
            elif line.startswith("ready"):
                self.ready.set()
            else:
                self.lines.append(line.strip())

    def kill(self) -> int:
        kill_ns = time.time_ns()
        self.proc.send_signal(signal.SIGKILL)
        self.finish()
        return kill_ns

    def finish(self, timeout: float = 60) -> int:
        self.proc.wait(timeout)
        self._thread.join(timeout)
        self.stderr = self.proc.stderr.read()
        return self.proc.returncode


def _raw_commit_ends(path: Path) -> dict[str, dict[str, tuple[int, int]]]:
    """Straight from HDF5, bypassing daq.store's reader: per run and signal (commit end,
    stored length). A file that HDF5 refuses (flags set) is read through the cleared view."""
    out: dict[str, dict[str, tuple[int, int]]] = {}
    with h5py.File(superblock.cleared_view(path), "r") as f:
        for run_id, g in f["runs"].items():
            ends: dict[str, int] = {}
            for row in g["commits"][()]:
                name = row["signal"].decode()
                ends[name] = max(ends.get(name, 0), int(row["first_sample"] + row["n_samples"]))
            out[run_id] = {name: (ends.get(name, 0), ds.shape[0])
                           for name, ds in g["signals"].items()}
    return out


def _check_committed(path: Path, reported_rows: int, kill_ns: int | None) -> int:
    """Every committed block is exact, nothing beyond the commit log, loss bound; total rows."""
    raw = _raw_commit_ends(path)
    total_rows, newest_ns = 0, 0
    with open_session(path) as s:
        assert s.run_ids == sorted(raw)
        for run in s.runs:
            rows = run.commits()
            total_rows += rows.size
            if rows.size:
                newest_ns = max(newest_ns, int(rows["host_time_ns"].max()))
            for i, spec in enumerate(SIGNALS):
                sig = run.signals[spec.name]
                committed, stored = raw[run.run_id][spec.name]
                assert committed <= stored, f"{run.run_id}/{spec.name}: commit without data"
                assert len(sig) == committed
                data = sig[:]
                assert data.tobytes() == expected(i, 0, committed, spec.dtype).tobytes()
                assert sig[committed:committed + 5000].size == 0
    # a row is committed before the writer says so: it may have committed one set more
    assert reported_rows <= total_rows <= reported_rows + len(SIGNALS)
    if kill_ns is not None and reported_rows:
        assert (kill_ns - newest_ns) / 1e9 <= MAX_LOSS_S
    return total_rows


@pytest.mark.parametrize("seed", range(N_KILL_TRIALS))
def test_sigkill_at_a_random_moment(tmp_path, seed):
    rng = np.random.default_rng(1000 + seed)
    path = tmp_path / "crash.h5"
    writer = _Writer(path, "kill", seed)
    if seed % 6 == 0:       # any moment at all, creation and the first run included
        time.sleep(rng.uniform(0.0, 0.8))
    else:
        assert writer.ready.wait(20), writer.proc.stderr.read()
        time.sleep(rng.uniform(0.05, 0.5))
    kill_ns = writer.kill()
    if not path.exists():   # killed before the file was renamed into place
        assert writer.rows == 0
        return
    # the crashed file as it is, before any repair: read-only, every committed block
    _check_committed(path, writer.rows, kill_ns)
    with open_session(path) as s:
        assert any("rig repair" in w for w in s.warnings)
    repair(path)
    _check_committed(path, writer.rows, kill_ns)
    assert validate(path) == []
    with open_session(path) as s:
        assert s.attrs["exit_status"] == "fail"
        assert all(run.exit_status in ("success", "fail") for run in s.runs)
    st = path.stat()          # the dead writer's reserve past the end was given back
    assert st.st_blocks * 512 - st.st_size < 64 << 10


def test_reader_follows_a_writer_process(tmp_path):
    path = tmp_path / "live.h5"
    writer = _Writer(path, "follow", 7)
    assert writer.ready.wait(20), writer.proc.stderr.read()
    seen: dict[tuple[str, str], int] = {}
    partial_views = 0
    deadline = time.monotonic() + 60
    with open_session(path, follow=True) as s:
        while True:
            for run in s.runs:
                for i, spec in enumerate(SIGNALS):
                    if spec.name not in run.signals:
                        continue
                    sig = run.signals[spec.name]
                    key, n = (run.run_id, spec.name), len(sig)
                    before = seen.get(key, 0)
                    assert n >= before
                    if n > before:
                        got = sig[before:n]
                        assert got.tobytes() == expected(i, before, n - before,
                                                         spec.dtype).tobytes()
                        partial_views += 1
                    seen[key] = n
            if "exit_status" in s.attrs:
                break
            assert time.monotonic() < deadline, "the writer never finished"
            time.sleep(0.02)
            s.refresh()
        assert s.attrs["exit_status"] == "success"
        assert s.run_ids == ["run-0001", "run-0002", "run-0003"]
    assert writer.finish() == 0, writer.stderr
    final = json.loads(writer.lines[-1].removeprefix("done "))
    assert {(r, n): v for r, lengths in final.items() for n, v in lengths.items()} == seen
    assert partial_views > 10, "the reader never saw the recording grow"


def _file_size_limit(limit_bytes: int):
    def preexec() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)   # EFBIG instead of death
    return preexec


def _check_full_disk_session(path: Path, writer: _Writer, *, status_written: bool) -> None:
    assert writer.finish() == 3, writer.stderr
    message = writer.lines[-1]
    assert message.startswith("diskfull ") and "disk full" in message
    assert not path.with_name(path.name + ".reserve").exists()
    with open_session(path) as s:   # readable as the writer left it, no repair needed
        if status_written:
            assert s.attrs["exit_status"] == "fail"
            assert "disk full" in s.attrs["reason"]
            assert s.runs[-1].exit_status == "fail"
        else:
            assert any("exit_status" in w for w in s.warnings)
    assert _check_committed(path, writer.rows, None) >= writer.rows > 0
    if status_written:
        assert validate(path) == []
    repair(path)
    _check_committed(path, writer.rows, None)
    assert validate(path) == []
    with open_session(path) as s:
        assert s.attrs["exit_status"] == "fail"


def test_file_size_limit_ends_the_session_cleanly(tmp_path):
    """The writer's reserve check stops before the limit: end attributes written, valid file."""
    path = tmp_path / "full.h5"
    writer = _Writer(path, "fill", 3, reserve_bytes=256 * 1024,
                     preexec_fn=_file_size_limit(3_000_000))
    _check_full_disk_session(path, writer, status_written=True)
    assert path.stat().st_size <= 3_000_000


def test_file_size_limit_hit_by_hdf5_itself(tmp_path):
    """No reserve: HDF5's own flush fails (EFBIG inside a RuntimeError) and no end attribute
    fits under the limit; the writer still raises DiskFullError, and every committed block is
    readable without repair."""
    path = tmp_path / "full.h5"
    writer = _Writer(path, "fill", 4, reserve_bytes=0, preexec_fn=_file_size_limit(3_000_000))
    _check_full_disk_session(path, writer, status_written=False)


def test_disk_filled_by_another_process(tmp_path):
    """A real ENOSPC on a small tmpfs, filled suddenly by someone else while recording: the
    writer's ballast file makes room for the end attributes."""
    mount = tmp_path / "mnt"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(mount)],
                          check=False, capture_output=True)
    if done.returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root); the RLIMIT_FSIZE tests remain")
    try:
        path = mount / "full.h5"
        writer = _Writer(path, "fill", 5, reserve_bytes=1 << 20)
        assert writer.ready.wait(20), writer.proc.stderr.read()
        time.sleep(0.05)
        with open(mount / "filler", "wb") as fh:
            try:
                while True:
                    fh.write(bytes(1 << 16))
                    fh.flush()
            except OSError:
                pass
        _check_full_disk_session(path, writer, status_written=True)
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False, capture_output=True)


def test_the_end_of_the_session_is_held_past_the_end_of_its_file(tmp_path):
    """While recording, the writer holds 1 MiB + reserve/4 of disk blocks past the end of the
    session file (fallocate, KEEP_SIZE: the size stays that of the HDF5 data) and tops it up as
    the file grows, so at least 1 MiB is held between checks; closing gives them back. No
    ballast file beside the session."""
    from daq.store import SessionWriter, SignalSpec, _libc_fallocate

    if _libc_fallocate() is None:
        pytest.skip("no fallocate here: the ballast file is the fallback")
    path = tmp_path / "tail.h5"

    def held() -> int:
        st = path.stat()
        return st.st_blocks * 512 - st.st_size

    with SessionWriter.create(path, rig={"name": "test"}, reserve_bytes=4 << 20) as w:
        assert held() >= 2 << 20
        assert not path.with_name(path.name + ".reserve").exists()
        run = w.begin_run("vibration", [SignalSpec("acc", "acceleration", "m/s^2", 25_600.0)],
                          t_start_s=0.0)
        for _ in range(40):                            # 40 x 256 KiB: the file grows 10 MiB
            run.append("acc", np.zeros(1 << 16, np.float32))
        assert path.stat().st_size > 10 << 20
        assert held() >= 1 << 20                       # topped up at every check
        run.end(t_end_s=1.0)
    assert held() < 64 << 10                           # given back
    assert validate(path) == []
