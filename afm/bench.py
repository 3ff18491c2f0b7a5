"""Benchmarks: the same problem on the NumPy reference, Warp cpu and Warp cuda, side by side.

    afm bench field  [--n 100000] [--k 7] [--repeat 5] [--json out.json]
    afm bench trace  [--seeds 100000] [--steps 1000]
    afm bench thrust [--paths 20000]
    afm bench peaks         (the device's FMA, exp+log and copy rates through Warp)
    afm bench all           (also: python benchmarks/bench.py ..., python -m afm.bench ...)

Compile and warm-up are outside the timed region; a timing is launch + synchronize, the
median of ``--repeat`` runs; inputs are on the device beforehand. Throughput is in
point-obstacle evaluations per second (field), seed-steps per second (trace) and
path-axis-intervals per second (thrust). Ratios are to NumPy, measured in the same run.
The NumPy "afm" reference finds closest points by brute-force sampling (float64): it is
timed on a subset of points and its throughput scaled, which the table says.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

import numpy as np

import warp as wp

import afm
from afm import generate, reference
from afm.device import available_devices, init
from afm.experiments import scene_path
from afm.field import FIELD_BLOCK
from afm.kernels import field as _kf
from afm.kernels import pairs as _kp
from afm.scene import FORMULATIONS, MAX_NEAREST

_ONLY = os.environ.get("AFM_BENCH_DEVICES")  # e.g. "cuda:0": benchmark only these Warp devices


def devices() -> list[str]:
    return [d for d in available_devices() if not _ONLY or d in _ONLY.split(",")]


def timed(fn, repeat: int) -> float:
    """Median wall time (s) of fn() over ``repeat`` runs, after one warm-up run."""
    fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def scene_with(k: int, seed: int = 7):
    if k == 7:
        return afm.load_scene(scene_path("table1"))
    return generate.random_scene(generate.scene_rng(seed, k), k, box=((0, 0, 0), (60, 60, 12)), size=(1.0, 3.0))


def bench_field(n: int, k: int, repeat: int, numpy_cap: int, rows_out: list, formulations=("ifds", "afm"),
                nearest: int = 0):
    """Field evaluation, N points × K obstacles; with ``nearest`` = m > 0 also the culled
    field (m nearest obstacles per point) and its change against the full sum."""
    sc = scene_with(k)
    rng = np.random.default_rng(0)
    lo, hi = np.asarray(sc.bounds[0]), np.asarray(sc.bounds[1])
    pts = rng.uniform(lo, hi, size=(n, 3))
    goal = np.asarray(sc.goal)
    pl = sc.planner
    for form in formulations:
        kw = dict(formulation=form, speed=sc.uav.speed, d0=sc.uav.safety_radius, rho0=pl.rho0, sigma0=pl.sigma0,
                  lambda0=pl.lambda0, theta=pl.theta)
        m = min(n, numpy_cap if form == "afm" else max(1, 2_000_000 // k))
        t_np = timed(lambda: reference.velocity(pts[:m], sc.obstacle_rows, goal, **kw), 1 if form == "afm" else repeat)
        np_rate = m * k / t_np
        rows_out.append(dict(problem="field", formulation=form, backend="numpy", n=m, k=k, time_s=t_np,
                             throughput=np_rate, ratio=1.0, note="subset" if m < n else ""))
        sub = pts[: min(n, 20_000)]  # where the culled field's change is measured
        for dev in devices():
            p = wp.array(pts.astype(np.float32), dtype=wp.vec3, device=dev)
            v = wp.empty(n, dtype=wp.vec3, device=dev)
            b = wp.empty(n, dtype=wp.int32, device=dev)
            culls = (0, nearest) if 0 < nearest < k else (0,)
            full = None
            for cull in culls:
                f = afm.Field(sc.replace(planner={"nearest": cull}), device=dev, formulation=form, unroll=False,
                              starts=False)
                note = ""
                if not cull and len(culls) > 1:
                    full = f.evaluate(sub).velocity
                if cull:
                    dv = np.linalg.norm(f.evaluate(sub).velocity - full, axis=1) / sc.uav.speed
                    note = (f"nearest {cull}: |dv|/C max {dv.max():.1e}, p99 {np.quantile(dv, 0.99):.1e}, "
                            f"median {np.median(dv):.1e} on {len(sub)} pts")
                # (label, Field.launch threads: concurrent CPU launches over parts of the points, field)
                variants = [("", 1, f)]
                if dev == "cpu" and (os.cpu_count() or 1) > 1:
                    variants.append((f" x{os.cpu_count()} threads", os.cpu_count(), f))
                if form == "ifds" and f.local is not None:
                    # the kernel compiled for this number of terms (afm.Field's default for
                    # up to UNROLL_MAX_TERMS obstacles without culling), beside the run-time loops
                    fu = afm.Field(sc.replace(planner={"nearest": cull}), device=dev, formulation=form, unroll=True)
                    variants.append((" unrolled", 1, fu))
                    if dev == "cpu" and (os.cpu_count() or 1) > 1:
                        variants.append((f" unrolled x{os.cpu_count()} threads", os.cpu_count(), fu))
                if form == "afm" and not cull:
                    # Gauss-Newton from start tables (afm/starts.py), built before the timed region,
                    # in two passes (kernels/pairs.py; the default) and in one (the lean kernel)
                    fs = afm.Field(sc, device=dev, formulation=form, unroll=False, starts=True)
                    fs.build_starts()  # again: the first build compiled its kernels
                    dv = np.linalg.norm(fs.evaluate(sub).velocity - f.evaluate(sub).velocity, axis=1) / sc.uav.speed
                    start_note = f"vs cold |dv|/C max {dv.max():.1e}, p99 {np.quantile(dv, 0.99):.1e} on {len(sub)} pts; "

                    def tabled(**kw):
                        """A Field sharing fs's tables."""
                        ft = afm.Field(sc, device=dev, formulation=form, unroll=False, starts=False, **kw)
                        ft.starts, ft.start_info = fs.starts, fs.start_info
                        return ft

                    other = tabled(split=not fs.split)
                    # both ways where the scene allows the passes over pairs (not with many obstacles)
                    tables = (fs, other) if other.split != fs.split else (fs,)
                    passes = {True: " two passes", False: " one pass"}
                    for ft in tables:
                        variants.append((" start tables" + passes[ft.split], 1, ft))
                    if dev == "cpu" and (os.cpu_count() or 1) > 1:
                        for ft in tables:
                            variants.append((f" start tables{passes[ft.split]} x{os.cpu_count()} threads", os.cpu_count(), ft))
                    if dev != "cpu":
                        # the points as given (a GPU field in one pass sorts them along a Morton curve first)
                        variants.append((" unsorted", 1, afm.Field(sc, device=dev, formulation=form, unroll=False,
                                                                   starts=False, sort=False)))
                        # the passes over pairs with the points in Morton order (unsorted by default)
                        variants.append((" start tables two passes sorted", 1, tabled(sort=True)))
                for label, nt, f in variants:

                    def run():
                        if n <= f.chunk:
                            f.launch(p, v, b, threads=nt)  # no views: the arrays as they are
                        else:
                            for s in range(0, n, f.chunk):
                                e = min(n, s + f.chunk)
                                f.launch(p[s:e], v[s:e], b[s:e], threads=nt)
                        wp.synchronize_device(dev)

                    t = timed(run, repeat)
                    name = f"warp {dev}{label}" + (f" m={cull}" if cull else "")
                    res = cuda_resources(f.local or _kf.eval_velocity, dev, FIELD_BLOCK)
                    if f.start_info is not None and dev.startswith("cuda"):
                        if f.split:
                            solves = [cuda_resources(_kp.solve_pairs_kernel(kind, f.warm_registers, f.single_start), dev,
                                                     FIELD_BLOCK).lstrip("; ") for kind, _, _ in f._solve]
                            leans = [cuda_resources(_kp.lean_pairs_kernel(kind), dev).lstrip("; ") for kind, _, _ in f._solve]
                            res = ("solves (" + "; ".join(solves) + "), lean pairs (" + "; ".join(leans) + ")"
                                   + ", cold pairs" + cuda_resources(_kp.cold_pairs, dev)
                                   + ", combine" + cuda_resources(f._combine, dev, FIELD_BLOCK))
                        else:
                            res = "lean kernel " + cuda_resources(_kf.afm_warm_kernel(f.warm_registers), dev, FIELD_BLOCK) + ", full" + res
                    if f.start_info is not None:
                        if f.split:
                            listed = sum(q[4].numpy() for q in f._pairs.values())
                            res = (f"pairs listed: {int(listed[1:].sum())} in mixed cells, {int(listed[0])} for the cold solve; "
                                   + res)
                        elif f._todo is not None:
                            res = f"{int(f._todo[1].numpy().sum())} points to the full kernel; " + res
                        si = f.start_info
                        res = (f"tables {si.n}^3 x {len(si.obstacles)} built in {si.seconds * 1e3:.1f} ms, "
                               f"smooth {si.smooth:.3f}, mixed {si.mixed:.3f}; " + start_note + res)
                    rows_out.append(dict(problem="field", formulation=form, backend=name, n=n, k=k, time_s=t,
                                         throughput=n * k / t, ratio=(n * k / t) / np_rate, note=note + res))


TRACE_STEP = 0.05  # s: C·Δt = 5 cm, so that a path from near the start needs > 1000 steps


def cuda_resources(kernel, dev: str, block_dim: int | None = None) -> str:
    """"regs R, local L B": the compiled CUDA kernel's registers and local memory per thread
    (the variant for ``block_dim`` threads per block; None: Warp's default)."""
    if not dev.startswith("cuda"):
        return ""
    try:
        p = wp.get_cuda_kernel_properties(kernel, dev, block_dim=block_dim)
    except (AttributeError, RuntimeError):
        return ""
    return f"; regs {p['register_count']}, local {p['local_memory_size']} B"


def bench_trace(seeds: int, steps: int, repeat: int, rows_out: list, formulations=("ifds", "afm")):
    """Batched Euler tracing on the Table 1 scene, seeds within 0.4 m of its start and Δt =
    TRACE_STEP, so that every path takes all ``steps`` steps (none reaches the goal or stops
    early): launch + synchronize on device buffers; throughput in accepted steps per second."""
    from afm.paths import STEP_BLOCK, prepare_batch
    from afm.starts import STEP_START_NODES

    sc = afm.load_scene(scene_path("table1"))
    rng = np.random.default_rng(1)
    s0 = np.asarray(sc.start)
    from afm.kernels import trace as kt

    for form in formulations:
        pl = sc.replace(planner={"formulation": form}).planner
        for dev in devices():
            n = seeds if dev != "cpu" else min(seeds, 2000)
            pts = s0 + rng.uniform(-0.4, 0.4, size=(n, 3)) * [1, 1, 0.5]
            # the one-launch tracer and the stepped one (kernels/trace.py), side by side; "afm"
            # with start tables (built before the timed region) and without, stepped in
            # passes over pairs (kernels/trace_pairs.py) and per path; the one-launch tracer on
            # the CPU on one thread and split over every core (prepare_batch threads)
            cores = os.cpu_count() or 1
            runs = ((False, True, None, 1),)
            if dev == "cpu" and cores > 1:
                runs += ((False, True, None, cores),)
            runs += ((True, True, None, 1),)
            if form == "afm":
                runs += ((True, True, False, 1), (True, False, None, 1))
            for stepped, starts, pairs, threads in runs:
                if starts and stepped and dev != "cpu":
                    starts = STEP_START_NODES  # the finer tables: their build is not timed, a launch is
                t0 = time.perf_counter()
                job = prepare_batch(sc, pts, [(pl, sc.uav.safety_radius)], np.zeros(n, np.int32), integrator="euler",
                                    step=TRACE_STEP, max_steps=steps, goal_tolerance=pl.goal_tolerance, device=dev,
                                    stepped=stepped, starts=starts, pairs=pairs, threads=threads)
                wp.synchronize_device(dev)
                t_prep = time.perf_counter() - t0

                def run():
                    job.launch()
                    wp.synchronize_device(dev)

                t = timed(run, repeat)
                r = job.result()
                st = int(r.count.sum() - n)
                res = cuda_resources(job.kernel, dev)
                if stepped:
                    parts = (("step_light", job.light, STEP_BLOCK), ("step_clear", kt.step_clear, None))
                    res = "".join(f"; {name}" + cuda_resources(kern, dev, bd)[1:] for name, kern, bd in parts
                                  if cuda_resources(kern, dev, bd))
                if job.pairs is not None:
                    res = "; passes over pairs" + res
                if job.start_info is not None:
                    res = (f"; start tables {job.start_info.n}^3 x {len(job.start_info.obstacles)} "
                           f"(prepare_batch {t_prep * 1e3:.0f} ms)") + res
                elif form == "afm":
                    res = "; no start tables" + res
                kind = "stepped, passes over pairs" if job.pairs is not None else "stepped" if stepped else "fused"
                backend = f"warp {dev}" + (f" x{threads} threads" if threads > 1 else "")
                rows_out.append(dict(problem="trace euler " + kind, formulation=form,
                                     backend=backend, n=n, k=len(sc.obstacles), time_s=t, throughput=st / t,
                                     ratio=float("nan"), note=f"{st} accepted steps, launch + sync; {r.status_counts()}" + res))


def bench_thrust(paths: int, repeat: int, rows_out: list):
    from afm import thrust as th

    rng = np.random.default_rng(2)
    t = np.linspace(0, 60, 61)
    pos = np.stack([np.c_[t, 5 * np.sin(t / 7 + ph), 3 + np.cos(t / 5 + ph)] for ph in rng.uniform(0, 6, paths)])
    prm = th.ThrustParams(mass_kg=10.0, thrust_max_N=100.0, levels=100, interval_s=0.25, threshold_Ns=0.5, mass_flow_gps=1.0)
    demand = th.thrust_demand(pos, None, 1.0, prm)
    work = 3 * int(np.sum(demand.interval_count))
    t_np = timed(lambda: th.fit_reference(demand), 1)
    rows_out.append(dict(problem="thrust fit", formulation="threshold", backend="numpy", n=paths, k=0, time_s=t_np,
                         throughput=work / t_np, ratio=1.0, note="includes host-side summaries"))
    for dev in devices():
        td = timed(lambda: th.fit_thrust(demand, device=dev), repeat)
        rows_out.append(dict(problem="thrust fit", formulation="threshold", backend=f"warp {dev}", n=paths, k=0, time_s=td,
                             throughput=work / td, ratio=t_np / td, note="includes host-side summaries and copies"))


PEAK_ITERS = 256  # loop trips per thread of the peak kernels


@wp.kernel
def _peak_fma(x: wp.array(dtype=float), out: wp.array(dtype=float)):
    """8 independent FMA chains × PEAK_ITERS per thread: 16 flops per trip."""
    i = wp.tid()
    a0 = x[i]
    a1 = a0 + 1.0
    a2 = a0 + 2.0
    a3 = a0 + 3.0
    a4 = a0 + 4.0
    a5 = a0 + 5.0
    a6 = a0 + 6.0
    a7 = a0 + 7.0
    for _ in range(PEAK_ITERS):
        a0 = a0 * 0.9999 + 0.0001
        a1 = a1 * 0.9999 + 0.0001
        a2 = a2 * 0.9999 + 0.0001
        a3 = a3 * 0.9999 + 0.0001
        a4 = a4 * 0.9999 + 0.0001
        a5 = a5 * 0.9999 + 0.0001
        a6 = a6 * 0.9999 + 0.0001
        a7 = a7 * 0.9999 + 0.0001
    out[i] = a0 + a1 + a2 + a3 + a4 + a5 + a6 + a7


@wp.kernel
def _peak_special(x: wp.array(dtype=float), out: wp.array(dtype=float)):
    """4 independent exp/log chains × PEAK_ITERS per thread: 4 exp + 4 log per trip."""
    i = wp.tid()
    a0 = x[i] + 1.0
    a1 = a0 + 0.5
    a2 = a0 + 0.25
    a3 = a0 + 0.125
    for _ in range(PEAK_ITERS):
        a0 = wp.log(wp.exp(a0) + 1.0)
        a1 = wp.log(wp.exp(a1) + 1.0)
        a2 = wp.log(wp.exp(a2) + 1.0)
        a3 = wp.log(wp.exp(a3) + 1.0)
    out[i] = a0 + a1 + a2 + a3


@wp.kernel
def _peak_copy(x: wp.array(dtype=wp.vec4), out: wp.array(dtype=wp.vec4)):
    i = wp.tid()
    out[i] = x[i]


def bench_peaks(repeat: int, rows_out: list):
    """The device's measured peaks through Warp: FMA flops, exp+log, memory copy."""
    for dev in devices():
        n = (1 << 22) if dev != "cpu" else (1 << 14)
        x = wp.array(np.random.default_rng(3).random(n).astype(np.float32), dtype=float, device=dev)
        o = wp.empty(n, dtype=float, device=dev)
        for name, kern, work in (("peak fma", _peak_fma, 16 * PEAK_ITERS), ("peak exp+log", _peak_special, 8 * PEAK_ITERS)):
            t = timed(lambda: (wp.launch(kern, dim=n, inputs=[x], outputs=[o], device=dev), wp.synchronize_device(dev)), repeat)
            rows_out.append(dict(problem=name, formulation="", backend=f"warp {dev}", n=n, k=0, time_s=t,
                                 throughput=n * work / t, ratio=float("nan"),
                                 note="flops/s" if "fma" in name else "special functions/s"))
        m = (1 << 26) if dev != "cpu" else (1 << 20)
        a = wp.zeros(m, dtype=wp.vec4, device=dev)
        b = wp.empty(m, dtype=wp.vec4, device=dev)
        t = timed(lambda: (wp.launch(_peak_copy, dim=m, inputs=[a], outputs=[b], device=dev), wp.synchronize_device(dev)), repeat)
        rows_out.append(dict(problem="peak copy", formulation="", backend=f"warp {dev}", n=m, k=0, time_s=t,
                             throughput=32 * m / t, ratio=float("nan"), note="bytes/s read + written"))


def print_table(rows):
    print(f"{'problem':<19} {'form':<9} {'backend':<25} {'N':>9} {'K':>5} {'time (ms)':>11} {'throughput /s':>14} {'x NumPy':>8}  note")
    for r in rows:
        ratio = "" if not np.isfinite(r["ratio"]) else f"{r['ratio']:.1f}"
        print(f"{r['problem']:<19} {r['formulation']:<9} {r['backend']:<25} {r['n']:>9} {r['k']:>5} {1e3 * r['time_s']:>11.2f} "
              f"{r['throughput']:>14.3e} {ratio:>8}  {r['note']}")


def _count(text: str, low: int = 1, high: int | None = None) -> int:
    """An integer in [low, high] from ``text`` ("1e7" allowed), else argparse's error."""
    try:
        v = float(text)
        ok = v.is_integer() and v >= low and (high is None or v <= high)
    except ValueError:
        ok = False
    if not ok:
        raise argparse.ArgumentTypeError(f"expected an integer >= {low}" + (f" and <= {high}" if high is not None else "")
                                         + f", got {text!r}")
    return int(v)


def _counts(text: str) -> list[int]:
    """A comma-separated list of integers >= 1."""
    return [_count(t) for t in text.split(",")]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="afm bench", description=__doc__.split("\n")[0])
    ap.add_argument("problem", choices=("field", "trace", "thrust", "peaks", "all"))
    ap.add_argument("--n", type=_counts, default=[100000], help="field points, comma-separated (a sweep over N)")
    ap.add_argument("--k", type=_counts, default=[7], help="obstacle counts, comma-separated (7 is the Table 1 scene)")
    ap.add_argument("--seeds", type=_count, default=100_000, help="trace seeds on cuda (cpu: at most 2000)")
    ap.add_argument("--steps", type=_count, default=1000, help="trace step cap")
    ap.add_argument("--paths", type=_count, default=2000, help="thrust-fit paths")
    ap.add_argument("--repeat", type=_count, default=5, help="timed repeats (median reported)")
    ap.add_argument("--numpy-cap", type=_count, default=2000, help="points for the brute-force NumPy afm reference")
    ap.add_argument("--json", default=None, help="write the rows as JSON to this file")
    ap.add_argument("--formulations", default="ifds,afm", help="field/trace formulations, comma-separated")
    ap.add_argument("--nearest", type=lambda t: _count(t, 0, MAX_NEAREST), default=0,
                    help="also time the field with only the m nearest obstacles per point, and its change")
    args = ap.parse_args(argv)
    if args.json and not os.path.isdir(os.path.dirname(os.path.abspath(args.json))):
        ap.error(f"--json: no folder {os.path.dirname(os.path.abspath(args.json))!r} to write {args.json!r} in")
    init()
    forms = tuple(x for x in args.formulations.split(",") if x)
    bad = [x for x in forms if x not in FORMULATIONS]
    if bad:
        ap.error(f"--formulations: unknown {', '.join(bad)}; valid: {', '.join(FORMULATIONS)}")
    rows: list = []
    status = 0
    try:
        if args.problem in ("field", "all"):
            for n in args.n:
                for k in args.k:
                    bench_field(n, k, args.repeat, args.numpy_cap, rows, forms, args.nearest)
        if args.problem in ("trace", "all"):
            bench_trace(args.seeds, args.steps, args.repeat, rows, forms)
        if args.problem in ("thrust", "all"):
            bench_thrust(args.paths, args.repeat, rows)
        if args.problem in ("peaks", "all"):
            bench_peaks(args.repeat, rows)
    except KeyboardInterrupt:  # keep the rows measured so far
        print(f"afm bench: interrupted; the {len(rows)} rows measured so far follow", file=sys.stderr)
        status = 130
    print(f"# {platform.node()} {platform.processor() or platform.machine()}, devices: "
          + ", ".join(f"{d}={wp.get_device(d).name}" for d in available_devices()) + f", warp {wp.__version__}")
    print_table(rows)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"devices": {d: wp.get_device(d).name for d in available_devices()}, "rows": rows,
                       "complete": status == 0}, fh, indent=1)
    return status


if __name__ == "__main__":
    raise SystemExit(main())
