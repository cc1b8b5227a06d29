"""Appending blocks to a session: daq.store against plain h5py doing the same writes.

    python benchmarks/bench_store.py [--seconds-of-data 20] [--block 5120] [--dir /tmp]

Workload: 8 float32 channels at 51.2 kHz, blocks of ``--block`` samples per channel, one
``RunWriter.append_many`` per block set (data written, flush, commit rows, flush; SWMR on).
Baseline ("plain h5py"): the same file settings (libver latest, SWMR on, the same chunks, no
compression), each channel resized and written, one flush per block set -- no commit log.
Target: >= 10 M samples/s and <= 1.5x the baseline's time. The machine may be shared: the
figures are the best of three repetitions.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

from daq.store import SessionWriter, SignalSpec

RATE_HZ = 51200.0
N_CHANNELS = 8
TARGET_SAMPLES_PER_S = 10e6
TARGET_RATIO = 1.5


def _blocks(block: int, n_sets: int) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.standard_normal(block).astype(np.float32) for _ in range(min(n_sets, 16))]


def bench_store(path: Path, block: int, n_sets: int, chunk: int) -> float:
    specs = [SignalSpec(f"acc_{i}", "acceleration", "m/s^2", RATE_HZ) for i in range(N_CHANNELS)]
    data = _blocks(block, n_sets)
    with SessionWriter.create(path, rig={"name": "bench"}) as w:
        run = w.begin_run("vibration", specs, t_start_s=0.0, chunk_samples=chunk)
        names = [s.name for s in specs]
        t0 = time.perf_counter()
        for k in range(n_sets):
            run.append_many({name: data[(k + i) % len(data)] for i, name in enumerate(names)})
        elapsed = time.perf_counter() - t0
        run.end(t_end_s=n_sets * block / RATE_HZ)
    return elapsed


def bench_plain_h5py(path: Path, block: int, n_sets: int, chunk: int) -> float:
    data = _blocks(block, n_sets)
    with h5py.File(path, "w", libver="latest") as f:
        datasets = [f.create_dataset(f"acc_{i}", shape=(0,), maxshape=(None,), dtype="<f4",
                                     chunks=(chunk,)) for i in range(N_CHANNELS)]
        f.swmr_mode = True
        t0 = time.perf_counter()
        for k in range(n_sets):
            n = k * block
            for i, ds in enumerate(datasets):
                ds.resize((n + block,))
                ds[n:n + block] = data[(k + i) % len(data)]
            f.flush()
        return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds-of-data", type=float, default=20.0)
    parser.add_argument("--block", type=int, default=5120, help="samples per channel per block")
    parser.add_argument("--dir", default=tempfile.gettempdir())
    args = parser.parse_args()
    n_sets = int(args.seconds_of_data * RATE_HZ / args.block)
    chunk = 8192
    samples = n_sets * args.block * N_CHANNELS
    times = {"daq.store": [], "plain h5py": []}
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        for rep in range(3):
            for name, fn in (("plain h5py", bench_plain_h5py), ("daq.store", bench_store)):
                path = Path(tmp) / f"{name.replace(' ', '_')}-{rep}.h5"
                times[name].append(fn(path, args.block, n_sets, chunk))
                path.unlink()
    best = {name: min(t) for name, t in times.items()}
    ratio = best["daq.store"] / best["plain h5py"]
    rate = samples / best["daq.store"]
    print(f"{N_CHANNELS} float32 channels, {args.block} samples/block, {n_sets} block sets, "
          f"{samples / 1e6:.1f} M samples ({samples * 4 / 1e6:.0f} MB), best of 3 (shared machine)")
    print(f"plain h5py (resize+write, 1 flush/set): {best['plain h5py']:.3f} s  "
          f"{samples / best['plain h5py'] / 1e6:6.1f} M samples/s")
    print(f"daq.store append_many (2 flushes/set):  {best['daq.store']:.3f} s  "
          f"{rate / 1e6:6.1f} M samples/s")
    print(f"ratio daq.store / plain h5py: {ratio:.2f}x (target <= {TARGET_RATIO}x); "
          f"rate {rate / 1e6:.1f} M samples/s (target >= {TARGET_SAMPLES_PER_S / 1e6:.0f}): "
          f"{'met' if ratio <= TARGET_RATIO and rate >= TARGET_SAMPLES_PER_S else 'NOT met'}")


if __name__ == "__main__":
    main()
