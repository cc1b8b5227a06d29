"""Recorder throughput: 8 channels of float32 as fast as they can be written.

The recorder (source -> bounded queue -> writer thread -> daq.store with its commit log, gap,
overload and hit checks) writes blocks from a synthetic source for ``--seconds`` of wall time;
the baseline appends the very same blocks to 8 resizable chunked datasets with plain h5py,
flushing after each read's blocks, in one thread. Targets (issue 5): at least 10 M samples/s
sustained, at most 1.5x the plain h5py time for the same samples.

Then the CAN decoding benchmark (benchmarks/bench_can_decode.py, the CAN engineer's) when it is
present: vectorised decoding of logged frames against cantools frame by frame.

    python benchmarks/bench_recorder.py [--seconds 30] [--block 65536] [--can-frames 1000000]
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

from daq.recorder import Recorder
from daq.sources.base import SIGNAL, BaseSource, ChannelInfo, SourceBlock, SourceOutput

N_CHANNELS = 8
SAMPLE_RATE_HZ = 51200.0
TARGET_SAMPLES_PER_S = 10e6
TARGET_RATIO = 1.5


class SyntheticSource(BaseSource):
    """Makes blocks of 8 float32 channels on demand until ``seconds`` of wall time have passed
    (from a small pool of noise arrays, so that making them costs nothing)."""

    name = "synthetic"
    paced = False  # as fast as possible: the recorder waits for room rather than drop

    def __init__(self, seconds: float, block: int, reads: int | None = None):
        rng = np.random.default_rng(0)
        self.pool = [rng.standard_normal(block).astype(np.float32) for _ in range(4)]
        self.seconds, self.block, self.max_reads = seconds, block, reads
        self.counter = 0
        self.reads = 0
        self._running = False

    def channels(self):
        return [ChannelInfo(f"ch{i}", "acceleration", "m/s^2", SIGNAL, SAMPLE_RATE_HZ,
                            range_min=-100.0, range_max=100.0) for i in range(N_CHANNELS)]

    def begin_run(self, request):
        self._deadline = time.monotonic() + self.seconds
        self._running = True
        return True

    def end_run(self):
        self._running = False

    def read(self, timeout_s=0.1):
        if not self._running:
            time.sleep(0.001)
            return SourceOutput()
        if time.monotonic() >= self._deadline or self.reads == self.max_reads:
            self._running = False
            return SourceOutput(run_complete=True)
        host = time.time_ns()
        t = self.counter / SAMPLE_RATE_HZ
        blocks = [SourceBlock(f"ch{i}", self.counter, self.pool[(self.reads + i) % 4], host,
                              t_first_s=t) for i in range(N_CHANNELS)]
        self.counter += self.block
        self.reads += 1
        return SourceOutput(blocks=blocks)


def bench_recorder(seconds: float, block: int, directory: Path, reads: int | None = None) -> dict:
    source = SyntheticSource(seconds if reads is None else 1e9, block, reads)
    path = directory / "recorder.h5"
    start = time.perf_counter()
    summary = Recorder([source], path, queue_items=16, min_free_bytes=50e6).record_free(1e9)
    elapsed = time.perf_counter() - start
    if summary.exit_status != "success":
        raise SystemExit(f"the recorder ended with {summary.exit_status}: {summary.reason}")
    return {"samples": summary.samples_written, "seconds": elapsed, "reads": source.reads,
            "lost": summary.samples_lost, "bytes": path.stat().st_size, "path": path,
            "pool": source.pool}


def bench_h5py(reads: int, block: int, pool: list[np.ndarray], directory: Path) -> dict:
    path = directory / "baseline.h5"
    chunk = max(4096, min(65536, int(SAMPLE_RATE_HZ / 10)))
    start = time.perf_counter()
    with h5py.File(path, "w", libver="latest") as f:
        datasets = [f.create_dataset(f"ch{i}", shape=(0,), maxshape=(None,), dtype="<f4",
                                     chunks=(chunk,)) for i in range(N_CHANNELS)]
        n = 0
        for k in range(reads):
            for i, ds in enumerate(datasets):
                ds.resize((n + block,))
                ds[n:] = pool[(k + i) % 4]
            f.flush()
            n += block
    elapsed = time.perf_counter() - start
    return {"samples": reads * block * N_CHANNELS, "seconds": elapsed, "bytes": path.stat().st_size}


def run_can_benchmark(n_frames: int) -> None:
    path = Path(__file__).with_name("bench_can_decode.py")
    if not path.exists():
        print("\n(benchmarks/bench_can_decode.py not present: CAN decoding not timed)")
        return
    spec = importlib.util.spec_from_file_location("bench_can_decode", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    print()
    if hasattr(module, "main"):
        module.main([str(n_frames)])
    else:
        print(module.run(n_frames))


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--block", type=int, default=65536, help="samples per channel per read")
    parser.add_argument("--can-frames", type=int, default=1_000_000)
    parser.add_argument("--dir", type=Path, default=None, help="where to write (default: a "
                        "temporary folder, removed afterwards)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        directory = Path(tmp)
        # twice each, alternating, the same blocks; the faster of each pair counts (the disk's
        # write-back and the other engineers' jobs make single figures noisy)
        os.sync()  # no run pays for another's write-back
        rec = bench_recorder(args.seconds, args.block, directory)
        rec["path"].unlink()
        runs = {"recorder": [rec], "h5py": []}
        for _ in range(2):
            os.sync()
            runs["h5py"].append(bench_h5py(rec["reads"], args.block, rec["pool"], directory))
            (directory / "baseline.h5").unlink()
            if len(runs["recorder"]) < 2:
                os.sync()
                again = bench_recorder(args.seconds, args.block, directory, reads=rec["reads"])
                again["path"].unlink()
                runs["recorder"].append(again)
        rec = min(runs["recorder"], key=lambda r: r["seconds"])
        base = min(runs["h5py"], key=lambda r: r["seconds"])
    rate = rec["samples"] / rec["seconds"]
    base_rate = base["samples"] / base["seconds"]
    ratio = rec["seconds"] / base["seconds"]
    print(f"recorder: {N_CHANNELS} channels float32, blocks of {args.block} samples, "
          f"{args.seconds:g} s (figures taken on a shared machine, under load)")
    print(f"  daq.recorder -> daq.store : {rec['samples'] / 1e6:9.1f} M samples in "
          f"{rec['seconds']:6.2f} s = {rate / 1e6:6.1f} M samples/s  "
          f"({rec['bytes'] / 1e6:.0f} MB, {rec['lost']} lost)")
    print(f"  plain h5py, same blocks   : {base['samples'] / 1e6:9.1f} M samples in "
          f"{base['seconds']:6.2f} s = {base_rate / 1e6:6.1f} M samples/s")
    print(f"  rate {rate / 1e6:.1f} M samples/s, target >= {TARGET_SAMPLES_PER_S / 1e6:.0f}: "
          f"{'met' if rate >= TARGET_SAMPLES_PER_S else 'NOT met'};  time ratio "
          f"{ratio:.2f}x plain h5py, target <= {TARGET_RATIO}: "
          f"{'met' if ratio <= TARGET_RATIO else 'NOT met'}")
    run_can_benchmark(args.can_frames)


if __name__ == "__main__":
    main(sys.argv[1:])
