"""CAN decoding of logged frames: daq.candecode (vectorised by message) against cantools.

The frames are the rig's four periodic messages (rigsim/rigs/rig.dbc) in random order with random
payloads, as ``/can/frames`` holds them. Baseline: ``Database.decode_message`` frame by frame, as
a script over the logged frames would do it. By default it decodes every frame (a few seconds for
a million); with ``baseline_frames`` smaller than ``n_frames`` it is timed on that subset and
extrapolated, and the output says so. The values it decoded are compared with the vectorised ones,
which must be identical. Target: at least 20x faster.

    python benchmarks/bench_can_decode.py [N_FRAMES [BASELINE_FRAMES]]
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from daq.candecode import CAN_FRAME_DTYPE, decode_frames, load_dbc

RIG_DBC = Path(__file__).resolve().parents[1] / "rigsim" / "rigs" / "rig.dbc"
TARGET_SPEEDUP = 20.0


def logged_frames(database, n_frames: int, seed: int = 0) -> np.ndarray:
    """``n_frames`` frames of the database's periodic messages, random order and payload."""
    rng = np.random.default_rng(seed)
    periodic = [m for m in database.messages if m.cycle_time]
    frames = np.zeros(n_frames, CAN_FRAME_DTYPE)
    which = rng.integers(0, len(periodic), n_frames)
    for i, message in enumerate(periodic):
        frames["arbitration_id"][which == i] = message.frame_id
        frames["is_extended"][which == i] = message.is_extended_frame
        frames["dlc"][which == i] = message.length
    frames["data"][:, :8] = rng.integers(0, 256, (n_frames, 8), dtype=np.uint8)
    frames["t_s"] = np.arange(n_frames) * 0.025
    return frames


def run(n_frames: int = 1_000_000, baseline_frames: int | None = None, repeats: int = 5) -> dict:
    """Time both decoders; the figures as a dict (seconds, frames per second, ratio)."""
    database = load_dbc(RIG_DBC)
    frames = logged_frames(database, n_frames)

    vectorised_s = np.inf
    for _ in range(repeats):  # best of a few: the machine is shared
        start = time.perf_counter()
        decoded = decode_frames(frames, database)
        vectorised_s = min(vectorised_s, time.perf_counter() - start)

    n_base = n_frames if baseline_frames is None else min(baseline_frames, n_frames)
    ids = frames["arbitration_id"][:n_base].tolist()
    payloads = [bytes(row[:8]) for row in frames["data"][:n_base]]
    start = time.perf_counter()
    reference = [database.decode_message(i, p, decode_choices=False) for i, p in zip(ids, payloads)]
    baseline_s = time.perf_counter() - start

    n_compared = 0
    for message in decoded.values():
        in_subset = message.index < n_base
        for name, values in message.signals.items():
            ours = values[in_subset]
            theirs = np.array([reference[row][name] for row in message.index[in_subset]],
                              dtype=np.float64)
            if not np.array_equal(ours, theirs):
                raise AssertionError(f"{message.name}.{name}: vectorised values differ from "
                                     f"cantools")
            n_compared += len(ours)

    baseline_all_s = baseline_s * n_frames / n_base
    return {"n_frames": n_frames, "vectorised_s": vectorised_s,
            "vectorised_frames_per_s": n_frames / vectorised_s,
            "baseline_frames_timed": n_base, "baseline_s": baseline_s,
            "baseline_extrapolated_s": baseline_all_s, "baseline_extrapolated": n_base < n_frames,
            "speedup": baseline_all_s / vectorised_s, "target_speedup": TARGET_SPEEDUP,
            "values_identical": True, "values_compared": n_compared}


def main(argv: list[str]) -> None:
    n_frames = int(argv[0]) if argv else 1_000_000
    r = run(n_frames, int(argv[1]) if len(argv) > 1 else None)
    note = (f" (timed on {r['baseline_frames_timed']:,} frames, extrapolated)"
            if r["baseline_extrapolated"] else "")
    print(f"CAN decoding of {r['n_frames']:,} logged frames (rig.dbc, 4 messages, 10 signals)")
    print(f"  vectorised (daq.candecode):        {r['vectorised_s']:8.3f} s  "
          f"{r['vectorised_frames_per_s'] / 1e6:6.2f} M frames/s")
    print(f"  cantools decode_message per frame: {r['baseline_extrapolated_s']:8.3f} s{note}  "
          f"{r['n_frames'] / r['baseline_extrapolated_s'] / 1e6:6.2f} M frames/s")
    print(f"  speed-up: {r['speedup']:.0f}x   target: >= {r['target_speedup']:.0f}x   "
          f"{'met' if r['speedup'] >= r['target_speedup'] else 'NOT met'}")
    print(f"  values identical to cantools: {r['values_compared']:,} signal values compared")


if __name__ == "__main__":
    main(sys.argv[1:])
