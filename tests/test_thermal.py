"""rigsim.thermal against closed forms, energy conservation and controller specifications."""
import copy
import math
import time

import numpy as np
import pytest

from rigsim.errors import ConfigError
from rigsim.thermal import DEFAULT_THERMAL, PID, Heater, ThermalNetwork, ThermalSystem


def network_part(d):
    return {k: v for k, v in d.items() if k not in ("heater", "controller")}


def four_node(P_ambient=20.0, **initial):
    """heater -G1- A -G2- ambient; A -Gab- B -Gb- ambient."""
    return ThermalNetwork.from_dict({
        "ambient_C": P_ambient,
        "nodes": {"heater": {"capacity_J_per_K": 50.0}, "A": {"capacity_J_per_K": 800.0},
                  "B": {"capacity_J_per_K": 300.0}},
        "links": [{"between": ["heater", "A"], "conductance_W_per_K": 4.0},
                  {"between": ["A", "ambient"], "conductance_W_per_K": 0.5},
                  {"between": ["A", "B"], "conductance_W_per_K": 1.5},
                  {"between": ["B", "ambient"], "conductance_W_per_K": 0.25}],
        **initial,
    })


def test_steady_state_equals_series_parallel_closed_form():
    net = four_node()
    P, G1, G2, Gab, Gb, Ta = 30.0, 4.0, 0.5, 1.5, 0.25, 20.0
    rise_A = P / (G2 + Gab * Gb / (Gab + Gb))
    expected = {"A": Ta + rise_A, "heater": Ta + rise_A + P / G1,
                "B": Ta + rise_A * Gab / (Gab + Gb)}
    steady = net.steady_state_C(P)
    for node, value in expected.items():
        assert steady[node] == pytest.approx(value, rel=1e-12)
    # and the simulation gets there: 40 slowest time constants later
    net.step(40 * net.time_constants_s()[0], P)
    for node, value in expected.items():
        assert net.temperature_C(node) == pytest.approx(value, abs=1e-9)


@pytest.mark.parametrize("dt_s", [0.37, 10.0, 600.0])
def test_single_node_rc_step_is_exact_for_any_step(dt_s):
    C, G, P, Ta = 1200.0, 2.0, 50.0, 18.0
    net = ThermalNetwork({"heater": C}, [("heater", "ambient", G)], ambient_C=Ta)
    tau = C / G
    assert net.time_constants_s()[0] == pytest.approx(tau)
    for k in range(1, 40):
        net.step(dt_s, P)
        t = k * dt_s
        assert net.temperature_C("heater") == pytest.approx(
            Ta + P / G * (1 - math.exp(-t / tau)), rel=1e-12, abs=1e-12)


def test_energy_balance_of_a_controlled_run():
    system = ThermalSystem.from_dict(DEFAULT_THERMAL)
    system.set_setpoint(55.0)
    system.advance(5 * 3600.0)
    system.set_setpoint(30.0)
    system.network.ambient_C = 22.0  # the room warms: the account must still close
    system.advance(3 * 3600.0)
    net = system.network
    stored = net.stored_energy_J
    assert net.heater_energy_J > 1e5
    assert net.heater_energy_J == pytest.approx(stored + net.ambient_loss_J, rel=1e-9)


def test_energy_balance_single_node_closed_form():
    C, G, P, Ta = 500.0, 1.0, 10.0, 20.0
    net = ThermalNetwork({"heater": C}, [("heater", "ambient", G)], ambient_C=Ta)
    t = 1234.5
    net.step(t, P)
    tau = C / G
    # lost = G int (T - Ta) dt = P (t - tau (1 - exp(-t/tau)))
    assert net.ambient_loss_J == pytest.approx(P * (t - tau * (1 - math.exp(-t / tau))),
                                               rel=1e-10)


def test_default_network_time_constants_are_hours():
    net = ThermalNetwork.from_dict(network_part(DEFAULT_THERMAL))
    assert 1.0 < net.time_constants_s()[0] / 3600 < 4.0
    assert net.capacities_J_per_K[net.nodes.index("shaft")] == pytest.approx(2.03 * 460, rel=0.01)


@pytest.fixture(scope="module")
def soak():
    """The default rig from 20 C to a 40 C bearing setpoint, 12 h, one sample a minute."""
    system = ThermalSystem.from_dict(DEFAULT_THERMAL)
    system.set_setpoint(40.0)
    return system, system.advance(12 * 3600.0, 60.0)


def test_controller_settles_without_overshoot_and_within_limits(soak):
    system, trace = soak
    sensor = trace.node("front_bearing")
    assert sensor.max() < 40.0 + 0.1  # stated bound: overshoot below 0.1 K
    t_h = trace.t_s / 3600
    assert np.all(np.abs(sensor[t_h >= 1.5] - 40.0) < 0.1)
    assert np.all((trace.heater_power_W >= 0) & (trace.heater_power_W <= 150.0))
    assert trace.heater_power_W[0] == 150.0  # saturated at first
    # the final power is the heat loss at balance
    net = system.network
    loss = net.ambient_conductances_W_per_K @ (trace.temperatures_C[-1] - net.ambient_C)
    assert trace.heater_power_W[-1] == pytest.approx(loss, rel=1e-3)


def test_balance_takes_hours(soak):
    _, trace = soak
    final = trace.temperatures_C[-1]
    deviation = np.abs(trace.temperatures_C - final).max(axis=1)
    t_h = trace.t_s / 3600
    assert deviation[t_h <= 2.5].max() > 0.3  # the shaft lags the controlled bearing for hours
    assert deviation[t_h >= 8.0].max() < 0.01  # the paper's 8 h soak is enough
    assert final[trace.nodes.index("shaft")] < final[trace.nodes.index("housing")]


def test_samples_match_step_by_step_propagation():
    a, b = ThermalSystem.from_dict(DEFAULT_THERMAL), ThermalSystem.from_dict(DEFAULT_THERMAL)
    a.set_setpoint(35.0)
    b.set_setpoint(35.0)
    trace = a.advance(600.0, 0.1)
    assert len(trace.t_s) == 6000
    np.testing.assert_allclose(trace.t_s[:3], [0.1, 0.2, 0.3])
    rows = []
    for _ in range(3):  # three 200 s pieces, sampling the end of each
        b.advance(200.0)
        rows.append(list(b.network.temperatures_C.values()))
    np.testing.assert_allclose(trace.temperatures_C[[1999, 3999, 5999]], rows, rtol=1e-12)


def test_sampling_grid_and_partial_advances():
    a, b = ThermalSystem.from_dict(DEFAULT_THERMAL), ThermalSystem.from_dict(DEFAULT_THERMAL)
    a.set_setpoint(45.0)
    b.set_setpoint(45.0)
    slow = a.advance(120.0, 5.0)  # samples every 5 s, control every 1 s
    np.testing.assert_allclose(slow.t_s, np.arange(1, 25) * 5.0)
    pieces = [b.advance(d, 5.0) for d in (2.5, 40.2, 77.3)]  # off-grid pieces, same clock
    t = np.concatenate([p.t_s for p in pieces])
    T = np.concatenate([p.temperatures_C for p in pieces])
    np.testing.assert_allclose(t, slow.t_s)
    np.testing.assert_allclose(T, slow.temperatures_C, rtol=1e-12)
    with pytest.raises(ConfigError, match="multiples of one another"):
        a.advance(10.0, 0.3)


def test_pid_anti_windup_and_limits():
    pid = PID(kp_W_per_K=10.0, ki_W_per_K_s=0.5, output_min_W=0.0, output_max_W=100.0)
    outputs = [pid.update(100.0, 20.0, 1.0) for _ in range(1000)]
    assert max(outputs) == 100.0
    assert pid.integral_W <= 100.0  # frozen once saturated, not 0.5 * 80 * 1000
    # the error reverses: without windup the output leaves saturation at once
    assert pid.update(100.0, 100.5, 1.0) < 100.0
    assert pid.update(0.0, 50.0, 1.0) == 0.0
    heater = Heater(max_power_W=150.0)
    assert heater.power(-5.0) == 0.0 and heater.power(1e4) == 150.0 and heater.power(42.0) == 42.0


def test_pid_proportional_integral_derivative_terms():
    pid = PID(kp_W_per_K=2.0, ki_W_per_K_s=0.1, kd_W_s_per_K=5.0, output_max_W=1e6)
    assert pid.update(10.0, 0.0, 1.0) == pytest.approx(2 * 10 + 0.1 * 10)
    # measurement rises by 1 K in 1 s: derivative on measurement -5 W, integral + 0.9
    assert pid.update(10.0, 1.0, 1.0) == pytest.approx(2 * 9 + 0.1 * 19 - 5.0)


def test_eight_hour_soak_costs_well_under_a_second():
    system = ThermalSystem.from_dict(DEFAULT_THERMAL)
    system.set_setpoint(60.0)
    start = time.process_time()
    system.advance(8 * 3600.0)
    cpu = time.process_time() - start
    assert system.time_s == pytest.approx(8 * 3600.0)
    assert cpu < 2.0  # typically 0.25 s; a small-step Euler loop would take minutes


def bad(mutate):
    d = copy.deepcopy(DEFAULT_THERMAL)
    mutate(d)
    return d


@pytest.mark.parametrize("mutate,message", [
    (lambda d: d.update(ambiant_C=20), r"thermal.ambiant_C: unknown key"),
    (lambda d: d.pop("ambient_C"), r"thermal.ambient_C: missing value"),
    (lambda d: d["nodes"]["shaft"].update(capacity_J_per_K=-1.0),
     r"thermal.nodes.shaft.capacity_J_per_K = -1.0: must be > 0"),
    (lambda d: d["links"][0].update(conductance_W_per_K=-2.0),
     r"thermal.links\[0\].conductance_W_per_K = -2.0: must be >= 0"),
    (lambda d: d["links"][1].update(between=["housing", "motor"]),
     r"thermal.links\[1\].between: unknown node 'motor'"),
    (lambda d: d["links"][2].pop("conductance_W_per_K"),
     r"thermal.links\[2\].conductance_W_per_K: missing value"),
    (lambda d: d["heater"].update(max_power_W=0.0), r"thermal.heater.max_power_W = 0.0"),
    (lambda d: d["controller"].update(sensor_node="spindle"),
     r"thermal.controller.sensor_node = 'spindle': not a node"),
    (lambda d: d["controller"].update(kp=3.0), r"thermal.controller.kp: unknown key"),
    (lambda d: d["nodes"].update(island={"capacity_J_per_K": 10.0}),
     r"thermal.links: node\(s\) island have no path to the ambient"),
    (lambda d: d["nodes"]["heater"].update(capacity_J_per_K="lots"),
     r"thermal.nodes.heater.capacity_J_per_K = 'lots': a finite number"),
])
def test_bad_configuration_names_the_key(mutate, message):
    with pytest.raises(ConfigError, match=message):
        ThermalSystem.from_dict(bad(mutate))
