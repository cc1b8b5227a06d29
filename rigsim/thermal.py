"""Heater, temperature controller and a lumped thermal network, in simulated time.

The network: nodes i with heat capacities C_i (J/K), linked by thermal conductances G_ij (W/K),
some linked to the ambient (a fixed-temperature boundary, T_amb); the heater's electric power P
enters its node:

    C dT/dt = -L T + g_amb T_amb + e_heater P,     L = conductance Laplacian + diag(g_amb)

Linear with constant coefficients, so over a step of length h with P and T_amb held (zero-order
hold) the solution is exact: T(h) = Phi(h) T(0) + Gamma(h) [P, T_amb], from one matrix exponential
of the augmented system (Van Loan 1978, IEEE TAC 23, 395). The same exponential integrates T over
the step, which gives the heat lost to the ambient exactly, hence an exact energy account
(heater energy = stored + lost). A step costs one small matrix-vector product whatever its length;
the exponentials are cached per step length.

Temperatures are in degC at the interface (the network is linear, so degC and K differences are
the same); powers in W, times in s.

The default values (DEFAULT_THERMAL) describe the paper's rig as modelled here: a 2.03 kg steel
shaft, a 4 kg steel housing, two B7007C bearings, a 150 W band heater clamped on the housing
between the bearings, the bearing area lagged; see docs/thermal.md for where each value comes
from.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from rigsim.errors import ConfigError
from rigsim.tomlfile import check_keys

__all__ = [
    "AMBIENT",
    "DEFAULT_THERMAL",
    "PID",
    "Heater",
    "ThermalNetwork",
    "ThermalSystem",
    "ThermalTrace",
]

AMBIENT = "ambient"

STEEL_SPECIFIC_HEAT_J_PER_KG_K = 460.0

DEFAULT_THERMAL = {
    "ambient_C": 20.0,
    "nodes": {
        # capacity = mass x 460 J/(kg K) (steel)
        "heater": {"capacity_J_per_K": 140.0},         # band heater + clamp ring, 0.3 kg
        "housing": {"capacity_J_per_K": 1840.0},       # bearing housing, 4.0 kg
        "front_bearing": {"capacity_J_per_K": 69.0},   # B7007C, 0.15 kg
        "rear_bearing": {"capacity_J_per_K": 69.0},    # B7007C, 0.15 kg
        "shaft": {"capacity_J_per_K": 934.0},          # the 2.03 kg shaft of rigsim.rotor
    },
    "links": [
        # conductances in W/K; see docs/thermal.md for the estimates
        {"between": ["heater", "housing"], "conductance_W_per_K": 5.0},
        {"between": ["housing", "front_bearing"], "conductance_W_per_K": 3.0},
        {"between": ["housing", "rear_bearing"], "conductance_W_per_K": 3.0},
        {"between": ["front_bearing", "shaft"], "conductance_W_per_K": 0.15},
        {"between": ["rear_bearing", "shaft"], "conductance_W_per_K": 0.15},
        {"between": ["housing", "ambient"], "conductance_W_per_K": 0.45},
        {"between": ["heater", "ambient"], "conductance_W_per_K": 0.05},
        {"between": ["shaft", "ambient"], "conductance_W_per_K": 0.03},
    ],
    "heater": {"node": "heater", "max_power_W": 150.0},
    "controller": {
        "sensor_node": "front_bearing",
        "kp_W_per_K": 25.0,
        "ki_W_per_K_s": 0.01,
        "kd_W_s_per_K": 0.0,
        "period_s": 1.0,
    },
}

_NETWORK_KEYS = {"ambient_C", "initial_C", "nodes", "links", "heater_node"}


# --- validation helpers ------------------------------------------------------------------------


def _number(value, where, *, minimum=None, positive=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{where} = {value!r}: a finite number is needed")
    if positive and not value > 0:
        raise ConfigError(f"{where} = {value}: must be > 0")
    if minimum is not None and value < minimum:
        raise ConfigError(f"{where} = {value}: must be >= {minimum}")
    return float(value)


# --- the network -------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Propagator:
    phi: np.ndarray       # T(h) = phi T0 + gamma u,   u = [P_heater, T_ambient]
    gamma: np.ndarray
    psi: np.ndarray       # int_0^h T dt = psi T0 + theta u
    theta: np.ndarray


class ThermalNetwork:
    """A lumped linear thermal network with a heater node and an ambient boundary."""

    def __init__(self, nodes: dict[str, float], links: list[tuple[str, str, float]], *,
                 ambient_C: float = 20.0, initial_C: float | dict[str, float] | None = None,
                 heater_node: str | None = None):
        """nodes: name -> heat capacity J/K; links: (node, node or "ambient", conductance W/K)."""
        if not nodes:
            raise ConfigError("thermal.nodes: at least one node is needed")
        self.nodes = tuple(nodes)
        if AMBIENT in self.nodes:
            raise ConfigError("thermal.nodes.ambient: 'ambient' is the boundary, not a node")
        self.capacities_J_per_K = np.array([float(nodes[n]) for n in self.nodes])
        if np.any(~(self.capacities_J_per_K > 0)) or not np.all(
                np.isfinite(self.capacities_J_per_K)):
            bad = self.nodes[int(np.argmin(self.capacities_J_per_K > 0))]
            raise ConfigError(f"thermal.nodes.{bad}.capacity_J_per_K = {nodes[bad]}: must be > 0")
        index = {n: i for i, n in enumerate(self.nodes)}
        n = len(self.nodes)
        laplacian = np.zeros((n, n))
        g_ambient = np.zeros(n)
        self.links = tuple((a, b, float(g)) for a, b, g in links)
        for k, (a, b, g) in enumerate(self.links):
            where = f"thermal.links[{k}]"
            for end in (a, b):
                if end != AMBIENT and end not in index:
                    raise ConfigError(f"{where}.between: unknown node {end!r} (nodes: "
                                      f"{', '.join(self.nodes)}, ambient)")
            if a == b:
                raise ConfigError(f"{where}.between = [{a!r}, {b!r}]: the two ends must differ")
            if not (math.isfinite(g) and g >= 0):
                raise ConfigError(f"{where}.conductance_W_per_K = {g}: must be >= 0")
            if AMBIENT in (a, b):
                g_ambient[index[b if a == AMBIENT else a]] += g
            else:
                i, j = index[a], index[b]
                laplacian[i, i] += g
                laplacian[j, j] += g
                laplacian[i, j] -= g
                laplacian[j, i] -= g
        self._index = index
        self.conductance_matrix_W_per_K = laplacian + np.diag(g_ambient)
        self.ambient_conductances_W_per_K = g_ambient
        isolated = [self.nodes[i] for i in _cut_off_from_ambient(laplacian, g_ambient)]
        if isolated:
            raise ConfigError(f"thermal.links: node(s) {', '.join(isolated)} have no path to the "
                              "ambient (their temperature would grow without bound)")
        self.heater_node = heater_node if heater_node is not None else (
            "heater" if "heater" in index else self.nodes[0])
        if self.heater_node not in index:
            raise ConfigError(f"thermal.heater.node = {self.heater_node!r}: not a node "
                              f"({', '.join(self.nodes)})")
        self.ambient_C = float(ambient_C)
        temps = np.full(n, self.ambient_C)
        if isinstance(initial_C, dict):
            for name, value in initial_C.items():
                if name not in index:
                    raise ConfigError(f"thermal.initial_C.{name}: unknown node")
                temps[index[name]] = float(value)
        elif initial_C is not None:
            temps[:] = float(initial_C)
        self._T = temps
        self._T_start = temps.copy()
        self.time_s = 0.0
        self.heater_energy_J = 0.0
        self.ambient_loss_J = 0.0
        self._cache: dict[float, _Propagator] = {}
        self._sample_cache: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        c_inv = 1.0 / self.capacities_J_per_K
        self._A = -(c_inv[:, None] * self.conductance_matrix_W_per_K)
        e_heater = np.zeros(n)
        e_heater[index[self.heater_node]] = 1.0
        self._B = np.column_stack([e_heater, g_ambient]) * c_inv[:, None]

    @classmethod
    def from_dict(cls, d: dict, where: str = "thermal") -> ThermalNetwork:
        """From a rig-file table: ambient_C, initial_C (number or table per node, optional),
        nodes (table: name -> {capacity_J_per_K}), links (list of {between = [a, b],
        conductance_W_per_K}; b may be "ambient"), heater_node (optional, default "heater")."""
        check_keys(d, _NETWORK_KEYS, {"ambient_C", "nodes", "links"}, where)
        ambient = _number(d["ambient_C"], f"{where}.ambient_C", minimum=-273.15)
        if not isinstance(d["nodes"], dict) or not d["nodes"]:
            raise ConfigError(f"{where}.nodes: a table of nodes is needed")
        nodes = {}
        for name, spec in d["nodes"].items():
            w = f"{where}.nodes.{name}"
            check_keys(spec, {"capacity_J_per_K"}, {"capacity_J_per_K"}, w)
            nodes[name] = _number(spec["capacity_J_per_K"], f"{w}.capacity_J_per_K",
                                  positive=True)
        if not isinstance(d["links"], (list, tuple)):
            raise ConfigError(f"{where}.links: a list of links is needed")
        links = []
        for k, link in enumerate(d["links"]):
            w = f"{where}.links[{k}]"
            check_keys(link, {"between", "conductance_W_per_K"},
                        {"between", "conductance_W_per_K"}, w)
            between = link["between"]
            if (not isinstance(between, (list, tuple)) or len(between) != 2
                    or not all(isinstance(x, str) for x in between)):
                raise ConfigError(f"{w}.between = {between!r}: two node names are needed")
            g = _number(link["conductance_W_per_K"], f"{w}.conductance_W_per_K", minimum=0.0)
            links.append((between[0], between[1], g))
        initial = d.get("initial_C")
        if isinstance(initial, dict):
            initial = {k: _number(v, f"{where}.initial_C.{k}", minimum=-273.15)
                       for k, v in initial.items()}
        elif initial is not None:
            initial = _number(initial, f"{where}.initial_C", minimum=-273.15)
        heater_node = d.get("heater_node")
        try:
            return cls(nodes, links, ambient_C=ambient, initial_C=initial,
                       heater_node=heater_node)
        except ConfigError as exc:
            raise ConfigError(str(exc).replace("thermal.", f"{where}.", 1)) from None

    # state ------------------------------------------------------------------------------------
    @property
    def temperatures_C(self) -> dict[str, float]:
        return {n: float(t) for n, t in zip(self.nodes, self._T)}

    def temperature_C(self, node: str) -> float:
        return float(self._T[self._node(node)])

    @property
    def stored_energy_J(self) -> float:
        """Heat stored since the start (relative to the initial temperatures)."""
        return float(self.capacities_J_per_K @ (self._T - self._T_start))

    def _node(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise ConfigError(f"thermal: unknown node {name!r} ({', '.join(self.nodes)})") from None

    # physics ----------------------------------------------------------------------------------
    def steady_state_C(self, heater_power_W: float, ambient_C: float | None = None
                       ) -> dict[str, float]:
        """Equilibrium temperatures: the solution of L T = g_amb T_amb + e_heater P."""
        t_amb = self.ambient_C if ambient_C is None else float(ambient_C)
        rhs = self.capacities_J_per_K * (self._B @ np.array([heater_power_W, t_amb]))
        T = np.linalg.solve(self.conductance_matrix_W_per_K, rhs)
        return {n: float(t) for n, t in zip(self.nodes, T)}

    def time_constants_s(self) -> np.ndarray:
        """-1 / eigenvalues of C^-1 L, slowest first."""
        rates = np.linalg.eigvals(self._A).real
        return np.sort(-1.0 / rates)[::-1]

    def _propagator(self, h_s: float) -> _Propagator:
        key = round(h_s, 9)  # step lengths equal to 1 ns share one exponential
        prop = self._cache.get(key)
        if prop is None:
            h_s = key
            n, m = self._A.shape[0], self._B.shape[1]
            aug = np.zeros((2 * n + m, 2 * n + m))
            aug[:n, :n] = self._A
            aug[:n, n:n + m] = self._B
            aug[n + m:, :n] = np.eye(n)  # d/dt (int T) = T
            ex = scipy.linalg.expm(aug * h_s)
            prop = _Propagator(phi=ex[:n, :n], gamma=ex[:n, n:n + m],
                               psi=ex[n + m:, :n], theta=ex[n + m:, n:n + m])
            if len(self._cache) > 256:
                self._cache.clear()
            self._cache[key] = prop
        return prop

    def step(self, dt_s: float, heater_power_W: float) -> dict[str, float]:
        """Advance dt_s with the heater power and ambient held; exact. Returns temperatures_C."""
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise ConfigError(f"thermal step: dt_s = {dt_s} must be >= 0")
        if not math.isfinite(heater_power_W):
            raise ConfigError(f"thermal step: heater_power_W = {heater_power_W} is not finite")
        self._advance(dt_s, float(heater_power_W))
        return self.temperatures_C

    def _advance(self, h_s: float, power_W: float) -> None:
        if h_s == 0:
            return
        prop = self._propagator(h_s)
        u = np.array([power_W, self.ambient_C])
        integral = prop.psi @ self._T + prop.theta @ u
        self._T = prop.phi @ self._T + prop.gamma @ u
        self.heater_energy_J += power_W * h_s
        self.ambient_loss_J += float(self.ambient_conductances_W_per_K
                                     @ (integral - self.ambient_C * h_s))
        self.time_s += h_s

    def _sample_within(self, offsets_s: np.ndarray, power_W: float) -> np.ndarray:
        """Temperatures at offsets (0, h] from now under the held inputs, without advancing."""
        key = tuple(np.round(offsets_s, 9).tolist())
        stack = self._sample_cache.get(key)
        if stack is None:
            props = [self._propagator(off) for off in key]
            stack = (np.stack([p.phi for p in props]), np.stack([p.gamma for p in props]))
            if len(self._sample_cache) > 64:
                self._sample_cache.clear()
            self._sample_cache[key] = stack
        u = np.array([power_W, self.ambient_C])
        return stack[0] @ self._T + stack[1] @ u


def _cut_off_from_ambient(laplacian: np.ndarray, g_ambient: np.ndarray) -> list[int]:
    """Indices of the nodes with no conducting path to the ambient."""
    n = len(g_ambient)
    reached = set(np.flatnonzero(g_ambient > 0).tolist())
    frontier = list(reached)
    while frontier:
        i = frontier.pop()
        for j in np.flatnonzero(laplacian[i] < 0):
            if int(j) not in reached:
                reached.add(int(j))
                frontier.append(int(j))
    return [i for i in range(n) if i not in reached]


# --- heater and controller -----------------------------------------------------------------------

@dataclass(frozen=True)
class Heater:
    """An electric heater: the power it delivers is the command clipped to [0, max_power_W]."""

    max_power_W: float
    node: str = "heater"

    def __post_init__(self):
        if not (math.isfinite(self.max_power_W) and self.max_power_W > 0):
            raise ConfigError(f"thermal.heater.max_power_W = {self.max_power_W}: must be > 0")

    @classmethod
    def from_dict(cls, d: dict, where: str = "thermal.heater") -> Heater:
        check_keys(d, {"node", "max_power_W"}, {"max_power_W"}, where)
        return cls(max_power_W=_number(d["max_power_W"], f"{where}.max_power_W", positive=True),
                   node=str(d.get("node", "heater")))

    def power(self, command_W: float) -> float:
        return min(max(float(command_W), 0.0), self.max_power_W)


@dataclass
class PID:
    """Discrete PID with output limits and anti-windup.

    u = kp e + I + D, e = setpoint - measured. Integral by the rectangle rule, frozen while the
    output is saturated and the error would drive it further into saturation (conditional
    integration, Astrom & Hagglund, "Advanced PID control", 2006, sec. 3.5); the derivative acts
    on the measurement (no kick on a setpoint step), low-pass filtered with derivative_filter_s.
    """

    kp_W_per_K: float
    ki_W_per_K_s: float = 0.0
    kd_W_s_per_K: float = 0.0
    output_min_W: float = 0.0
    output_max_W: float = math.inf
    derivative_filter_s: float = 0.0
    integral_W: float = field(default=0.0, init=False)
    _last_measured: float | None = field(default=None, init=False, repr=False)
    _derivative_W: float = field(default=0.0, init=False, repr=False)

    def __post_init__(self):
        for name in ("kp_W_per_K", "ki_W_per_K_s", "kd_W_s_per_K", "derivative_filter_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"thermal.controller.{name} = {value}: must be >= 0")
        if not self.output_min_W <= self.output_max_W:
            raise ConfigError(f"thermal.controller: output_min_W = {self.output_min_W} above "
                              f"output_max_W = {self.output_max_W}")

    def reset(self) -> None:
        self.integral_W = 0.0
        self._last_measured = None
        self._derivative_W = 0.0

    def update(self, setpoint_C: float, measured_C: float, dt_s: float) -> float:
        """The limited output (W) for this control period."""
        error = setpoint_C - measured_C
        if self._last_measured is not None and dt_s > 0 and self.kd_W_s_per_K:
            raw = -self.kd_W_s_per_K * (measured_C - self._last_measured) / dt_s
            alpha = dt_s / (self.derivative_filter_s + dt_s)
            self._derivative_W += alpha * (raw - self._derivative_W)
        self._last_measured = measured_C
        candidate = self.integral_W + self.ki_W_per_K_s * error * dt_s
        unlimited = self.kp_W_per_K * error + candidate + self._derivative_W
        pushing_up = unlimited > self.output_max_W and error > 0
        pushing_down = unlimited < self.output_min_W and error < 0
        if not (pushing_up or pushing_down):
            self.integral_W = candidate
        output = self.kp_W_per_K * error + self.integral_W + self._derivative_W
        return min(max(output, self.output_min_W), self.output_max_W)


# --- the controlled system -----------------------------------------------------------------------

@dataclass(frozen=True)
class ThermalTrace:
    """Samples of an advance: t_s (n,), temperatures_C (n, n_nodes) in the order of nodes,
    heater_power_W (n,) the power held over the interval ending at each sample."""

    t_s: np.ndarray
    nodes: tuple[str, ...]
    temperatures_C: np.ndarray
    heater_power_W: np.ndarray

    def node(self, name: str) -> np.ndarray:
        return self.temperatures_C[:, self.nodes.index(name)]


class ThermalSystem:
    """Network + heater + PID measuring one node (a thermocouple) every period_s.

    The controller samples the sensor node at t = k period_s, and the heater holds the power
    until the next sample (zero-order hold), so the simulation is exact at any duration.
    """

    def __init__(self, network: ThermalNetwork, heater: Heater, pid: PID, sensor_node: str,
                 period_s: float = 1.0):
        if heater.node != network.heater_node:
            raise ConfigError(f"thermal.heater.node = {heater.node!r} is not the network's "
                              f"heater node {network.heater_node!r}")
        network._node(sensor_node)
        if not (math.isfinite(period_s) and period_s > 0):
            raise ConfigError(f"thermal.controller.period_s = {period_s}: must be > 0")
        self.network, self.heater, self.pid = network, heater, pid
        self.sensor_node, self.period_s = sensor_node, float(period_s)
        self.setpoint_C: float | None = None
        self.power_W = 0.0
        self._next_control_s = network.time_s

    @classmethod
    def from_dict(cls, d: dict, where: str = "thermal") -> ThermalSystem:
        """The rig file's [thermal] table: the network keys plus [heater] and [controller]
        (sensor_node, kp_W_per_K, ki_W_per_K_s, kd_W_s_per_K, derivative_filter_s, period_s)."""
        check_keys(d, _NETWORK_KEYS - {"heater_node"} | {"heater", "controller"},
                    {"heater", "controller"}, where)
        heater = Heater.from_dict(d["heater"], f"{where}.heater")
        net_d = {k: v for k, v in d.items() if k not in ("heater", "controller")}
        network = ThermalNetwork.from_dict({**net_d, "heater_node": heater.node}, where)
        c = d["controller"]
        w = f"{where}.controller"
        check_keys(c, {"sensor_node", "kp_W_per_K", "ki_W_per_K_s", "kd_W_s_per_K",
                        "derivative_filter_s", "period_s"}, {"sensor_node", "kp_W_per_K"}, w)
        if c["sensor_node"] not in network.nodes:
            raise ConfigError(f"{w}.sensor_node = {c['sensor_node']!r}: not a node "
                              f"({', '.join(network.nodes)})")
        gains = {k: _number(c.get(k, 0.0), f"{w}.{k}", minimum=0.0)
                 for k in ("kp_W_per_K", "ki_W_per_K_s", "kd_W_s_per_K", "derivative_filter_s")}
        period = _number(c.get("period_s", 1.0), f"{w}.period_s", positive=True)
        pid = PID(**gains, output_min_W=0.0, output_max_W=heater.max_power_W)
        return cls(network, heater, pid, c["sensor_node"], period)

    @property
    def time_s(self) -> float:
        return self.network.time_s

    def set_setpoint(self, setpoint_C: float | None) -> None:
        """None switches the heater off (the controller is reset)."""
        self.setpoint_C = None if setpoint_C is None else float(setpoint_C)
        if setpoint_C is None:
            self.pid.reset()

    def advance(self, duration_s: float, sample_period_s: float | None = None) -> ThermalTrace:
        """Run duration_s of simulated time; samples on the grid k * sample_period_s of the
        system's clock within (now, now + duration] (none when sample_period_s is None)."""
        if not (math.isfinite(duration_s) and duration_s >= 0):
            raise ConfigError(f"thermal advance: duration_s = {duration_s} must be >= 0")
        if sample_period_s is not None:
            if not sample_period_s > 0:
                raise ConfigError(f"thermal advance: sample_period_s = {sample_period_s} "
                                  "must be > 0")
            ratio = max(self.period_s, sample_period_s) / min(self.period_s, sample_period_s)
            if abs(ratio - round(ratio)) > 1e-6:
                # aligned grids reuse a few cached exponentials; others would need one per sample
                raise ConfigError(f"thermal advance: sample_period_s = {sample_period_s} and the "
                                  f"control period_s = {self.period_s} must be multiples of "
                                  "one another")
        net = self.network
        t_end = net.time_s + duration_s
        eps = 1e-9 * max(1.0, abs(t_end))
        times, temps, powers = [], [], []
        sensor = net._node(self.sensor_node)
        while net.time_s < t_end - eps:
            if net.time_s >= self._next_control_s - eps:
                if self.setpoint_C is None:
                    self.power_W = 0.0
                else:
                    command = self.pid.update(self.setpoint_C, float(net._T[sensor]), self.period_s)
                    self.power_W = self.heater.power(command)
                self._next_control_s += self.period_s
            seg_end = min(self._next_control_s, t_end)
            if seg_end - net.time_s <= eps:  # a control instant within rounding: next period
                net.time_s = seg_end
                continue
            if sample_period_s is not None:
                k0 = math.floor(net.time_s / sample_period_s + 1e-9) + 1
                k1 = math.floor(seg_end / sample_period_s + 1e-9)
                if k1 >= k0:
                    grid = np.arange(k0, k1 + 1) * sample_period_s
                    offsets = np.round(grid - net.time_s, 9)
                    times.append(grid)
                    temps.append(net._sample_within(offsets, self.power_W))
                    powers.append(np.full(len(grid), self.power_W))
            net._advance(seg_end - net.time_s, self.power_W)
            net.time_s = seg_end  # no drift of the clock from summing steps
        if times:
            t, T, p = np.concatenate(times), np.concatenate(temps), np.concatenate(powers)
        else:
            t, T, p = np.zeros(0), np.zeros((0, len(net.nodes))), np.zeros(0)
        return ThermalTrace(t_s=t, nodes=net.nodes, temperatures_C=T, heater_power_W=p)
