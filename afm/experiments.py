"""The paper's experiments (its Section 5), our numbers printed beside the paper's.

Run: ``python -m afm.experiments [--device cpu|cuda] [--integrator euler|rk4]``.
Parameters the paper leaves blank are afm's choices, printed with the results and
written in docs/experiments.md: C = 1 m/s, Δt = 1 s (a 1 m step, which Table 4's
iteration counts suggest), D0 = 0.5 m, λ0 = 0.1 (Tables 1-2) and λ0 = 0.5, 0.2, 0.05, 0
for the λ sweep of Tables 3-4 (the paper's Table 3 values are blank; its path 4 has λ0 = 0).
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from .device import resolve_device
from .families import sweep
from .paths import Path, plan
from .scene import Scene, load_scene

__all__ = ["PAPER", "table1", "table2", "lambda_sweep", "main", "scene_path"]

PAPER = {
    "table1": {"ifds": {"length": 65.98288}, "afm": {"length": 64.38021, "highest": (24.23, 15.97, 6.97)}},
    "table2": {"ifds": "stuck in the trap between obstacles 3 and 4", "afm": "flies over the trap"},
    "lambda": [
        {"iterations": 64, "length": 64.64509, "highest": (21.97, 16.48, 4.71)},
        {"iterations": 63, "length": 63.72736, "highest": (21.04, 16.35, 5.41)},
        {"iterations": 62, "length": 63.10283, "highest": (20.53, 17.43, 6.43)},
        {"iterations": 61, "length": 62.15876, "highest": (11.82, 9.55, 7.48)},
    ],
}
LAMBDAS = (0.5, 0.2, 0.05, 0.0)


def scene_path(name: str) -> str:
    """Path of a shipped scene: the source tree's scenes/ folder."""
    here = os.path.dirname(os.path.abspath(__file__))
    for base in (os.path.join(here, os.pardir, "scenes"), os.path.join(os.getcwd(), "scenes")):
        p = os.path.join(base, f"{name}.toml")
        if os.path.isfile(p):
            return os.path.normpath(p)
    raise FileNotFoundError(f"scene {name}.toml not found next to the package or in ./scenes")


def _fmt(p: np.ndarray) -> str:
    return "(" + ", ".join(f"{x:.2f}" for x in p) + ")"


def _row(label: str, path: Path, paper: str) -> str:
    return (
        f"{label:<10} {path.status.name:<10} {path.length:8.3f} {path.iterations:6d} "
        f"{path.min_clearance:8.3f} {_fmt(path.highest):<24} {paper}"
    )


HEADER = f"{'case':<10} {'status':<10} {'length':>8} {'iters':>6} {'clear m':>8} {'highest point (m)':<24} paper"


def table1(scene: Scene, *, device=None, integrator="euler") -> dict[str, Path]:
    """Table 1's scene with both formulations."""
    out = {f: plan(scene, device=device, formulation=f, integrator=integrator) for f in ("ifds", "afm")}
    print("Table 1 scene: start (0, 0, 0.5), goal (40, 40, 6)")
    print(HEADER)
    print(_row("ifds", out["ifds"], f"length {PAPER['table1']['ifds']['length']}"))
    print(_row("afm", out["afm"], f"length {PAPER['table1']['afm']['length']}, highest (24.23, 15.97, 6.97)"))
    return out


def table2(scene: Scene, *, device=None, integrator="euler") -> dict[str, Path]:
    """Table 2's trap scene with both formulations."""
    out = {f: plan(scene, device=device, formulation=f, integrator=integrator) for f in ("ifds", "afm")}
    print("Table 2 scene (the trap): start (0, 0, 0.5), goal (40, 40, 0.5)")
    print(HEADER)
    for f in ("ifds", "afm"):
        print(_row(f, out[f], PAPER["table2"][f]))
        if not out[f].success:
            print(f"{'':<10} {out[f].message}")
    return out


def lambda_sweep(scene: Scene, *, device=None, integrator="euler", lambdas=LAMBDAS) -> list[Path]:
    """Tables 3-4: the improved formulation for four λ0 values, traced in one launch."""
    fam = sweep(scene, device=device, formulation="afm", integrator=integrator, lambda0=list(lambdas))
    paths = fam.paths()
    print("Tables 3-4: λ0 sweep on the Table 1 scene, formulation afm")
    print(f"{'λ0':<10} {'status':<10} {'length':>8} {'iters':>6} {'clear m':>8} {'highest point (m)':<24} paper")
    for i, (lam, p) in enumerate(zip(lambdas, paths)):
        ref = PAPER["lambda"][i] if i < 4 else None
        paper = f"path {i + 1}: {ref['iterations']} iters, {ref['length']}, highest {ref['highest']}" if ref else ""
        print(_row(f"{lam:g}", p, paper))
    lengths = [p.length for p in paths]
    tops = [p.highest[2] for p in paths]
    its = [p.iterations for p in paths]
    def trend(xs):
        d = np.diff(xs)
        if np.all(np.abs(d) < 1e-6):
            return "flat"
        return "falls" if np.all(d <= 1e-9) else "rises" if np.all(d >= -1e-9) else "mixed"

    print("trends as λ0 falls (paper: length falls, iterations fall, highest point rises):")
    print(f"  length {trend(lengths)} {np.round(lengths, 2).tolist()}; iterations {trend(its)} {its}; "
          f"highest z {trend(tops)} {np.round(tops, 2).tolist()}")
    return paths


THRUST = dict(mass_kg=10.0, thrust_max_N=100.0, levels=100, interval_s=1.0, threshold_Ns=0.5, mass_flow_gps=1.0)


def thrust_comparison(path: Path, *, speed: float, device=None, thresholds=(0.2, 0.5, 1.0, 2.0)):
    """Section 4 on a planned path: no compensation, γ-threshold, and every interval (γ = 0).

    Vehicle and thrusters (the paper gives none): m = 10 kg, F̂ = 100 N, N = 100 levels
    (1 N each), ΔT = 1 s (eq. 56 lists 66 intervals for a ~65 s flight), p0 = 1 g/s; the
    path is flown at its cruise speed C along its arc length.
    """
    from . import thrust as th

    prm = th.ThrustParams(**THRUST)
    demand = th.thrust_demand(path.points[None], np.array([len(path.points)]), 1.0, prm, timing="cruise", speed=speed)
    rows = th.compare_strategies(demand, list(thresholds), device=device)
    print(f"Section 4 on this path: m = {prm.mass_kg} kg, F̂ = {prm.thrust_max_N} N, N = {prm.levels}, "
          f"ΔT = {prm.interval_s} s, p0 = {prm.mass_flow_gps} g/s, cruise {speed} m/s")
    print(th.format_table(rows))
    fit = th.fit_thrust(demand, device=device)
    law = th.format_switch_law(fit, 0)
    print("switch law (eq. 56 form), first entries:")
    for line in law.splitlines():
        print("  " + (line if len(line) < 160 else line[:157] + "..."))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m afm.experiments", description=__doc__.split("\n")[0])
    ap.add_argument("--device", default=None, help="Warp device: cpu (default) or cuda")
    ap.add_argument("--integrator", default="euler", choices=("euler", "rk4"), help="integrator (default euler, the paper's)")
    args = ap.parse_args(argv)
    try:
        resolve_device(args.device)
    except ValueError as exc:  # an absent device: one line, as the afm commands say it
        ap.exit(2, f"{ap.prog}: error: {exc}\n")
    s1 = load_scene(scene_path("table1"))
    s2 = load_scene(scene_path("table2"))
    print(f"parameters: C = {s1.uav.speed} m/s, dt = {s1.planner.step} s, D0 = {s1.uav.safety_radius} m, "
          f"lambda0 = {s1.planner.lambda0}, rho0 = sigma0 = 1, integrator {args.integrator}\n")
    table1(s1, device=args.device, integrator=args.integrator)
    print()
    table2(s2, device=args.device, integrator=args.integrator)
    print()
    lambda_sweep(s1, device=args.device, integrator=args.integrator)
    print()
    for form in ("afm", "ifds"):
        p2 = plan(s2, device=args.device, formulation=form, integrator=args.integrator)
        if p2.success:
            print(f"Section 4 on the Table 2 scene's planned path ({form}, {p2.length:.2f} m; the first formulation "
                  "in the order afm, ifds that reached the goal)")
            thrust_comparison(p2, speed=s2.uav.speed, device=args.device)
            break
    else:
        print("Section 4: no formulation reached the goal on the Table 2 scene; nothing to fit")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
