"""The vectorised bearing solver against a per-point loop of scipy.optimize.root.

Run: python benchmarks/bench_model.py [--points N] [--baseline-points M] [--seed S]

Operating points: B7007C, spring preload, speed 0-20 000 rpm x ball temperature rise 0-60 K x
preload 100-1000 N, drawn uniformly (seeded). Both solvers solve the SAME equations: the residual
is :func:`rigsim.bearing.ball_contacts` (Jones's ball equilibrium, Hertz contacts with exact
elliptic integrals, centrifugal force and gyroscopic moment) plus the ring's force balance; both
start from the same standstill guess and take the stiffness as the same central difference of
the ball equilibrium. Only the solvers differ:

- vectorised: ``rigsim.bearing.solve`` (Newton on arrays of all points and balls);
- baseline: for each point, ``scipy.optimize.root(method="hybr")`` on the 2 Z + 2 unknowns
  (ball centres and ring displacement), then four more ``root`` calls on the 2 Z ball unknowns at
  the displaced ring positions for the stiffness; tolerances xtol = 1e-13.

The baseline is linear in the number of points by construction; to keep the run short it is timed
on ``--baseline-points`` of the points (default: all of them up to 200) and its time per point
is scaled to ``--points``: the printout says so. Targets: >= 50x faster, equal to 1e-8 relative.
"""
from __future__ import annotations

import argparse
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import time

import numpy as np
from scipy.optimize import root

from rigsim.bearing import (
    ball_contacts,
    collinear_guess,
    operating_points,
    preset,
    solve,
    standstill_axial_displacement,
)

OUTPUTS = ("contact_angle_inner_deg", "contact_angle_outer_deg", "contact_load_inner_N",
           "contact_load_outer_N", "axial_displacement_m", "axial_stiffness_N_per_m",
           "radial_stiffness_N_per_m", "centrifugal_force_N", "gyroscopic_moment_N_m", "preload_N")
STIFFNESS_STEP = 1e-3   # the solver's default: a fraction of the largest contact approach
XTOL = 1e-13


def sweep(n: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    return {"speed_rpm": rng.uniform(0.0, 20000.0, n), "delta_T_C": rng.uniform(0.0, 60.0, n),
            "preload_N": rng.uniform(100.0, 1000.0, n)}


def baseline_point(geom, speed_rpm: float, delta_T_C: float, preload_N: float) -> dict:
    """One operating point by scipy.optimize.root on the shared residual."""
    z = geom.ball_count
    op = operating_points(geom, [speed_rpm], [delta_T_C])
    cos_psi = np.cos(2.0 * np.pi * np.arange(z) / z)[None, :]
    ring_radial = lambda dr: op.centre_distance_radial_m + dr * cos_psi
    axial0 = standstill_axial_displacement(op, z, np.array([preload_N]))[0]
    x1, x2 = collinear_guess(op, np.full((1, z), axial0), ring_radial(0.0))
    scale_x = 1e-4     # metres -> O(1) unknowns for MINPACK
    scale_f = preload_N / z

    def full(u):
        b1, b2, da, dr = u[:z] * scale_x, u[z:2 * z] * scale_x, u[2 * z] * scale_x, u[2 * z + 1] * scale_x
        c = ball_contacts(op, b1[None, :], b2[None, :], np.full((1, z), da), ring_radial(dr))
        fa = np.sum(c.ring_force[0])
        fr = np.sum(c.ring_force[1] * cos_psi)
        return np.concatenate([c.residual[0][0], c.residual[1][0], [fa - preload_N, fr]]) / scale_f

    u0 = np.concatenate([x1[0], x2[0], [axial0, 0.0]]) / scale_x
    sol = root(full, u0, method="hybr", options={"xtol": XTOL})
    u = sol.x
    b1, b2, da, dr = u[:z] * scale_x, u[z:2 * z] * scale_x, u[2 * z] * scale_x, u[2 * z + 1] * scale_x
    c = ball_contacts(op, b1[None, :], b2[None, :], np.full((1, z), da), ring_radial(dr))
    # hybr reports "no good progress" once it sits at rounding level: judge by the residual too
    converged = sol.success or np.max(np.abs(full(u))) < 1e-9

    def ring_forces_at(da_, dr_):
        def balls(v):
            cc = ball_contacts(op, v[None, :z] * scale_x, v[None, z:] * scale_x, np.full((1, z), da_),
                               ring_radial(dr_))
            return np.concatenate([cc.residual[0][0], cc.residual[1][0]]) / scale_f
        s = root(balls, np.concatenate([b1, b2]) / scale_x, method="hybr", options={"xtol": XTOL})
        v = s.x
        cc = ball_contacts(op, v[None, :z] * scale_x, v[None, z:] * scale_x, np.full((1, z), da_),
                           ring_radial(dr_))
        ok = s.success or np.max(np.abs(balls(v))) < 1e-9
        return np.sum(cc.ring_force[0]), np.sum(cc.ring_force[1] * cos_psi), ok

    approach = np.max(np.maximum(c.deflection_inner, 0) + np.maximum(c.deflection_outer, 0))
    h = STIFFNESS_STEP * max(approach, 1e-8)
    fa_p, _, ok1 = ring_forces_at(da + h, dr)
    fa_m, _, ok2 = ring_forces_at(da - h, dr)
    _, fr_p, ok3 = ring_forces_at(da, dr + h)
    _, fr_m, ok4 = ring_forces_at(da, dr - h)
    return {
        "converged": converged and ok1 and ok2 and ok3 and ok4,
        "contact_angle_inner_deg": np.degrees(c.angle_inner[0, 0]),
        "contact_angle_outer_deg": np.degrees(c.angle_outer[0, 0]),
        "contact_load_inner_N": c.load_inner[0, 0], "contact_load_outer_N": c.load_outer[0, 0],
        "axial_displacement_m": da - geom.axial_play_m,
        "axial_stiffness_N_per_m": (fa_p - fa_m) / (2 * h),
        "radial_stiffness_N_per_m": (fr_p - fr_m) / (2 * h),
        "centrifugal_force_N": c.centrifugal[0, 0], "gyroscopic_moment_N_m": c.gyroscopic[0, 0],
        "preload_N": np.sum(c.ring_force[0]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=10_000, help="operating points (default 10000)")
    parser.add_argument("--baseline-points", type=int, default=None,
                        help="points the per-point baseline runs on (default: min(points, 200))")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    n = args.points
    m = min(n, args.baseline_points if args.baseline_points else 200)
    geom = preset("B7007C")
    points = sweep(n, args.seed)

    solve(geom, **sweep(64, args.seed + 1))    # warm-up (imports, caches)
    start, cpu = time.perf_counter(), time.process_time()
    state = solve(geom, **points, strict=True)
    t_vector, c_vector = time.perf_counter() - start, time.process_time() - cpu

    start, cpu = time.perf_counter(), time.process_time()
    rows = [baseline_point(geom, points["speed_rpm"][i], points["delta_T_C"][i], points["preload_N"][i])
            for i in range(m)]
    t_base_m, c_base_m = time.perf_counter() - start, time.process_time() - cpu
    t_base, c_base = t_base_m / m * n, c_base_m / m * n

    print(f"bearing model, {n} operating points (B7007C, spring, 0-20000 rpm x 0-60 K x 100-1000 N)")
    print(f"  vectorised Newton (rigsim.bearing.solve): {t_vector:8.2f} s  ({t_vector / n * 1e6:.0f} us/point)")
    scaled = "" if m == n else f", timed on {m} points and scaled x{n / m:.0f}"
    print(f"  baseline: loop of scipy.optimize.root   : {t_base:8.2f} s  "
          f"({t_base_m / m * 1e3:.2f} ms/point{scaled})")
    print(f"  ratio {t_base / t_vector:.1f}x wall clock, {c_base / c_vector:.1f}x CPU time "
          f"({c_vector:.2f} s vs {c_base:.1f} s)   target >= 50x")
    print(f"  baseline converged at {sum(r['converged'] for r in rows)} of {m} points; "
          f"vectorised at {int(np.sum(state.converged))} of {n}")
    print("  largest relative difference, vectorised vs baseline (target <= 1e-8):")
    worst = 0.0
    for key in OUTPUTS:
        ours = np.ravel(getattr(state, key))[:m]
        theirs = np.array([r[key] for r in rows])
        rel = np.max(np.abs(ours - theirs) / np.maximum(np.abs(theirs), 1e-300))
        worst = max(worst, rel)
        print(f"    {key:<28s} {rel:.2e}")
    print(f"  worst {worst:.2e}: {'meets' if worst <= 1e-8 else 'MISSES'} the 1e-8 target")
    print("  (figures taken on a shared machine under load)")


if __name__ == "__main__":
    main()
