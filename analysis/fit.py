"""Model against experiment: fit the bearing-and-shaft model to the measured stiffness trend.

The measured quantity is the radial system stiffness at the hammer point (the static stiffness of
each impact run, SCHEMA.md section 2, with its bootstrap interval) against the run's bearing
temperature. The model predicts it from first principles (:func:`system_stiffness`): the bearing
state of ``rigsim.bearing`` at that temperature (preload mode, and the thermal interference of
shaft against housing as an extra axial approach ``axial_offset_m = rate * (T - T_ref)``), the
bearing's radial stiffness in series with its housing, and the shaft of ``rigsim.rotor``.

Which explanation do the data support? Each candidate is a :class:`Explanation` with its own free
parameters, fitted by weighted least squares (``scipy.optimize.least_squares``, residuals
``(k_model - k_measured) / sigma``):

- ``ball-growth``: the paper's mechanism -- the balls and rings grow at a constant (spring) preload,
  no interference; only the housing stiffness is free (it sets the level).
- ``interference``: the preload is set by position (rigid/elastic mode) and grows with the thermal
  interference rate; the rate, the housing stiffness and the nominal preload are free, as far as the
  data determine them.
- ``linear``: the empirical line ``k = k_ref + slope (T - T_ref)`` -- no mechanism, the reference
  misfit and the fitted line of the report.

Intervals: the covariance is ``(J^T J)^-1 s^2`` with ``J`` the Jacobian of the weighted residuals at
the optimum and ``s^2 = chi^2 / dof`` the residual variance; 95 % intervals use the Student t
quantile with ``dof = n - p`` (as ``scipy.optimize.curve_fit`` with ``absolute_sigma=False``).

Identifiability: from the singular values of the scaled Jacobian (rank, condition number), the
parameter correlations and the relative width of the intervals. A parameter the data do not
determine is fixed at its nominal value, the fit is repeated, and a warning says so -- the other
intervals would otherwise be meaningless.

Misfit: ``chi^2`` with the measured intervals (not rescaled), its p-value, and the small-sample
Akaike criterion ``AICc = chi^2 + 2p + 2p(p+1)/(n-p-1)`` (Gaussian errors of known variance, the
constant common to all models dropped). Differences of AICc above 10 are decisive, 4-10 clear,
below 4 undecided (Burnham & Anderson, "Model Selection and Multimodel Inference", 2002, ch. 2.6).

References: P. R. Bevington, D. K. Robinson, "Data Reduction and Error Analysis", 3rd ed., ch. 8;
Press et al., "Numerical Recipes", 3rd ed., section 15.5-15.6.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from rigsim.errors import AnalysisError

ProgressCallback = Callable[[float, str], None]

Z95 = 1.959963984540054          # normal quantile for a bootstrap 95 % interval
CORRELATION_LIMIT = 0.995        # |rho| above this: the pair trades off, one is not identifiable
RELATIVE_WIDTH_LIMIT = 1.5       # 95 % half-width above this multiple of the parameter's scale
SINGULAR_LIMIT = 1e-7            # singular value ratio below this: the Jacobian is rank deficient
# The static-stiffness estimator's systematic error: against the simulator's truth on the shipped
# campaign its errors were -0.06 % to +0.13 % (10 hits per run) and -0.28 % to +0.10 % (5 hits),
# common in sign within a campaign, while the bootstrap intervals were 0.04-0.26 % wide. 0.2 % (one
# standard deviation) covers it; the analysis issue's own acceptance is 2 % against the truth.
SYSTEMATIC_FRACTION = 0.002


# ---- the measured points -----------------------------------------------------------------------

@dataclass(frozen=True)
class StiffnessData:
    """Measured static stiffness of each impact run against its bearing temperature."""

    run_ids: tuple[str, ...]
    temperature_C: np.ndarray
    stiffness_N_per_m: np.ndarray
    sigma_N_per_m: np.ndarray            # one standard deviation (the 95 % interval / 2 / 1.96)
    weighted: bool = True                # False: no run had an interval, all sigma equal
    warnings: tuple[str, ...] = ()
    # one standard deviation of an error common to every run, as a fraction of the stiffness
    # (the estimator's systematic error, which the bootstrap over hits cannot see); it enters the
    # parameters' covariance as a fully correlated error (GUM type B), not the weights
    systematic_fraction: float = 0.0

    @property
    def n(self) -> int:
        return len(self.run_ids)

    @classmethod
    def from_result(cls, result: dict, *,
                    systematic_fraction: float = SYSTEMATIC_FRACTION) -> StiffnessData:
        """The impact runs of a SCHEMA.md section 2 result that have a stiffness and temperature.

        Runs whose stiffness or temperature is null are left out with a warning; a run without an
        interval takes the median standard deviation of the others (warned); with none at all the
        points are equally weighted and the intervals come from the scatter alone.
        """
        warnings: list[str] = []
        ids, temps, values, sigmas = [], [], [], []
        for run in result.get("runs", []):
            if run.get("kind") != "impact":
                continue
            run_id = run.get("run_id", "?")
            k = run.get("static_stiffness_N_per_m")
            temperature = run.get("temperature_C")
            if k is None or temperature is None:
                what = "static stiffness" if k is None else "temperature"
                warnings.append(f"{run_id}: no {what}; left out of the fit")
                continue
            ci = run.get("static_stiffness_ci95_N_per_m")
            sigma = math.nan
            if ci is not None and None not in ci and ci[1] > ci[0]:
                sigma = (ci[1] - ci[0]) / (2.0 * Z95)
            ids.append(run_id)
            temps.append(float(temperature))
            values.append(float(k))
            sigmas.append(sigma)
        sigma = np.asarray(sigmas, dtype=float)
        weighted = bool(np.isfinite(sigma).any())
        if not weighted:
            if ids:
                warnings.append("no impact run has a stiffness interval: the fit is unweighted and "
                                "its intervals come from the scatter of the points alone")
            sigma = np.ones(len(ids))
        elif not np.isfinite(sigma).all():
            fill = float(np.median(sigma[np.isfinite(sigma)]))
            for run_id, s in zip(ids, sigma):
                if not np.isfinite(s):
                    warnings.append(f"{run_id}: no stiffness interval; weighted with the median "
                                    f"standard deviation of the others ({fill:.3g} N/m)")
            sigma = np.where(np.isfinite(sigma), sigma, fill)
        return cls(tuple(ids), np.asarray(temps), np.asarray(values), sigma, weighted,
                   tuple(warnings), float(systematic_fraction))


# ---- a fittable explanation ------------------------------------------------------------------

@dataclass(frozen=True)
class Parameter:
    """A parameter an explanation may fit: nominal value, scale (its typical magnitude), bounds."""

    name: str
    unit: str
    nominal: float
    scale: float
    lower: float = -math.inf
    upper: float = math.inf
    label: str = ""


Predictor = Callable[[dict[str, float], np.ndarray], np.ndarray]
"""predict(parameters, temperature_C) -> stiffness_N_per_m, vectorised over temperature."""


@dataclass(frozen=True)
class Explanation:
    """A model of k(T): its name, a sentence for the report, the predictor and its parameters."""

    name: str
    description: str
    predict: Predictor
    parameters: tuple[Parameter, ...]       # the candidates for fitting
    fixed: dict[str, float] = field(default_factory=dict)   # held at these values


@dataclass(frozen=True)
class FittedParameter:
    name: str
    unit: str
    value: float
    std: float | None                      # None when held fixed
    ci95: tuple[float, float] | None
    free: bool
    label: str = ""
    note: str = ""


@dataclass
class ModelFit:
    """One explanation fitted to the data."""

    name: str
    description: str
    parameters: list[FittedParameter]
    temperature_C: np.ndarray
    prediction_N_per_m: np.ndarray
    residuals_N_per_m: np.ndarray           # measured - model
    normalized_residuals: np.ndarray        # (measured - model) / sigma
    chi2: float
    dof: int
    p_value: float | None                   # of chi2 with dof degrees of freedom (None if dof 0)
    aicc: float | None                      # None when n <= p + 1
    covariance: np.ndarray                  # of the free parameters, in their units
    correlation: np.ndarray
    condition_number: float
    rank: int
    warnings: list[str]
    _explanation: Explanation = field(repr=False, default=None)

    @property
    def free_names(self) -> list[str]:
        return [p.name for p in self.parameters if p.free]

    @property
    def values(self) -> dict[str, float]:
        """Every value the predictor takes: the parameters and the explanation's constants."""
        return {**self._explanation.fixed, **{p.name: p.value for p in self.parameters}}

    @property
    def reduced_chi2(self) -> float | None:
        return self.chi2 / self.dof if self.dof > 0 else None

    def parameter(self, name: str) -> FittedParameter:
        for p in self.parameters:
            if p.name == name:
                return p
        raise KeyError(name)

    def predict(self, temperature_C) -> np.ndarray:
        """The fitted model's stiffness at these bearing temperatures (N/m)."""
        t = np.atleast_1d(np.asarray(temperature_C, dtype=float))
        return np.asarray(self._explanation.predict(self.values, t), dtype=float)

    def band(self, temperature_C, level: float = 0.95) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(prediction, lower, upper): the confidence band of the fitted curve (delta method)."""
        from scipy import stats

        t = np.atleast_1d(np.asarray(temperature_C, dtype=float))
        k = self.predict(t)
        free = self.free_names
        if not free:
            return k, k.copy(), k.copy()
        gradient = np.empty((len(t), len(free)))
        for j, name in enumerate(free):
            step = _step(self.parameter(name).value, _scale_of(self._explanation, name))
            shifted = dict(self.values)
            shifted[name] += step
            gradient[:, j] = (np.asarray(self._explanation.predict(shifted, t)) - k) / step
        variance = np.einsum("ij,jk,ik->i", gradient, self.covariance, gradient)
        half = stats.t.ppf(0.5 + level / 2.0, max(self.dof, 1)) * np.sqrt(np.maximum(variance, 0.0))
        return k, k - half, k + half

    def to_dict(self) -> dict:
        """JSON-able summary (no arrays of the band)."""
        return {
            "name": self.name, "description": self.description,
            "parameters": [
                {"name": p.name, "unit": p.unit, "value": p.value, "std": p.std,
                 "ci95": list(p.ci95) if p.ci95 else None, "free": p.free, "note": p.note}
                for p in self.parameters],
            "chi2": self.chi2, "dof": self.dof, "p_value": self.p_value, "aicc": self.aicc,
            "condition_number": self.condition_number, "rank": self.rank,
            "residuals_N_per_m": self.residuals_N_per_m.tolist(), "warnings": list(self.warnings),
        }


def _scale_of(explanation: Explanation, name: str) -> float:
    for p in explanation.parameters:
        if p.name == name:
            return p.scale
    return 1.0


def _step(value: float, scale: float) -> float:
    return 1e-4 * max(abs(value), abs(scale))


def fit_explanation(explanation: Explanation, data: StiffnessData, *,
                    initial: dict[str, float] | None = None) -> ModelFit:
    """Weighted least squares of one explanation; parameters the data do not determine are fixed.

    ``initial`` overrides the starting values (the nominal values otherwise). Raises AnalysisError
    when there are no points.
    """
    if data.n == 0:
        raise AnalysisError("no impact run with a static stiffness and a temperature: nothing to fit")
    nominal = {p.name: p.nominal for p in explanation.parameters}
    start = {**nominal, **(initial or {})}
    free = [p for p in explanation.parameters]
    notes: dict[str, str] = {}
    warnings: list[str] = []
    while True:
        if len(free) >= data.n:     # at least one degree of freedom left for the residual variance
            dropped = free[-1]
            notes[dropped.name] = (f"not fitted: {data.n} points cannot determine {len(free)} "
                                   "parameters")
            free = free[:-1]
            continue
        held = {name: nominal[name] for name in notes}      # what the data cannot determine
        solution = _least_squares(explanation, data, free, {**start, **held})
        weak = _unidentifiable(free, solution)
        if weak is None:
            break
        index, reason = weak
        notes[free[index].name] = f"not identifiable from these data ({reason})"
        free = free[:index] + free[index + 1:]
        start.update({p.name: solution.values[p.name] for p in free})   # warm start
    for name, note in notes.items():
        unit = next(p.unit for p in explanation.parameters if p.name == name)
        warnings.append(f"{explanation.name}: {name} {note}; held at its nominal "
                        f"{nominal[name]:.4g} {unit}")
    return _model_fit(explanation, data, free, solution, notes, warnings)


@dataclass
class _Solution:
    values: dict[str, float]
    jacobian_scaled: np.ndarray          # d(weighted residual) / d(parameter / scale)
    residual: np.ndarray                 # weighted
    covariance: np.ndarray               # of the free parameters, in their units
    singular_values: np.ndarray


def _least_squares(explanation: Explanation, data: StiffnessData, free: Sequence[Parameter],
                   start: dict[str, float]) -> _Solution:
    from scipy.optimize import least_squares

    fixed_values = {**start, **explanation.fixed}
    scales = np.array([p.scale for p in free])

    def values_of(x: np.ndarray) -> dict[str, float]:
        values = dict(fixed_values)
        values.update({p.name: float(xi * p.scale) for p, xi in zip(free, x)})
        return values

    def residual(x: np.ndarray) -> np.ndarray:
        model = np.asarray(explanation.predict(values_of(x), data.temperature_C), dtype=float)
        return (model - data.stiffness_N_per_m) / data.sigma_N_per_m

    if not free:
        r = residual(np.zeros(0))
        return _Solution(values_of(np.zeros(0)), np.zeros((data.n, 0)), r, np.zeros((0, 0)),
                         np.zeros(0))
    x0 = np.array([start[p.name] / p.scale for p in free])
    lower = np.array([p.lower / p.scale for p in free])
    upper = np.array([p.upper / p.scale for p in free])
    inset = 1e-6 * np.maximum(1.0, np.abs(x0))   # least_squares wants a start strictly inside
    x0 = np.where(x0 <= lower, lower + inset, np.where(x0 >= upper, upper - inset, x0))
    outcome = least_squares(residual, x0, bounds=(lower, upper), x_scale=1.0,
                            diff_step=1e-4, xtol=1e-8, ftol=1e-8, gtol=1e-8, max_nfev=100)
    jac = outcome.jac
    singular = np.linalg.svd(jac, compute_uv=False)
    dof = data.n - len(free)
    chi2 = float(outcome.fun @ outcome.fun)
    variance = chi2 / dof if dof > 0 else math.nan
    cov_scaled = np.linalg.pinv(jac.T @ jac) * variance
    covariance = cov_scaled * np.outer(scales, scales)
    return _Solution(values_of(outcome.x), jac, outcome.fun, covariance, singular)


def _identifiability_problem(free: Sequence[Parameter], jacobian_scaled: np.ndarray,
                             variance: float) -> tuple[int, str] | None:
    """(index of the worst-determined parameter, why) for the linearised fit, or None if all pass.

    Checks, in order: rank of the scaled Jacobian, pairwise correlation, width of the 95 %
    interval against the parameter's scale.
    """
    if not free:
        return None
    s = np.linalg.svd(jacobian_scaled, compute_uv=False)
    if s[-1] <= SINGULAR_LIMIT * s[0]:
        null_direction = np.abs(np.linalg.svd(jacobian_scaled)[2][-1])
        worst = int(np.nonzero(null_direction >= 0.3 * null_direction.max())[0][-1])
        return worst, f"the Jacobian is rank deficient, condition {s[0] / max(s[-1], 1e-300):.3g}"
    covariance = np.linalg.inv(jacobian_scaled.T @ jacobian_scaled) * (
        variance if math.isfinite(variance) else 1.0)
    relative = Z95 * np.sqrt(np.maximum(np.diag(covariance), 0.0))
    correlation = _correlation(covariance)
    np.fill_diagonal(correlation, 0.0)
    if len(free) > 1 and np.max(np.abs(correlation)) > CORRELATION_LIMIT:
        i, j = np.unravel_index(np.argmax(np.abs(correlation)), correlation.shape)
        worst = int(max(i, j))
        return worst, f"correlation {correlation[i, j]:+.4f} with {free[min(i, j)].name}"
    worst = int(np.argmax(relative))
    if relative[worst] > RELATIVE_WIDTH_LIMIT:
        return worst, (f"95 % half-width {relative[worst] * free[worst].scale:.3g} {free[worst].unit}"
                       f" exceeds its scale {free[worst].scale:.3g}")
    return None


def _unidentifiable(free: Sequence[Parameter], solution: _Solution) -> tuple[int, str] | None:
    """The free parameter to hold fixed, and why, or None when the data determine them all.

    Explanations list their parameters most important first, so the parameter given up is the
    least important one whose removal leaves a set the data determine (judged on the linearised
    fit at the current optimum); if no single removal does, the least important one goes.
    """
    n = solution.jacobian_scaled.shape[0]
    dof = n - len(free)
    variance = float(solution.residual @ solution.residual) / dof if dof > 0 else math.nan
    problem = _identifiability_problem(free, solution.jacobian_scaled, variance)
    if problem is None:
        return None
    reason = problem[1]
    for index in reversed(range(len(free))):
        keep = [i for i in range(len(free)) if i != index]
        rest = [free[i] for i in keep]
        if _identifiability_problem(rest, solution.jacobian_scaled[:, keep], variance) is None:
            return index, (reason if problem[0] == index else
                           f"the parameters are not determined together: {reason}; this one, "
                           "the least important, is held")
    return len(free) - 1, reason


def _systematic_covariance(free: Sequence[Parameter], data: StiffnessData,
                           solution: _Solution) -> np.ndarray:
    """Covariance of the free parameters from an error common to every run (a fraction of k).

    Scaling all measured stiffnesses by (1 + d) moves the linearised optimum by
    ``dx = (J^T J)^-1 J^T (d k / sigma)`` (scaled parameters); with d of standard deviation
    ``data.systematic_fraction`` that is the covariance ``s_d^2 dx dx^T``.
    """
    if not free or data.systematic_fraction <= 0:
        return np.zeros((len(free), len(free)))
    jac = solution.jacobian_scaled
    shift = np.linalg.pinv(jac.T @ jac) @ jac.T @ (data.stiffness_N_per_m / data.sigma_N_per_m)
    shift *= np.array([q.scale for q in free]) * data.systematic_fraction
    return np.outer(shift, shift)


def _correlation(covariance: np.ndarray) -> np.ndarray:
    std = np.sqrt(np.maximum(np.diag(covariance), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        correlation = covariance / np.outer(std, std)
    return np.nan_to_num(correlation)


def _model_fit(explanation: Explanation, data: StiffnessData, free: Sequence[Parameter],
               solution: _Solution, notes: dict[str, str], warnings: list[str]) -> ModelFit:
    from scipy import stats

    n, p = data.n, len(free)
    dof = n - p
    chi2 = float(solution.residual @ solution.residual)
    quantile = stats.t.ppf(0.975, dof) if dof > 0 else math.nan
    covariance = solution.covariance + _systematic_covariance(free, data, solution)
    std = np.sqrt(np.maximum(np.diag(covariance), 0.0))
    parameters = []
    free_index = {q.name: i for i, q in enumerate(free)}
    for q in explanation.parameters:
        value = solution.values[q.name]
        if q.name in free_index:
            s = float(std[free_index[q.name]])
            interval = (float(value - quantile * s), float(value + quantile * s))
            parameters.append(FittedParameter(q.name, q.unit, value, s, interval, True, q.label))
        else:
            parameters.append(FittedParameter(q.name, q.unit, value, None, None, False, q.label,
                                              notes.get(q.name, "held fixed")))
    prediction = np.asarray(explanation.predict(solution.values, data.temperature_C), dtype=float)
    residual = data.stiffness_N_per_m - prediction
    s = solution.singular_values
    aicc = chi2 + 2 * p + (2 * p * (p + 1) / (n - p - 1) if n - p - 1 > 0 else math.nan)
    fit = ModelFit(
        name=explanation.name, description=explanation.description, parameters=parameters,
        temperature_C=data.temperature_C.copy(), prediction_N_per_m=prediction,
        residuals_N_per_m=residual, normalized_residuals=residual / data.sigma_N_per_m,
        chi2=chi2, dof=dof,
        p_value=float(stats.chi2.sf(chi2, dof)) if dof > 0 and data.weighted else None,
        aicc=float(aicc) if math.isfinite(aicc) else None,
        covariance=covariance, correlation=_correlation(covariance),
        condition_number=float(s[0] / s[-1]) if len(s) and s[-1] > 0 else (
            math.inf if len(s) else 1.0),
        rank=int(np.sum(s > SINGULAR_LIMIT * s[0])) if len(s) else 0,
        warnings=warnings, _explanation=explanation)
    if dof > 0 and data.weighted and fit.p_value is not None and fit.p_value < 1e-3:
        fit.warnings.append(f"{explanation.name}: chi^2 = {chi2:.3g} for {dof} degrees of freedom "
                            f"(p = {fit.p_value:.2g}): the model does not describe these data "
                            "within their intervals")
    return fit


# ---- the empirical line ----------------------------------------------------------------------

def linear_explanation(data: StiffnessData, reference_C: float | None = None) -> Explanation:
    """k = k_ref + slope (T - T_ref): no mechanism, the reference line of the report."""
    t_ref = float(np.min(data.temperature_C)) if reference_C is None else float(reference_C)
    k_scale = float(np.mean(np.abs(data.stiffness_N_per_m))) if data.n else 1.0
    span = float(np.ptp(data.temperature_C)) if data.n > 1 else 1.0

    def predict(values: dict[str, float], temperature_C: np.ndarray) -> np.ndarray:
        return values["stiffness_ref_N_per_m"] + values["slope_N_per_m_per_C"] * (
            np.asarray(temperature_C) - t_ref)

    slope_scale = k_scale / max(span, 1.0)
    return Explanation(
        name="linear",
        description=f"empirical straight line k = k({t_ref:g} C) + slope (T - {t_ref:g} C)",
        predict=predict,
        parameters=(
            Parameter("stiffness_ref_N_per_m", "N/m", k_scale, k_scale, label=f"k at {t_ref:g} C"),
            Parameter("slope_N_per_m_per_C", "N/m/degC", 0.0, slope_scale, label="slope"),
        ))


# ---- comparing explanations -----------------------------------------------------------------

@dataclass
class Comparison:
    """Several explanations fitted to the same data, best first by AICc."""

    data: StiffnessData
    fits: list[ModelFit]
    preferred: str | None
    verdict: str
    warnings: list[str]

    def fit(self, name: str) -> ModelFit:
        for f in self.fits:
            if f.name == name:
                return f
        raise KeyError(name)

    def to_dict(self) -> dict:
        return {"preferred": self.preferred, "verdict": self.verdict,
                "run_ids": list(self.data.run_ids),
                "temperature_C": self.data.temperature_C.tolist(),
                "stiffness_N_per_m": self.data.stiffness_N_per_m.tolist(),
                "sigma_N_per_m": self.data.sigma_N_per_m.tolist(),
                "fits": [f.to_dict() for f in self.fits], "warnings": list(self.warnings)}


def compare(explanations: Sequence[Explanation], data: StiffnessData, *,
            mechanisms: Sequence[str] | None = None,
            progress: ProgressCallback | None = None) -> Comparison:
    """Fit each explanation; say which of the ``mechanisms`` (names; all when None) the data support.

    The verdict is decided by AICc among the mechanisms (the empirical line is a yardstick, not a
    mechanism), and a mechanism whose chi^2 p-value is below 0.001 is said not to describe the data.
    """
    fits = []
    for i, explanation in enumerate(explanations):
        if progress:
            progress(i / len(explanations), f"fitting {explanation.name}")
        fits.append(fit_explanation(explanation, data))
    if progress:
        progress(1.0, "fitted")
    warnings = list(data.warnings) + [w for f in fits for w in f.warnings]
    names = list(mechanisms) if mechanisms is not None else [f.name for f in fits]
    candidates = [f for f in fits if f.name in names]
    preferred, verdict = _verdict(candidates)
    order = sorted(fits, key=lambda f: math.inf if f.aicc is None else f.aicc)
    return Comparison(data, order, preferred, verdict, warnings)


def _verdict(fits: Sequence[ModelFit]) -> tuple[str | None, str]:
    """The preferred explanation by AICc, or by AIC when some have too few points for AICc."""
    if not fits:
        return None, "no explanation was fitted"
    use_aicc = all(f.aicc is not None for f in fits)
    criterion = "AICc" if use_aicc else "AIC"

    def score(f: ModelFit) -> float:
        return f.aicc if use_aicc else f.chi2 + 2 * len(f.free_names)

    ranked = sorted(fits, key=score)
    best = ranked[0]
    adequate = best.p_value is None or best.p_value >= 1e-3
    if len(ranked) == 1:
        return best.name, f"only {best.name} was fitted"
    gap = score(ranked[1]) - score(best)
    if gap >= 4:
        strength = "decisively" if gap > 10 else "clearly"
        text = f"the data support {best.name} {strength} over {ranked[1].name}"
    else:
        text = f"the data slightly favour {best.name} over {ranked[1].name}, not clearly"
    text += f" ({criterion} lower by {gap:.1f}"
    text += ")" if use_aicc else "; too few points for the small-sample AICc)"
    if not adequate:
        text += (f"; but even {best.name} misses the points beyond their intervals "
                 f"(chi^2/dof = {best.reduced_chi2:.2g})")
    return best.name, text


# ---- temperature for a target ------------------------------------------------------------------

@dataclass(frozen=True)
class Recommendation:
    """The bearing temperature setpoint that reaches a target, with its interval, or why not."""

    target: float
    target_unit: str
    what: str                                  # e.g. "static stiffness", "RMS of disp_nose_x at 5000 rpm"
    reachable: bool
    temperature_C: float | None
    ci95_C: tuple[float | None, float | None] | None   # None on a side: beyond the searched range
    basis: str                                 # the model or data the answer comes from
    message: str
    warnings: tuple[str, ...] = ()


def temperature_for_stiffness(fit: ModelFit, target_N_per_m: float, *,
                              range_C: tuple[float, float] = (20.0, 80.0),
                              step_C: float = 0.25) -> Recommendation:
    """Where the fitted model reaches ``target_N_per_m`` within ``range_C``.

    The temperature solves k(T) = target on the fitted curve; its 95 % interval is where the
    confidence band of the curve meets the target (the band's edges crossing the target bound the
    temperatures the fit cannot tell apart). Outside the measured temperatures it is an
    extrapolation, and says so.
    """
    if not math.isfinite(target_N_per_m) or target_N_per_m <= 0:
        raise AnalysisError(f"target stiffness must be a positive number of N/m, got {target_N_per_m}")
    lo_C, hi_C = range_C
    grid = np.arange(lo_C, hi_C + step_C / 2, step_C)
    k, lower, upper = fit.band(grid)
    what = "static stiffness"
    basis = f"{fit.name} model fitted to {len(fit.temperature_C)} impact runs"
    crossing = _first_crossing(grid, k, target_N_per_m)
    if crossing is None:
        reach = f"{k.min():.4g} to {k.max():.4g} N/m"
        return Recommendation(target_N_per_m, "N/m", what, False, None, None, basis,
                              f"out of reach: the fitted model gives {reach} between {lo_C:g} and "
                              f"{hi_C:g} C, not {target_N_per_m:.4g} N/m")
    edges = sorted(filter(lambda x: x is not None,
                          (_first_crossing(grid, lower, target_N_per_m),
                           _first_crossing(grid, upper, target_N_per_m))))
    rising = k[-1] >= k[0]
    if len(edges) == 2:
        ci = (edges[0], edges[1])
    elif len(edges) == 1:  # one band edge never reaches the target inside the range
        ci = (edges[0], None) if edges[0] <= crossing else (None, edges[0])
        if (upper if rising else lower)[0] >= target_N_per_m and ci[0] is None:
            ci = (lo_C, ci[1])
    else:
        ci = (None, None)
    warnings = []
    measured = (float(fit.temperature_C.min()), float(fit.temperature_C.max()))
    if not measured[0] - 1e-9 <= crossing <= measured[1] + 1e-9:
        warnings.append(f"{crossing:.1f} C lies outside the measured {measured[0]:.1f}-"
                        f"{measured[1]:.1f} C: an extrapolation of the model")
    ci_text = " to ".join("beyond the range" if c is None else f"{c:.1f}" for c in ci)
    message = (f"set the bearing temperature to {crossing:.1f} C (95 % interval {ci_text} C) "
               f"for {target_N_per_m:.4g} N/m")
    return Recommendation(target_N_per_m, "N/m", what, True, float(crossing), ci, basis, message,
                          tuple(warnings))


def _first_crossing(x: np.ndarray, y: np.ndarray, target: float) -> float | None:
    """The first x where y passes through target (linear interpolation), or None."""
    d = np.asarray(y) - target
    if d[0] == 0:
        return float(x[0])
    sign_change = np.nonzero(np.sign(d[:-1]) * np.sign(d[1:]) <= 0)[0]
    if len(sign_change) == 0:
        return None
    i = int(sign_change[0])
    if d[i + 1] == d[i]:
        return float(x[i])
    return float(x[i] + (x[i + 1] - x[i]) * d[i] / (d[i] - d[i + 1]))


@dataclass(frozen=True)
class VibrationPoint:
    run_id: str
    temperature_C: float
    speed_rpm: float
    signal: str
    role: str
    unit: str
    rms: float | None
    peak_to_peak: float | None


def vibration_points(result: dict) -> list[VibrationPoint]:
    """Every (run, signal) of the result's vibration runs, in the result's order."""
    points = []
    for run in result.get("runs", []):
        if run.get("kind") != "vibration" or run.get("temperature_C") is None:
            continue
        for name, metrics in (run.get("signals") or {}).items():
            points.append(VibrationPoint(run.get("run_id", "?"), float(run["temperature_C"]),
                                         float(run.get("speed_rpm") or 0.0), name,
                                         metrics.get("role", ""), metrics.get("unit", ""),
                                         metrics.get("rms"), metrics.get("peak_to_peak")))
    return points


def temperature_for_vibration_change(result: dict, target_percent: float, *,
                                     speed_rpm: float | None = None, signal: str | None = None,
                                     metric: str = "rms") -> list[Recommendation]:
    """Where the measured vibration trend reaches ``target_percent`` change from its coldest run.

    One answer per speed and signal (those given, or all displacement signals when ``signal`` is
    None). Vibration against temperature is not a straight line (it saturates once every ball is
    loaded), so the answer interpolates between the measured temperatures and its interval is the
    pair of measured temperatures that bracket the target; there is no extrapolation.
    """
    if metric not in ("rms", "peak_to_peak"):
        raise AnalysisError(f"metric must be 'rms' or 'peak_to_peak', got {metric!r}")
    points = vibration_points(result)
    if not points:
        raise AnalysisError("the result has no vibration runs with a temperature: no vibration trend")
    if signal is None:
        chosen = [p for p in points if p.role == "displacement"] or points
    else:
        chosen = [p for p in points if p.signal == signal]
        if not chosen:
            known = sorted({p.signal for p in points})
            raise AnalysisError(f"no vibration signal {signal!r} in the result; known: "
                                f"{', '.join(known)}")
    if speed_rpm is not None:
        chosen = [p for p in chosen if abs(p.speed_rpm - speed_rpm) < 0.5]
        if not chosen:
            speeds = sorted({p.speed_rpm for p in points})
            raise AnalysisError(f"no vibration run at {speed_rpm:g} rpm; speeds: "
                                f"{', '.join(f'{s:g}' for s in speeds)}")
    answers = []
    for (speed, name), group in _group(chosen).items():
        answers.append(_vibration_answer(speed, name, group, target_percent, metric))
    return answers


def _group(points: Sequence[VibrationPoint]) -> dict[tuple[float, str], list[VibrationPoint]]:
    groups: dict[tuple[float, str], list[VibrationPoint]] = {}
    for p in points:
        groups.setdefault((p.speed_rpm, p.signal), []).append(p)
    return dict(sorted(groups.items()))


def vibration_curve(group: Sequence[VibrationPoint], metric: str
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(temperature_C, value) of one speed and signal, sorted, runs within 0.5 K averaged."""
    pairs = sorted((p.temperature_C, getattr(p, metric)) for p in group
                   if getattr(p, metric) is not None)
    temps: list[list[float]] = []
    values: list[list[float]] = []
    for t, v in pairs:
        if temps and t - temps[-1][0] < 0.5:
            temps[-1].append(t)
            values[-1].append(v)
        else:
            temps.append([t])
            values.append([v])
    return (np.array([np.mean(t) for t in temps]), np.array([np.mean(v) for v in values]))


def _vibration_answer(speed: float, name: str, group: Sequence[VibrationPoint],
                      target_percent: float, metric: str) -> Recommendation:
    label = "RMS" if metric == "rms" else "peak-to-peak"
    what = f"{label} of {name} at {speed:g} rpm"
    temps, values = vibration_curve(group, metric)
    if len(temps) < 2 or values[0] == 0:
        return Recommendation(target_percent, "%", what, False, None, None, "measured trend",
                              f"{what}: fewer than two temperatures measured, no trend")
    change = 100.0 * (values / values[0] - 1.0)
    basis = (f"measured {label} at {len(temps)} temperatures, change from {temps[0]:.1f} C")
    crossing = _first_crossing(temps, change, target_percent)
    if crossing is None:
        return Recommendation(target_percent, "%", what, False, None, None, basis,
                              f"out of reach: {what} changes by {change.min():+.1f} to "
                              f"{change.max():+.1f} % between {temps[0]:.1f} and {temps[-1]:.1f} C "
                              f"measured, not {target_percent:+.1f} %")
    i = int(np.searchsorted(temps, crossing, side="left"))
    low = float(temps[max(i - 1, 0)]) if temps[min(i, len(temps) - 1)] != crossing else crossing
    high = float(temps[min(i, len(temps) - 1)])
    message = (f"{what}: set the bearing temperature to {crossing:.1f} C for {target_percent:+.1f} % "
               f"(between the measured {low:.1f} and {high:.1f} C)")
    return Recommendation(target_percent, "%", what, True, float(crossing), (low, high), basis,
                          message)


# ---- the physical prediction ------------------------------------------------------------------

@dataclass(frozen=True)
class RigModel:
    """What the prediction of the nose stiffness needs to know about a described rig.

    ``interference_rate_m_per_K`` is the extra axial approach of each bearing's rings per kelvin of
    bearing temperature above ``reference_temperature_C`` (where the preload is ``preload_N``);
    ``housing_stiffness_N_per_m`` is in series with each bearing's radial stiffness.
    ``bearings_per_support`` counts bearings side by side at one support (2 for a duplex pair).
    """

    geometry: object                       # rigsim.bearing.BearingGeometry
    shaft: object                          # rigsim.rotor.Shaft
    bearing_z_m: tuple[float, ...]
    hammer_z_m: float
    reference_temperature_C: float
    preload_N: float
    preload_mode: str                      # "spring" | "rigid" | "elastic"
    interference_rate_m_per_K: float
    housing_stiffness_N_per_m: float
    spring_rate_N_per_m: float | None = None
    bearings_per_support: int = 1
    speed_rpm: float = 0.0                 # impact tests are made at standstill
    point_masses: tuple = ()
    name: str = "rig"

    def with_values(self, **values) -> RigModel:
        from dataclasses import replace

        return replace(self, **values)


def rig_model(description) -> RigModel:
    """The RigModel of a described rig: a ``rigsim.description.RigDescription``, the parsed rig
    file as a dict (what a session stores in its ``rig`` attribute), or a path to a rig TOML.

    Parsing and validation are ``rigsim.description``'s: its ConfigError names the key.
    """
    from rigsim import description as rig_description
    from rigsim.bearing import preset
    from rigsim.rotor import Shaft

    if isinstance(description, dict):
        # a rig file's top level holds only tables and arrays of tables; Rig.description and the
        # sim source add scalars beside them (file name, seed, source)
        content = {k: v for k, v in description.items() if isinstance(v, (dict, list))}
        description = rig_description.parse(content, "session rig attribute")
    elif not isinstance(description, rig_description.RigDescription):
        description = rig_description.load(description)
    d = description
    return RigModel(
        geometry=preset(d.bearing), shaft=Shaft.from_dict(d.shaft, "shaft"),
        bearing_z_m=(d.supports.rear_z_m, d.supports.front_z_m), hammer_z_m=d.hammer_z_m,
        reference_temperature_C=d.preload.reference_temperature_C,
        preload_N=d.preload.assembly_preload_N, preload_mode=d.preload.mode,
        interference_rate_m_per_K=d.preload.thermal_interference_m_per_K,
        housing_stiffness_N_per_m=d.supports.housing_stiffness_N_per_m,
        spring_rate_N_per_m=d.preload.spring_rate_N_per_m, name=d.name)


def bearing_states(model: RigModel, temperature_C, **values):
    """rigsim.bearing's state of one bearing at each bearing temperature (values override the
    model's ``preload_N``, ``preload_mode``, ``interference_rate_m_per_K``)."""
    from rigsim.bearing import solve

    m = model.with_values(**values) if values else model
    delta_T = np.atleast_1d(np.asarray(temperature_C, dtype=float)) - m.reference_temperature_C
    kwargs = {}
    if m.preload_mode == "elastic":
        kwargs["spring_rate_N_per_m"] = m.spring_rate_N_per_m
    import warnings as _warnings

    with _warnings.catch_warnings():    # unconverged points come back as NaN and are handled
        _warnings.simplefilter("ignore", RuntimeWarning)
        return solve(m.geometry, speed_rpm=m.speed_rpm, delta_T_C=delta_T, preload_N=m.preload_N,
                     mode=m.preload_mode, axial_offset_m=m.interference_rate_m_per_K * delta_T,
                     **kwargs)


def system_stiffness(model: RigModel, temperature_C, **values) -> np.ndarray:
    """Radial static stiffness at the hammer point (N/m) at each bearing temperature.

    The bearing state from ``rigsim.bearing`` (one bearing's radial stiffness, times
    ``bearings_per_support``) in series with the housing stiffness supports the shaft of
    ``rigsim.rotor`` at every bearing position; the static driving-point stiffness at
    ``hammer_z_m`` follows from the finite-element model. NaN where the bearing did not converge.
    """
    from rigsim.rotor import Rotor, Support

    m = model.with_values(**values) if values else model
    state = bearing_states(m, temperature_C)
    k_bearing = m.bearings_per_support * np.asarray(state.radial_stiffness_N_per_m, dtype=float)
    rotor = Rotor(m.shaft, [Support(z, 1.0, 0.0, m.housing_stiffness_N_per_m)
                            for z in m.bearing_z_m], m.point_masses)
    out = np.full(k_bearing.shape, np.nan)
    for i, k in enumerate(k_bearing.ravel()):
        if np.isfinite(k) and k > 0:
            supports = [Support(z, float(k), 0.0, m.housing_stiffness_N_per_m)
                        for z in m.bearing_z_m]
            out.flat[i] = rotor.with_supports(supports).static_stiffness(m.hammer_z_m)
    return out


PAPER_MECHANISM = "ball-growth"
INTERFERENCE = "interference"


def _physical_predictor(model: RigModel, mode: str) -> Predictor:
    def predict(values: dict[str, float], temperature_C: np.ndarray) -> np.ndarray:
        k = system_stiffness(model, temperature_C, preload_mode=mode,
                             preload_N=values["preload_N"],
                             housing_stiffness_N_per_m=values["housing_stiffness_N_per_m"],
                             interference_rate_m_per_K=values["interference_rate_m_per_K"])
        # a bearing state that did not converge gives no prediction: a large, finite misfit keeps
        # the optimiser away from it rather than stopping it
        return np.where(np.isfinite(k), k, 0.0)
    return predict


def _housing(model: RigModel) -> tuple[tuple[Parameter, ...], dict[str, float]]:
    """The housing stiffness as a free parameter, or held when the rig says it is rigid (inf)."""
    k = model.housing_stiffness_N_per_m
    if not math.isfinite(k):
        return (), {"housing_stiffness_N_per_m": k}
    return (Parameter("housing_stiffness_N_per_m", "N/m", k, k, 1e-3 * k, 1e3 * k,
                      "housing stiffness"),), {}


def _preload(model: RigModel) -> Parameter:
    return Parameter("preload_N", "N", model.preload_N, max(model.preload_N, 100.0), 1.0, 5000.0,
                     "nominal preload")


def ball_growth_explanation(model: RigModel) -> Explanation:
    """The paper's mechanism: ball and ring growth at a constant (spring) preload, no interference.

    Free: the housing stiffness (it sets the level); the preload if the data determine it.
    """
    housing, fixed = _housing(model)
    return Explanation(
        name=PAPER_MECHANISM,
        description=("the paper's mechanism: thermal growth of balls and rings at a constant "
                     "spring preload, no interference"),
        predict=_physical_predictor(model, "spring"),
        parameters=housing + (_preload(model),),
        fixed={"interference_rate_m_per_K": 0.0, **fixed})


def interference_explanation(model: RigModel) -> Explanation:
    """Thermal interference: the preload is set by position and grows with the shaft's expansion
    against the housing (``axial_offset_m = rate * (T - T_ref)``).

    Free, most important first: the interference rate, the housing stiffness, the nominal preload.
    """
    mode = model.preload_mode if model.preload_mode in ("rigid", "elastic") else "rigid"
    rate_scale = max(abs(model.interference_rate_m_per_K), 0.1e-6)
    housing, fixed = _housing(model)
    return Explanation(
        name=INTERFERENCE,
        description=(f"thermal interference: the preload is held by position ({mode} mode) and "
                     "grows with the axial expansion of shaft against housing"),
        predict=_physical_predictor(model, mode),
        parameters=(Parameter("interference_rate_m_per_K", "m/K", model.interference_rate_m_per_K,
                              rate_scale, -20 * rate_scale, 20 * rate_scale,
                              "thermal interference rate"),) + housing + (_preload(model),),
        fixed=fixed)


def fit_stiffness_trend(model: RigModel, data: StiffnessData, *,
                        progress: ProgressCallback | None = None) -> Comparison:
    """The paper's mechanism against thermal interference (and the empirical line), fitted to the
    measured static stiffness of every impact run."""
    explanations = [interference_explanation(model), ball_growth_explanation(model),
                    linear_explanation(data, model.reference_temperature_C)]
    return compare(explanations, data, mechanisms=[INTERFERENCE, PAPER_MECHANISM],
                   progress=progress)
