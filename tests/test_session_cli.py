"""`rig inspect`, `rig validate`, `rig repair` through rig.cli.main, bad input included."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from daq.store import SessionWriter, open_session
from rig import cli
from store_writer_proc import SIGNALS, expected
from test_store import DISP, FORCE, TEMP

WRITER = Path(__file__).with_name("store_writer_proc.py")


@pytest.fixture
def session(tmp_path) -> Path:
    path = tmp_path / "good.h5"
    with SessionWriter.create(path, rig={"name": "test"}, series=[TEMP]) as w:
        run = w.begin_run("impact", [FORCE, DISP], t_start_s=0.0, step=2,
                          setpoint_temperature_C=40.0)
        run.append_many({"force": np.ones(51200), "disp_nose_x": np.zeros(25600)})
        run.append_event(0.2, "hit", channel="force", value=300.0)
        run.append_event(0.7, "hit", channel="force", value=310.0)
        w.append_series("T_front", [0.0, 0.5], [39.5, 40.1])
        run.end(t_end_s=1.0)
    return path


def _crashed(tmp_path: Path) -> Path:
    """A session whose writer was SIGKILLed while recording."""
    path = tmp_path / "crashed.h5"
    proc = subprocess.Popen([sys.executable, str(WRITER), str(path), "fill", "11"],
                            stdout=subprocess.PIPE, text=True)
    while not proc.stdout.readline().startswith("commit "):
        pass
    time.sleep(0.1)
    proc.kill()
    proc.wait()
    proc.stdout.close()
    return path


def test_inspect_summary(session, capsys):
    assert cli.main(["inspect", str(session)]) == 0
    out = capsys.readouterr().out
    for text in ("rig-session version 1", "run-0001", "impact", "40.0", "force",
                 "hammer_force", "51200", "T_front", "hit", "success"):
        assert text in out, text


def test_validate_good_and_bad(session, capsys):
    assert cli.main(["validate", str(session)]) == 0
    assert "valid" in capsys.readouterr().out
    with h5py.File(session, "r+") as f:   # three violations by hand
        f["runs/run-0001/signals/force"].attrs["role"] = "force"
        del f["runs/run-0001"].attrs["kind"]
        f["series/T_front/t_s"][0] = 5.0
    assert cli.main(["validate", str(session)]) == 2
    captured = capsys.readouterr()
    out = captured.out
    assert "/runs/run-0001/signals/force: role 'force' is not one of" in out
    assert "/runs/run-0001: attribute 'kind' missing" in out
    assert "/series/T_front/t_s: decreases at index 1" in out
    assert "3 problems" in captured.err


def test_repair_crashed_file_then_inspect(tmp_path, capsys):
    path = _crashed(tmp_path)
    assert cli.main(["validate", str(path)]) == 2
    capsys.readouterr()
    assert cli.main(["repair", str(path)]) == 0
    out = capsys.readouterr().out
    assert "cleared superblock status flags" in out and "repaired" in out
    assert "set 'fail' (recorder died; repaired)" in out
    assert cli.main(["validate", str(path)]) == 0
    assert cli.main(["repair", str(path)]) == 0
    assert "nothing to repair" in capsys.readouterr().out
    assert cli.main(["inspect", str(path)]) == 0
    assert "recorder died; repaired" in capsys.readouterr().out
    with open_session(path) as s:
        sig = s.runs[0].signals["force"]
        assert sig[:].tobytes() == expected(0, 0, len(sig)).tobytes()


def test_inspect_follow_ends_with_the_recording(tmp_path, capsys):
    path = tmp_path / "live.h5"
    proc = subprocess.Popen([sys.executable, str(WRITER), str(path), "follow", "3"],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    assert cli.main(["inspect", "--follow", "--interval", "0.1", str(path)]) == 0
    out = capsys.readouterr().out
    proc.communicate(timeout=30)
    assert "exit status success" in out
    assert SIGNALS[0].name in out and "run-0003" in out


def _bad_inputs(tmp_path: Path, good: Path) -> dict[str, tuple[Path, str]]:
    (tmp_path / "a_dir").mkdir()
    (tmp_path / "text.h5").write_text("not an HDF5 file at all\n")
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f["x"] = np.arange(3)
    half = tmp_path / "half.h5"
    half.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    newer = tmp_path / "newer.h5"
    newer.write_bytes(good.read_bytes())
    with h5py.File(newer, "r+") as f:
        f.attrs["format_version"] = np.int64(7)
    return {"missing": (tmp_path / "nope.h5", "no such file"),
            "directory": (tmp_path / "a_dir", "is a directory"),
            "not hdf5": (tmp_path / "text.h5", "not an HDF5 file"),
            "not a session": (tmp_path / "other.h5", "not a rig session"),
            "truncated": (half, "truncated"),
            "newer version": (newer, "format_version 7 is newer")}


@pytest.mark.parametrize("command", ["inspect", "validate", "repair"])
def test_bad_input_is_one_line_exit_2(tmp_path, session, capsys, command):
    for label, (path, message) in _bad_inputs(tmp_path, session).items():
        assert cli.main([command, str(path)]) == 2, label
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), (label, err)
        assert message in lines[0], (label, lines[0])
        assert "Traceback" not in err


def test_bad_input_in_a_subprocess(tmp_path):
    done = subprocess.run([sys.executable, "-m", "rig.cli", "inspect", str(tmp_path / "x.h5")],
                          capture_output=True, text=True, check=False)
    assert done.returncode == 2
    assert done.stderr.strip() == f"error: {tmp_path / 'x.h5'}: no such file"
