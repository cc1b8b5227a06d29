"""A session writer run in its own process by the crash, follow and full-disk tests.

Every sample is a function of (signal index, sample index) -- :func:`expected` -- so a checker
can regenerate what any committed block must hold without being told. After each committed
block set the writer prints ``commit <rows committed so far> <host_time_ns>`` on stdout (the
side channel for the loss bound), and ``ready`` once its first run is open.

    python store_writer_proc.py PATH MODE SEED [RESERVE_BYTES]

MODE ``kill``: runs of random length back to back, forever (until killed); between runs the
truth is written, series and events are appended throughout.
MODE ``follow``: three runs of 60 block sets, paced at 5 ms, then a clean close; prints
``done <json of committed lengths>``.
MODE ``fill``: one run, forever, until the disk (or RLIMIT_FSIZE) is full; prints
``diskfull <message>`` and exits 3 on DiskFullError.
"""
from __future__ import annotations

import json
import sys
import time

import numpy as np

from daq.store import FLAG_CLIPPED, DiskFullError, SeriesSpec, SessionWriter, SignalSpec

RATE_HZ = 51200.0
SIGNALS = [
    SignalSpec("force", "hammer_force", "N", RATE_HZ),
    SignalSpec("disp_nose_x", "displacement", "m", RATE_HZ, dtype="float64"),
    SignalSpec("acc_front", "acceleration", "m/s^2", RATE_HZ),
    SignalSpec("acc_rear", "acceleration", "m/s^2", RATE_HZ / 2),
]
SERIES = [SeriesSpec("T_front", "bearing_temperature", "degC")]


def expected(signal_index: int, first: int, n: int, dtype: str = "float32") -> np.ndarray:
    """The samples ``first .. first+n-1`` of signal ``signal_index``: integers below 2**20,
    exact in float32, different for every signal and position."""
    idx = np.arange(first, first + n, dtype=np.int64)
    return ((idx * 2654435761 + signal_index * 40503 + 7) % 1000003).astype(dtype)


def _say(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


def _write_blocks(run, rng, n_sets: int, rows: list[int], pace_s: float = 0.0) -> None:
    for _ in range(n_sets):
        lengths = run.lengths
        blocks = {}
        for i, spec in enumerate(SIGNALS):
            if rng.random() < 0.8:            # not every signal in every block set
                n = int(rng.integers(1, 1500))
                blocks[spec.name] = expected(i, lengths[spec.name], n, spec.dtype)
        host_time_ns = time.time_ns()
        run.append_many(blocks, flags=FLAG_CLIPPED if rng.random() < 0.1 else 0,
                        host_time_ns=host_time_ns)
        rows[0] += len(blocks)
        _say(f"commit {rows[0]} {host_time_ns}")
        if pace_s:
            time.sleep(pace_s)


def main(path: str, mode: str, seed: int, reserve_bytes: int | None) -> int:
    rng = np.random.default_rng(seed)
    kwargs = {} if reserve_bytes is None else {"reserve_bytes": reserve_bytes}
    w = SessionWriter.create(path, rig={"writer": "store_writer_proc"}, series=SERIES, **kwargs)
    rows = [0]
    t_s = 0.0
    try:
        if mode == "follow":
            lengths = {}
            for k in range(3):
                run = w.begin_run("vibration", SIGNALS, t_start_s=t_s)
                if k == 0:
                    _say("ready")
                _write_blocks(run, rng, 60, rows, pace_s=0.005)
                w.append_series("T_front", [t_s], [20.0 + k])
                t_s += 1.0
                lengths[run.run_id] = run.lengths
                run.end(t_end_s=t_s)
            w.close()
            _say("done " + json.dumps(lengths))
            return 0
        k = 0
        while True:
            run = w.begin_run("impact" if k % 2 else "vibration", SIGNALS, t_start_s=t_s,
                              step=k)
            if k == 0:
                _say("ready")
            n_sets = 10**9 if mode == "fill" else int(rng.integers(5, 150))
            _write_blocks(run, rng, n_sets, rows)
            w.append_series("T_front", [t_s], [20.0 + 0.1 * k])
            run.append_event(t_s + 0.5, "marker", note=f"run {k}")
            t_s += 1.0
            run.end(t_end_s=t_s)
            w.write_truth(run.run_id, {"preload_N": 300.0 + k})
            k += 1
    except DiskFullError as exc:
        _say(f"diskfull {exc}")
        return 3


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2], int(sys.argv[3]),
                  int(sys.argv[4]) if len(sys.argv) > 4 else None))
