"""Benchmark of the software rig: simulated time per CPU second, in blocks.

One simulated hour (and, to show that memory does not grow with duration, a quarter of it) of

- a vibration run at 10 000 rpm: 4 channels at 25.6 kS/s, blocks of 25 600 samples;
- impact runs at standstill: 4 channels, a hit every 2 s, blocks of 25 600 samples.

Printed per case: samples per second (all channels), the real-time factor beside the target
(baseline: real time, 1x; targets 200x for vibration and 50x for impact runs on one core), and
the peak of Python heap memory traced during the run (tracemalloc) for both durations: equal
peaks show memory independent of duration. The CPU time is taken in a pass of its own without
the tracer (tracemalloc hooks every allocation and would add about a third to the time); the
memory in a second, traced pass (``--no-memory`` skips it). On a shared machine the least CPU
time of ``--rounds`` timed rounds (default 2) is printed, the round least disturbed by others. The run's set-up (bearing and
rotor models, periodic solution) is inside the timed span.
Run: ``OPENBLAS_NUM_THREADS=1 taskset -c 0 python benchmarks/bench_sim.py [--hours H]`` for one
core. Figures depend on the machine and its load.
"""
from __future__ import annotations

import argparse
import time
import tracemalloc

from rigsim.rig import Rig

BLOCK = 25600
TARGETS = {"vibration": 200.0, "impact": 50.0}


def _consume(run) -> int:
    n = 0
    for block in run.blocks(BLOCK):
        n += sum(len(v) for v in block.data.values())
    return n


def _run(kind: str, duration_s: float):
    """A fresh default rig (seed 1) and the run of this case; the set-up of the rig is not
    timed, the run's construction is (the caller times it)."""
    rig = Rig.from_file(None, seed=1)
    if kind == "vibration":
        rig.set_speed(10000.0)
        rig.advance(10.0)
    return lambda: (rig.vibration_run(duration_s) if kind == "vibration"
                    else rig.impact_run(int(duration_s / 2.0), 2.0))


def _case(kind: str, duration_s: float, memory: bool = True, rounds: int = 1) -> dict:
    cpu = float("inf")
    for _ in range(rounds):            # the least CPU time of the rounds: the least disturbed
        start = _run(kind, duration_s)
        t0 = time.process_time()
        run = start()
        n = _consume(run)
        cpu = min(cpu, time.process_time() - t0)
    peak = float("nan")
    if memory:
        start = _run(kind, duration_s)
        tracemalloc.start()
        _consume(start())
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    return {"cpu_s": cpu, "samples": n, "peak_MB": peak / 1e6, "sim_s": run.duration_s}


def _machine() -> str:
    """The cost of the two primitives that dominate a frame, to put the figures in context on a
    shared machine: normal samples from the simulator's bit generator (SFC64) and a first-order
    IIR section run by lfilter, as the AC coupling is (an idle modern core: about 4-5 ns per
    normal sample)."""
    import numpy as np
    from scipy import signal
    rng = np.random.Generator(np.random.SFC64(0))
    x = rng.standard_normal(1 << 16)
    b, a = signal.butter(1, 0.5, "highpass", fs=25600.0)
    t0 = time.process_time()
    for _ in range(50):
        rng.standard_normal(1 << 16)
    t1 = time.process_time()
    for _ in range(50):
        signal.lfilter(b, a, x)
    t2 = time.process_time()
    n = 50 * (1 << 16)
    return (f"machine: {1e9 * (t1 - t0) / n:.1f} ns per normal sample, "
            f"{1e9 * (t2 - t1) / n:.1f} ns per first-order IIR sample")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=1.0)
    parser.add_argument("--no-memory", action="store_true",
                        help="skip the traced passes (peak memory)")
    parser.add_argument("--rounds", type=int, default=2,
                        help="timed rounds per case; the least CPU time is printed")
    args = parser.parse_args()
    long_s = 3600.0 * args.hours
    print(_machine())
    print(f"{'case':<10} {'simulated':>10} {'CPU s':>8} {'MS/s':>8} {'x real time':>12} "
          f"{'target':>7} {'ratio':>6} {'peak MB':>8}")
    for kind in ("vibration", "impact"):
        for duration in (long_s / 4, long_s):
            r = _case(kind, duration, memory=not args.no_memory, rounds=max(1, args.rounds))
            rt = r["sim_s"] / r["cpu_s"]
            print(f"{kind:<10} {r['sim_s']:>9.0f}s {r['cpu_s']:>8.1f} "
                  f"{r['samples'] / r['cpu_s'] / 1e6:>8.2f} {rt:>11.0f}x "
                  f"{TARGETS[kind]:>6.0f}x {rt / TARGETS[kind]:>6.2f} {r['peak_MB']:>8.1f}")


if __name__ == "__main__":
    main()
