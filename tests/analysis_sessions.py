"""Session files with known content for the analysis tests, written through daq.store.

Impact runs hold exact responses of the closed-form SDOF of tests/sdof.py (stiffness chosen per
run), vibration runs hold tones of known RMS and peak-to-peak. A bearing_temperature series sets
each run's temperature.

    python analysis_sessions.py PATH crash     # writes a session, dies inside an impact run
"""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass

import numpy as np
from sdof import LinearStructure, Pulse, impact_record

from daq.store import SeriesSpec, SessionWriter, SignalSpec

FS = 25_600.0
FORCE = SignalSpec("force", "hammer_force", "N", FS, location="nose", direction="x",
                   range_min=-2224.0, range_max=2224.0, dtype="float64")
DISP = SignalSpec("disp_nose_x", "displacement", "m", FS, location="nose", direction="x",
                  range_min=-1e-3, range_max=1e-3, dtype="float64")
ACC = SignalSpec("acc_front", "acceleration", "m/s^2", FS, location="front_bearing",
                 direction="radial", range_min=-490.0, range_max=490.0)
DISP_VIB = SignalSpec("disp_nose_x", "displacement", "m", FS, location="nose", direction="x")
SERIES = [SeriesSpec("T_front", "bearing_temperature", "degC")]


@dataclass
class ImpactSpec:
    temperature_C: float
    stiffness_N_per_m: float
    n_hits: int = 6
    double_hit: int | None = None     # index of a hit that bounces


@dataclass
class VibrationSpec:
    temperature_C: float
    speed_rpm: float
    displacement_amplitude_m: float
    acceleration_amplitude_m_per_s2: float
    duration_s: float = 4.0


def impact_signals(spec: ImpactSpec, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    structure = LinearStructure.sdof(spec.stiffness_N_per_m, 834.0, 0.02)
    times = [0.02 + 0.25 * i for i in range(spec.n_hits)]
    pulses = [Pulse(t, 0.3e-3, 200.0) for t in times]
    if spec.double_hit is not None:
        pulses.append(Pulse(times[spec.double_hit] + 0.0008, 0.3e-3, 80.0))
    return impact_record(structure, pulses, duration_s=0.25 * spec.n_hits + 0.03,
                         force_noise_N=0.03, response_noise=3e-8, rng=np.random.default_rng(seed))


def vibration_signals(spec: VibrationSpec, t_first_s: float) -> dict[str, np.ndarray]:
    """1x tone + 3x tone on both channels: RMS and peak-to-peak known in closed form."""
    t = t_first_s + np.arange(int(spec.duration_s * FS)) / FS
    f1 = spec.speed_rpm / 60.0
    shape = np.cos(2 * np.pi * f1 * t + 0.3) + 0.5 * np.cos(2 * np.pi * 3 * f1 * t)
    return {"disp_nose_x": 2e-4 + spec.displacement_amplitude_m * shape,
            "acc_front": spec.acceleration_amplitude_m_per_s2 * shape}


def write_session(path, runs: list, *, crash_in_last: bool = False, block: int = 8192) -> None:
    """Write the runs in order, the temperature series stepping with them."""
    w = SessionWriter.create(path, rig={"name": "analysis-test"}, series=SERIES)
    t = 0.0
    for i, spec in enumerate(runs):
        w.append_series("T_front", np.array([t, t + 1.0]), np.full(2, spec.temperature_C))
        if isinstance(spec, ImpactSpec):
            force, disp = impact_signals(spec, seed=i)
            run = w.begin_run("impact", [FORCE, DISP], t_start_s=t + 1.0)
            data = {"force": force, "disp_nose_x": disp}
        else:
            data = vibration_signals(spec, t + 1.0)
            run = w.begin_run("vibration", [ACC, DISP_VIB], t_start_s=t + 1.0,
                              speed_rpm=spec.speed_rpm)
        n = len(next(iter(data.values())))
        last = crash_in_last and i == len(runs) - 1
        for a in range(0, n, block):
            run.append_many({k: v[a:a + block] for k, v in data.items()})
            if last and a > n // 2:
                os._exit(3)   # the recorder dies: no end attributes, no close
        t_end = t + 1.0 + n / FS
        run.end(t_end_s=t_end)
        w.append_series("T_front", np.array([t_end]), np.array([spec.temperature_C]))
        t = t_end + 10.0
    w.close()


if __name__ == "__main__":  # the crash case, in its own process
    write_session(sys.argv[1], [ImpactSpec(20.0, 6.67e6), ImpactSpec(40.0, 7.0e6, n_hits=8)],
                  crash_in_last=True)
