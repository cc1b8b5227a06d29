"""Benchmark of the analysis: vibration metrics of a long record and the FRF step.

    python benchmarks/bench_analysis.py [--minutes 60] [--rounds 2] [--hits 20] [--keep DIR]

Writes, with daq.store, a temporary session holding a 4-channel vibration record at 25.6 kS/s
(float32; 60 minutes are 1.47 GB) and a second one holding an impact run of 20 hits, then:

1. reads the four signals with plain h5py, chunk by chunk, all samples into memory, in each of
   four ways (a new array per chunk or one preallocated buffer, chunks of 2^20 or 2^17) -- the
   baseline is the fastest; the store's own read of the same samples (``Signal.iter_chunks``
   into one buffer, as the analysis reads them: raw chunks straight from the file, one thread)
   is printed beside it, with the ratio against it too;
2. computes the vibration metrics (analysis.session.analyze_session) in a subprocess, measuring
   its wall time and peak resident memory (ru_maxrss); steps 1-2 run ``--rounds`` times
   (default 2), the best wall time of each is compared (the largest peak memory is reported);
   the load average and the cores two busy processes actually get are printed beside them (the
   machine is shared: the wall-time ratio assumes two free cores);
3. times the FRF step (analysis.frf: H1, H2, coherence) beside pyFRF on the same blocks.

The analysis uses the compiled kernel of analysis.vibration where the install built it;
``BEARING_RIG_NO_KERNEL=1`` in the environment measures the numpy pass instead.

Targets: vibration metrics at least half the speed of the plain read (time ratio <= 2), peak
memory under 300 MB whatever the record length, FRF no slower than pyFRF (ratio <= 1).
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FS = 25_600.0
CHILD = r"""
import json, resource, sys, time
t0 = time.perf_counter()
from analysis.session import AnalysisSettings, analyze_session
import daq.store, rigsim.bearing    # imported lazily by the analysis: not timed, like `import h5py`
import analysis.vibration
base_kB = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t1, c1 = time.perf_counter(), time.process_time()
result = analyze_session(sys.argv[1], AnalysisSettings())
t2, c2 = time.perf_counter(), time.process_time()
print(json.dumps({"wall_s": t2 - t1, "cpu_s": c2 - c1, "import_s": t1 - t0, "base_MB": base_kB / 1024,
                  "peak_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "kernel": analysis.vibration._kernels is not None,
                  "rms": {k: v["rms"] for k, v in result.to_dict()["runs"][0]["signals"].items()}}))
"""
PLAIN_READ = r"""
import json, resource, sys, time
import h5py, numpy as np

def sliced(ds, n):                       # a new array per chunk
    total = 0
    for a in range(0, ds.shape[0], n):
        total += ds[a:a + n].size
    return total

def into_buffer(ds, n):                  # low-level read into one preallocated buffer
    buf, total = np.empty(n, ds.dtype), 0
    file_space = ds.id.get_space()
    for a in range(0, ds.shape[0], n):
        m = min(n, ds.shape[0] - a)
        file_space.select_hyperslab((a,), (m,))
        ds.id.read(h5py.h5s.create_simple((m,)), file_space, buf[:m])
        total += m
    return total

way = sys.argv[2]
read = {"sliced": sliced, "into_buffer": into_buffer}[way]
n = int(sys.argv[3])
t0, c0 = time.perf_counter(), time.process_time()
total = 0
with h5py.File(sys.argv[1], "r") as f:
    group = f["runs/run-0001/signals"]
    for name, ds in group.items():
        total += read(ds, n)
print(json.dumps({"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                  "samples": total,
                  "peak_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""
#: the plain reads tried (h5py's defaults); the baseline is the fastest of them (best of rounds)
READ_WAYS = [("sliced", 1 << 20), ("sliced", 1 << 17), ("into_buffer", 1 << 20),
             ("into_buffer", 1 << 17)]
STORE_READ = r"""
import json, sys, time
import numpy as np
from daq.store import open_session
t0, c0 = time.perf_counter(), time.process_time()
total = 0
with open_session(sys.argv[1]) as s:
    for sig in s.runs[0].signals.values():
        buf = np.empty(1 << 19, sig[:0].dtype)
        total += sum(x.size for _, x in sig.iter_chunks(buf.size, out=buf))
print(json.dumps({"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                  "samples": total}))
"""

def write_vibration_session(path: Path, minutes: float) -> int:
    from daq.store import SessionWriter, SignalSpec

    specs = [SignalSpec("disp_nose_x", "displacement", "m", FS, location="nose", direction="x"),
             SignalSpec("disp_nose_y", "displacement", "m", FS, location="nose", direction="y"),
             SignalSpec("acc_front", "acceleration", "m/s^2", FS, location="front_bearing"),
             SignalSpec("acc_rear", "acceleration", "m/s^2", FS, location="rear_bearing")]
    n_total = int(minutes * 60 * FS)
    block = 1 << 18
    rng = np.random.default_rng(0)
    f_1x = 5000.0 / 60.0
    with SessionWriter.create(path, rig={"name": "bench"}) as w:
        run = w.begin_run("vibration", specs, t_start_s=0.0, speed_rpm=5000.0)
        for a in range(0, n_total, block):
            n = min(block, n_total - a)
            t = (a + np.arange(n)) / FS
            tone = np.cos(2 * np.pi * f_1x * t).astype(np.float32)
            noise = rng.standard_normal((4, n), dtype=np.float32)
            run.append_many({"disp_nose_x": 1e-6 * (tone + 0.1 * noise[0]),
                             "disp_nose_y": 1e-6 * (tone + 0.1 * noise[1]),
                             "acc_front": 0.8 * tone + 0.2 * noise[2],
                             "acc_rear": 0.5 * tone + 0.2 * noise[3]})
        run.end(t_end_s=n_total / FS)
    return n_total


def impact_blocks(n_hits: int):
    sys.path.insert(0, str(ROOT / "tests"))
    from sdof import Pulse, impact_record, rig_like_sdof

    from analysis.impact import process_hits

    pulses = [Pulse(0.02 + 0.5 * i, 0.3e-3, 200.0) for i in range(n_hits)]
    force, response = impact_record(rig_like_sdof(), pulses, duration_s=0.5 * n_hits + 0.05,
                                    force_noise_N=0.05, response_noise=1e-7, oversampling=4)
    return process_hits(force, response, FS, band_Hz=(5.0, 2000.0))


def effective_cores(seconds: float = 0.5) -> float:
    """CPU seconds per wall second that two busy processes get now (2.0 on two free cores)."""
    code = ("import time\nt = time.perf_counter()\nwhile time.perf_counter() - t < %r: pass\n"
            "print(time.process_time())" % seconds)
    t0 = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
             for _ in range(2)]
    cpu = sum(float(p.communicate()[0]) for p in procs)
    return cpu / max(time.perf_counter() - t0 - 0.03, seconds)


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def run_child(code: str, *args: str) -> dict:
    proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          cwd=ROOT, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"benchmark child failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0, help="vibration record length")
    parser.add_argument("--rounds", type=int, default=2, help="rounds of reads + analysis; the "
                        "best wall time of each is compared")
    parser.add_argument("--hits", type=int, default=20, help="hits of the impact run")
    parser.add_argument("--keep", type=Path, default=None,
                        help="write the session files into this folder and keep them")
    args = parser.parse_args()

    if args.keep is not None:
        args.keep.mkdir(parents=True, exist_ok=True)
    with (contextlib.nullcontext(str(args.keep)) if args.keep is not None
          else tempfile.TemporaryDirectory()) as tmp:
        vib = Path(tmp) / "vibration.h5"
        vib.unlink(missing_ok=True)            # a kept one from an earlier run is written anew
        t0 = time.perf_counter()
        n = write_vibration_session(vib, args.minutes)
        size_GB = vib.stat().st_size / 1e9
        print(f"wrote {args.minutes:g} min x 4 channels at {FS:g} S/s ({n * 4:,} samples, "
              f"{size_GB:.2f} GB) in {time.perf_counter() - t0:.1f} s")
        # the kernel writes the file's 1.5 GB back to disk in the background for tens of seconds
        # after the writer closes it: flushed now, so that no timed read or analysis competes with it
        t0 = time.perf_counter()
        with open(vib, "rb") as fh:
            os.fsync(fh.fileno())
        print(f"flushed to disk in {time.perf_counter() - t0:.1f} s")
        reads, store_reads, analyses, cores = [], [], [], [effective_cores()]
        for _ in range(max(1, args.rounds)):   # reads then analysis: the best of each (shared machine)
            reads += [run_child(PLAIN_READ, str(vib), way, str(n_read)) for way, n_read in READ_WAYS]
            store_reads.append(run_child(STORE_READ, str(vib)))
            analyses.append(run_child(CHILD, str(vib)))
        cores.append(effective_cores())
        metrics = min(analyses, key=lambda m: m["wall_s"])
        metrics["peak_MB"] = max(m["peak_MB"] for m in analyses)
        assert all(r["samples"] == 4 * n for r in reads + store_reads), "a read missed samples"
        best = min(range(len(reads)), key=lambda i: reads[i]["wall_s"])
        read_s, read_cpu = reads[best]["wall_s"], reads[best]["cpu_s"]
        way, n_read = READ_WAYS[best % len(READ_WAYS)]
        ratio = metrics["wall_s"] / read_s
        print("\nvibration metrics (RMS, p-p, Welch, 1x, velocity RMS) of the whole record, "
              + ("with the compiled kernel" if metrics["kernel"] else
                 "in numpy alone (kernel not built, or BEARING_RIG_NO_KERNEL=1)"))
        print(f"  plain h5py read        {read_s:8.2f} s wall {read_cpu:7.2f} s CPU   peak RSS "
              f"{reads[best]['peak_MB']:5.0f} MB  (fastest way: {way}, chunks of {n_read})")
        fastest_store = min(r["wall_s"] for r in store_reads)
        print(f"  (the store's own read, raw chunks straight from the file, as the analysis "
              f"reads: {fastest_store:.2f} s wall; ratio against it "
              f"{metrics['wall_s'] / fastest_store:.2f})")
        print(f"  analysis               {metrics['wall_s']:8.2f} s wall {metrics['cpu_s']:7.2f} s CPU   "
              f"peak RSS {metrics['peak_MB']:5.0f} MB (after imports {metrics['base_MB']:.0f} MB)")
        print(f"  per sample: read {1e9 * read_s / (4 * n):.1f} ns, analysis "
              f"{1e9 * metrics['wall_s'] / (4 * n):.1f} ns; CPU-time ratio "
              f"{metrics['cpu_s'] / max(read_cpu, 1e-9):.2f}")
        print(f"  time ratio analysis / read = {ratio:.2f}  (target <= 2.0: "
              f"{'met' if ratio <= 2.0 else 'NOT met'})")
        print(f"  peak memory {metrics['peak_MB']:.0f} MB  (target < 300 MB: "
              f"{'met' if metrics['peak_MB'] < 300 else 'NOT met'})")
        print(f"  machine: load average {os.getloadavg()[0]:.2f}; two busy processes got "
              f"{cores[0]:.2f} / {cores[1]:.2f} cores before / after the rounds")

    import pyFRF

    from analysis.frf import frf

    hits = impact_blocks(args.hits)
    F, X = hits.force, hits.response
    ours = best_of(lambda: frf(F, X, FS), 20)

    def theirs() -> None:
        est = pyFRF.FRF(int(FS), exc=F, resp=X, exc_type="f", resp_type="d", window="none")
        est.get_H1(), est.get_H2(), est.get_coherence()

    ref = best_of(theirs, 20)
    print(f"\nFRF step, {F.shape[0]} hits of {F.shape[1]} samples (H1, H2, coherence)")
    print(f"  pyFRF                  {1e3 * ref:8.2f} ms")
    print(f"  analysis.frf           {1e3 * ours:8.2f} ms")
    print(f"  time ratio ours / pyFRF = {ours / ref:.2f}  (target <= 1.0: "
          f"{'met' if ours <= ref else 'NOT met'})")
    print("\n(figures depend on the machine and its load: see the load average above)")


if __name__ == "__main__":
    main()
