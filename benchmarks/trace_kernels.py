"""GPU time of each kernel of the stepped tracer on the Table 1 scene.

    python benchmarks/trace_kernels.py [--device cuda:0] [--seeds 100000] [--steps 1000]
                                       [--formulations ifds,afm] [--light-steps 1,4,8]
                                       [--pair-block 64,0] [--pair-registers auto,0,80/0]
                                       [--combine-registers 0,128] [--listed-threads 0,262144]
                                       [--step-major auto,0,1] [--start-nodes 0,96]
                                       [--order auto,random,morton]
                                       [--compile-only]

Traces the batch of ``afm bench trace`` (seeds within 0.4 m of the start, every path takes
all ``steps`` steps) once through the CUDA graph (the tracer as shipped, wall time), then
once more launch by launch (``TraceLaunch.graph = False``: every conditional launch of "ifds"
is made, so kernels with empty lists count too), with the least-clearance passes, under Warp's
activity timing, and prints each kernel's summed GPU time and launch count, and the lengths
of the hand-off lists per round of launches (sampled every 50 rounds): the paths handed to
``step_clear``/``step_full`` and, for "afm" in passes over pairs, the pairs listed for
closest_any and those in cells of mixed answers per kind of obstacle. A round of "ifds"
takes up to ``--light-steps`` steps of each path (afm.paths.LIGHT_STEPS by default); "afm"
sweeps every combination of its StepPairs options given (blocks, register caps, threads of
the launches over listed pairs: 0 for the default); every
formulation sweeps ``--step-major`` (the paths' points and times held step-major on the
device: prepare_batch ``step_major``) and ``--order`` (the paths in the seeds' order,
"random", in their Morton order, "morton", neighbouring paths in neighbouring threads, or
prepare_batch's default, "auto": prepare_batch ``order``), "afm" also ``--start-nodes``
(its start tables' nodes per axis). ``--compile-only`` loads the kernels of each variant and
stops (several such processes side by side fill the kernel cache sooner). CUDA devices only:
Warp times kernels on GPUs alone.
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir))

import warp as wp  # noqa: E402

import afm  # noqa: E402
from afm.bench import TRACE_STEP  # noqa: E402
from afm.experiments import scene_path  # noqa: E402
from afm.paths import COMBINE_REGISTERS, LIGHT_STEPS, PAIR_BLOCK, PAIR_REGISTERS, prepare_batch  # noqa: E402
from afm.kernels.pairs import KIND_GENERAL, KIND_REVOLUTION  # noqa: E402
from afm.starts import STEP_START_NODES  # noqa: E402

SAMPLE_EVERY = 50  # steps between reads of the hand-off counts


def make_job(form: str, device: str, seeds: int, steps: int, step_major: bool | None = None,
             starts=STEP_START_NODES, order: str = "auto"):
    """The benchmark's batch, stepped, ready to launch (``starts``: prepare_batch's; by default
    the tables of ``afm bench trace`` on CUDA; ``order``: "random", the paths in the seeds'
    order, "morton", in their Morton order, "auto": prepare_batch's ``order`` default)."""
    sc = afm.load_scene(scene_path("table1"))
    rng = np.random.default_rng(1)
    pts = np.asarray(sc.start) + rng.uniform(-0.4, 0.4, size=(seeds, 3)) * [1, 1, 0.5]
    orders = {"auto": None, "random": False, "morton": True}
    if order not in orders:
        raise ValueError(f"order must be one of {sorted(orders)}, got {order!r}")
    pl = sc.replace(planner={"formulation": form}).planner
    return prepare_batch(sc, pts, [(pl, sc.uav.safety_radius)], np.zeros(len(pts), np.int32), integrator="euler",
                         step=TRACE_STEP, max_steps=steps, goal_tolerance=pl.goal_tolerance, device=device, stepped=True,
                         step_major=step_major, starts=starts, order=orders[order])


def profile(form: str, device: str, seeds: int, steps: int, light_steps: int = LIGHT_STEPS,
            pair_options: dict | None = None, compile_only: bool = False, step_major: bool | None = None,
            starts=STEP_START_NODES, order: str = "auto") -> None:
    """Trace once through the graph, once launch by launch; ``pair_options``: StepPairs
    attributes to set (block, registers, combine_registers, listed_threads);
    ``step_major``, ``starts``: prepare_batch's; ``order``: make_job's."""
    job = make_job(form, device, seeds, steps, step_major, starts, order)
    job.light_steps = light_steps  # before the graph's capture, which keeps them
    pp = job.pairs
    options = dict(pair_options or {})
    if pp is not None:
        for name, value in options.items():
            setattr(pp, name, value)
        pp.check()
    if compile_only:
        for kern in pp.kernels() if pp is not None else [job.light]:
            wp.load_module(kern.module, device=device, block_dim=pp.block if pp is not None else None)
        return
    job.launch()  # compiles, captures the graph
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    job.launch()
    wp.synchronize_device(device)
    graph_s = time.perf_counter() - t0
    # again launch by launch (every conditional launch made), sampling the lists' lengths
    job.graph = False
    _, lists, counts = job._stepped_buffers()
    sums = np.zeros(2 + (0 if pp is None else pp.last_counts.shape[0]))
    rounds = [0, 0]

    def sample() -> None:
        rounds[0] += 1
        if rounds[0] % SAMPLE_EVERY == 1:
            sums[:2] += counts.numpy()[:2]
            if pp is not None:
                sums[2:] += pp.last_counts.numpy()
            rounds[1] += 1

    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
    job._launch_stepped(after_step=sample)
    job.least_clearance()
    results = wp.timing_end()
    per = {}
    for r in results:
        name = r.name.split("_cuda")[0].replace("forward kernel ", "")
        c, t = per.get(name, (0, 0.0))
        per[name] = (c + 1, t + r.elapsed)
    mean = sums / max(1, rounds[1])
    lists_text = f"handed to step_clear {mean[0]:.0f}, to step_full {mean[1]:.0f}"
    if pp is not None:
        kinds = ", ".join(f"kind {kind} mixed {x:.0f}" for (kind, _, _), x in zip(pp.solve, mean[3:]))
        lists_text += f", listed for closest_any {mean[2]:.0f}, {kinds}"
    setup = f", {light_steps} per step_light" if pp is None else ", " + ", ".join(f"{k} {v}" for k, v in options.items())
    setup += ", step-major output" if job.outputs["path"].strides[0] < job.outputs["path"].strides[1] else ""
    setup += f", start tables of {job.start_info.n} nodes per axis" if job.start_info is not None else ""
    setup += ", paths in Morton order" if job.order is not None else ""
    print(f"{form}: {seeds} seeds x {steps} steps on {wp.get_device(device).name}{setup}: graph {graph_s * 1e3:.1f} ms wall; "
          f"per round ({rounds[0]} rounds, sampled every {SAMPLE_EVERY}): {lists_text}")
    total = sum(t for _, t in per.values())
    for name, (c, t) in sorted(per.items(), key=lambda kv: -kv[1][1]):
        print(f"  {name:40s} {c:6d} launches {t:10.2f} ms {100 * t / total:5.1f} %")


def pair_registers(text: str):
    """A --pair-registers value: "auto" (PAIR_REGISTERS), N (every kind; 0: the compiler's
    choice) or R/G (surfaces of revolution, the others)."""
    if text == "auto":
        return dict(PAIR_REGISTERS)
    caps = [int(x) or None for x in text.split("/")]
    if len(caps) == 1:
        return caps[0]
    if len(caps) != 2:
        raise SystemExit(f"--pair-registers: expected auto, N or R/G, got {text!r}")
    return {KIND_REVOLUTION: caps[0], KIND_GENERAL: caps[1]}


def profile_afm(args, major: bool, starts, order: str) -> None:
    """"afm" over every combination of the StepPairs options given."""
    sweep = {"block": args.pair_block, "registers": args.pair_registers,
             "combine_registers": args.combine_registers, "listed_threads": args.listed_threads}
    values = [[pair_registers(x) if name == "registers" else int(x) or None for x in v.split(",")]
              for name, v in sweep.items()]
    for combo in itertools.product(*values):
        profile("afm", args.device, args.seeds, args.steps, pair_options=dict(zip(sweep, combo)),
                compile_only=args.compile_only, step_major=major, starts=starts, order=order)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--seeds", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--formulations", default="ifds,afm")
    ap.add_argument("--light-steps", default=str(LIGHT_STEPS), help="steps per path and step_light launch, "
                    "comma-separated (a sweep)")
    ap.add_argument("--pair-block", default=str(PAIR_BLOCK), help='"afm" in passes over pairs: threads per block '
                    "of those launches, comma-separated (a sweep; 0: Warp's default)")
    ap.add_argument("--pair-registers", default="auto", help='"afm" in passes over pairs: register caps of the '
                    "solve launches, comma-separated (a sweep), each auto (afm.paths.PAIR_REGISTERS), N (every "
                    "kind; 0: the compiler's choice) or R/G (surfaces of revolution, the others)")
    ap.add_argument("--combine-registers", default=str(COMBINE_REGISTERS or 0), help="the same for the combination")
    ap.add_argument("--listed-threads", default="0", help="threads of the launches over listed pairs, "
                    "comma-separated (0: the default)")
    ap.add_argument("--step-major", default="auto", help="1: the paths' points and times held step-major on the "
                    "device (prepare_batch step_major), 0: path by path, auto: prepare_batch's default; comma-separated")
    ap.add_argument("--start-nodes", default="0", help='"afm": nodes per axis of the start tables, comma-separated '
                    "(0: afm bench trace's, afm.starts.STEP_START_NODES)")
    ap.add_argument("--order", default="auto", help="random: the paths in the seeds' order, morton: in their "
                    "Morton order, auto: prepare_batch's default (prepare_batch order); comma-separated")
    ap.add_argument("--compile-only", action="store_true", help="load each variant's kernels and stop")
    args = ap.parse_args(argv)
    wp.init()
    if not wp.get_device(args.device).is_cuda:
        raise SystemExit(f"--device must be a CUDA device (Warp times kernels on GPUs only), got {args.device!r}")
    majors = [None if x == "auto" else bool(int(x)) for x in args.step_major.split(",")]
    for form, major, order in itertools.product(args.formulations.split(","), majors, args.order.split(",")):
        if form == "afm":
            for nodes in (int(x) or STEP_START_NODES for x in args.start_nodes.split(",")):
                profile_afm(args, major, nodes, order)
        else:
            for ls in (int(x) for x in args.light_steps.split(",")):
                profile(form, args.device, args.seeds, args.steps, ls, compile_only=args.compile_only, step_major=major,
                        order=order)


if __name__ == "__main__":
    main()
