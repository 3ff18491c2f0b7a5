"""GPU time of each kernel of the stepped tracer on the Table 1 scene.

    python benchmarks/trace_kernels.py [--device cuda:0] [--seeds 100000] [--steps 1000]
                                       [--formulations ifds,afm] [--heavy-block B] [--light-steps 1,4,8]

Traces the batch of ``afm bench trace`` (seeds within 0.4 m of the start, every path takes
all ``steps`` steps) once through the CUDA graph (the tracer as shipped, wall time), then
once more launching the same kernels one by one (and the least-clearance passes after the steps) with
Warp's activity timing, and prints each
kernel's summed GPU time and launch count, and the paths handed to ``step_clear`` and
``step_full`` per round of launches (sampled every 50 rounds; a round takes up to
``--light-steps`` steps of each path, afm.paths.LIGHT_STEPS by default). CUDA devices only: Warp times kernels on
GPUs alone.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir))

import warp as wp  # noqa: E402

import afm  # noqa: E402
from afm.bench import TRACE_STEP  # noqa: E402
from afm.experiments import scene_path  # noqa: E402
from afm.kernels import trace as kt  # noqa: E402
from afm.paths import LIGHT_STEPS, STEP_BLOCK, prepare_batch  # noqa: E402

SAMPLE_EVERY = 50  # steps between reads of the hand-off counts


def profile(form: str, device: str, seeds: int, steps: int, heavy_block: int = 256, light_steps: int = LIGHT_STEPS) -> None:
    sc = afm.load_scene(scene_path("table1"))
    rng = np.random.default_rng(1)
    pts = np.asarray(sc.start) + rng.uniform(-0.4, 0.4, size=(seeds, 3)) * [1, 1, 0.5]
    pl = sc.replace(planner={"formulation": form}).planner
    job = prepare_batch(sc, pts, [(pl, sc.uav.safety_radius)], np.zeros(seeds, np.int32), integrator="euler",
                        step=TRACE_STEP, max_steps=steps, goal_tolerance=pl.goal_tolerance, device=device, stepped=True)
    job.light_steps = light_steps  # before the graph's capture, which keeps it
    job.launch()  # compiles, captures the graph
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    job.launch()
    wp.synchronize_device(device)
    graph_s = time.perf_counter() - t0
    seeds_a, rows, k, mesh_ids, mesh_rows, m, prms, vos, tp, terms, warm, tabs = job.inputs
    store, lists, counts = job._stepped_buffers()
    heavy_n = job.heavy_threads()
    heavy = [rows, k, mesh_ids, mesh_rows, m, prms, vos, tp, terms, warm, tabs, store, lists, counts, heavy_n]
    handed = np.zeros(2)
    rounds = 0
    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
    wp.launch(kt.step_begin, dim=seeds, inputs=[seeds_a, rows, k, mesh_ids, mesh_rows, m, prms, vos, tp, terms, warm,
                                                tabs, store], device=device)
    for s in range(steps):
        counts.zero_()
        wp.launch(job.light, dim=seeds, inputs=[rows, job.table, k, m, prms, vos, tp, warm, store, lists, counts,
                                                job.light_steps], device=device,
                  block_dim=STEP_BLOCK)
        for kern, c in ((kt.step_clear, kt.LIST_CLEAR), (kt.step_full, kt.LIST_FULL)):
            # as the tracer's graph does: only where the list is not empty
            wp.capture_if(counts[c:c + 1], on_true=lambda kern=kern: wp.launch(kern, dim=heavy_n, inputs=heavy,
                                                                                device=device, block_dim=heavy_block))
        if s % SAMPLE_EVERY == 0:
            handed += counts.numpy()[:2]
            rounds += 1
            counts.zero_()
            wp.launch(kt.count_live, dim=seeds, inputs=[store, tp, counts], device=device)
            if int(counts.numpy()[2]) == 0:
                break
    job.least_clearance()
    results = wp.timing_end()
    per = {}
    for r in results:
        name = r.name.split("_cuda")[0].replace("forward kernel ", "")
        c, t = per.get(name, (0, 0.0))
        per[name] = (c + 1, t + r.elapsed)
    samples = max(1, rounds)
    print(f"{form}: {seeds} seeds x {steps} steps on {wp.get_device(device).name}, {light_steps} per step_light: "
          f"graph {graph_s * 1e3:.1f} ms wall; "
          f"handed per round: step_clear {handed[0] / samples:.0f}, step_full {handed[1] / samples:.0f}")
    for name, (c, t) in sorted(per.items(), key=lambda kv: -kv[1][1]):
        print(f"  {name:40s} {c:6d} launches {t:10.2f} ms")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--seeds", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--formulations", default="ifds,afm")
    ap.add_argument("--light-steps", default=str(LIGHT_STEPS), help="steps per path and step_light launch, "
                    "comma-separated (a sweep)")
    ap.add_argument("--heavy-block", type=int, default=256, help="threads per block of step_clear and step_full "
                    "in the timed kernel-by-kernel run (the tracer itself launches them with 256)")
    args = ap.parse_args(argv)
    wp.init()
    if not wp.get_device(args.device).is_cuda:
        raise SystemExit(f"--device must be a CUDA device (Warp times kernels on GPUs only), got {args.device!r}")
    for form in args.formulations.split(","):
        for ls in (int(x) for x in args.light_steps.split(",")):
            profile(form, args.device, args.seeds, args.steps, args.heavy_block, ls)


if __name__ == "__main__":
    main()
