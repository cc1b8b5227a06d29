"""Cost of the rotor and thermal models on the software rig's fast path.

Run: python benchmarks/bench_rotor.py
Prints each figure, its target, and the ratio against a named baseline:
- rotor assembly with new supports vs assembling the shaft from its elements again (no cache);
- modal receptance (all modes) vs the direct solve at every frequency;
- the exact thermal step (one matrix exponential per step length) vs explicit Euler at 0.1 s
  with the same controller (the rate of the slow channels).
"""
from __future__ import annotations

import os

# The model's matrices are small (46 to 190 rows): BLAS threads only contend on a shared machine
# (10x slower eigen-solutions measured under load). Set before numpy loads; override from outside.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import time

import numpy as np

from rigsim.rotor import PAPER_SHAFT, Rotor, Shaft, Support, _shaft_matrices
from rigsim.thermal import DEFAULT_THERMAL, PID, ThermalNetwork, ThermalSystem


def per_call_s(fn, repeat: int) -> float:
    fn()
    start = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - start) / repeat


def supports(k: float):
    return [Support(0.03, k, 800.0, 1.07e8), Support(0.19, k, 800.0, 1.07e8)]


def main() -> None:
    shaft = Shaft.from_dict(PAPER_SHAFT)
    rotor = Rotor(shaft, supports(1.5e8))
    ks = iter(np.linspace(1e8, 2e8, 100_000))

    t_fast = per_call_s(lambda: rotor.with_supports(supports(next(ks))), 2000)

    def uncached():
        _shaft_matrices.cache_clear()
        Rotor(shaft, supports(next(ks)))
    t_uncached = per_call_s(uncached, 200)
    print(f"rotor assembly, new supports : {t_fast * 1e3:8.3f} ms   target < 1 ms   "
          f"baseline (no shaft cache) {t_uncached * 1e3:.3f} ms, ratio {t_uncached / t_fast:.1f}x")

    t_static = per_call_s(lambda: rotor.with_supports(supports(next(ks))).static_stiffness(0.3), 1000)
    t_modes = per_call_s(lambda: rotor.with_supports(supports(next(ks))).modes(4), 30)
    gyro = Rotor(shaft, supports(1.5e8), gyroscopic=True)
    t_gyro = per_call_s(lambda: gyro.with_supports(supports(next(ks))).modes(4, speed_rpm=1e4), 10)
    print(f"assembly + static stiffness  : {t_static * 1e3:8.3f} ms")
    print(f"assembly + modes (1 plane)   : {t_modes * 1e3:8.3f} ms   target < 50 ms per temperature step")
    print(f"assembly + modes (2 planes)  : {t_gyro * 1e3:8.3f} ms")

    freqs = np.linspace(0, 5000, 2001)
    t_direct = per_call_s(lambda: rotor.receptance(freqs, 0.3, 0.3), 5)
    t_modal = per_call_s(lambda: rotor.receptance(freqs, 0.3, 0.3, method="modal"), 20)
    print(f"receptance, 2001 frequencies : modal {t_modal * 1e3:.2f} ms, baseline direct "
          f"{t_direct * 1e3:.2f} ms, ratio {t_direct / t_modal:.1f}x")

    system = ThermalSystem.from_dict(DEFAULT_THERMAL)
    system.set_setpoint(60.0)
    start = time.process_time()
    system.advance(8 * 3600.0)
    t_soak = time.process_time() - start

    net = ThermalNetwork.from_dict({k: v for k, v in DEFAULT_THERMAL.items()
                                    if k not in ("heater", "controller")})
    A, B = net._A, net._B
    c = DEFAULT_THERMAL["controller"]
    pid = PID(c["kp_W_per_K"], c["ki_W_per_K_s"], output_max_W=150.0)
    T = np.full(len(net.nodes), 20.0)
    sensor = net.nodes.index(c["sensor_node"])
    dt, per_control = 0.1, 10
    start = time.process_time()
    power = 0.0
    for k in range(int(3600 / dt)):
        if k % per_control == 0:
            power = pid.update(60.0, T[sensor], dt * per_control)
        T = T + dt * (A @ T + B @ np.array([power, 20.0]))
    t_euler = 8 * (time.process_time() - start)
    print(f"8 h controlled soak, 1 s ctl : {t_soak:8.3f} s CPU   target < 1 s   baseline explicit "
          f"Euler 0.1 s (same PID) {t_euler:.2f} s, ratio {t_euler / t_soak:.1f}x")
    print(f"OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}")
    print("(figures taken on a shared 2-core machine; they vary with load)")


if __name__ == "__main__":
    main()
