"""A socketcand server for the CAN tests with a deterministic stand-in for the rig's slow channels.

Run as ``python tests/can_fixture_server.py [rig serve-can options]``: the same server loop as
``rig serve-can`` (:func:`rig.commands.can.run_server`) with :class:`RampRig` as the provider:
seeded values that change every frame, so a lost or misdecoded frame shows.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.commands.can import fault_injection, run_server


@dataclass(frozen=True)
class Channel:
    name: str
    role: str
    location: str = ""


class RampRig:
    """Slow channels as smooth ramps plus seeded noise, 10 samples per second of simulated time."""

    slow_channels = [Channel("temp_front", "bearing_temperature", "front_bearing"),
                     Channel("temp_rear", "bearing_temperature", "rear_bearing"),
                     Channel("temp_ambient", "ambient_temperature", "room"),
                     Channel("speed", "spindle_speed"),
                     Channel("heater_power", "heater_power", "heater")]

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)
        self.time_s = 0.0
        self.setpoint_C = 30.0
        self.speed_rpm = 0.0

    def set_setpoint(self, temperature_C: float) -> None:
        self.setpoint_C = temperature_C

    def set_speed(self, speed_rpm: float) -> None:
        self.speed_rpm = speed_rpm

    def advance(self, duration_s: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        t = self.time_s + np.arange(1, round(duration_s * 10) + 1) / 10
        self.time_s = float(t[-1]) if len(t) else self.time_s
        noise = self.rng.normal(0.0, 0.05, (5, len(t)))
        return {"temp_front": (t, 22 + 0.1 * t + noise[0]),
                "temp_rear": (t, 21 + 0.08 * t + noise[1]),
                "temp_ambient": (t, 20 + noise[2]),
                "speed": (t, self.speed_rpm + 10 * noise[3]),
                "heater_power": (t, 10 * (self.setpoint_C - 20) + 100 * np.abs(noise[4]))}


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=29536)
    p.add_argument("--channel", default="vcan0")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float)
    p.add_argument("--log", type=Path)
    p.add_argument("--drop-every", type=int, default=0)
    p.add_argument("--bus-off-at", type=float)
    p.add_argument("--bus-off-duration", type=float, default=0.5)
    a = p.parse_args()
    run_server(RampRig(a.seed), host=a.host, port=a.port, channel=a.channel, duration=a.duration,
               log=a.log, faults=fault_injection(a.drop_every, a.bus_off_at, a.bus_off_duration))


if __name__ == "__main__":
    main()
