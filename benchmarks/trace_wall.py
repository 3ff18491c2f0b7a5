"""Wall time of the stepped tracer on the trace benchmark's batch, for checkouts side by side.

    python benchmarks/trace_wall.py [--roots DIR,DIR] [--rounds 2] [--formulation afm]
                                    [--seeds 100000] [--steps 1000] [--replays 3]
                                    [--device cuda:0] [--set block=128,listed_threads=262144]
                                    [--step-major] [--start-nodes 96]

Each checkout (a directory holding afm's source: this one by default; another commit, e.g.
``git worktree add ../base <commit>``) runs in a process of its own with that directory first
on the import path, on the batch of benchmarks/trace_kernels.py ``make_job`` (Table 1, seeds
within 0.4 m of the start, every path takes all ``--steps`` steps): one launch that compiles
and, on a GPU, captures the graph, then ``--replays`` launches, each timed as launch +
synchronize; the least and every time are printed. The rounds alternate the checkouts (A B
A B ...), so that a card's drift shows beside the difference: compare only within one run.
``--set`` sets StepPairs attributes before the first launch (integers; 0 or None for None)
where the checkout has them; ``--step-major``: prepare_batch(step_major=True);
``--start-nodes``: the "afm" start tables' nodes per axis (prepare_batch ``starts``).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def child(args) -> None:
    """Times one checkout (``args.child``) and prints one line."""
    root = os.path.abspath(args.child)
    sys.path[:0] = [root, os.path.join(root, "benchmarks")]
    import numpy as np
    import warp as wp

    from afm.device import init
    from trace_kernels import make_job

    init()  # Warp, quietly
    kw = {"step_major": True} if args.step_major else {}
    if args.start_nodes:
        kw["starts"] = args.start_nodes
    job = make_job(args.formulation, args.device, args.seeds, args.steps, **kw)
    for item in filter(None, args.set.split(",")):
        name, _, value = item.partition("=")
        if job.pairs is None or not hasattr(job.pairs, name):
            raise SystemExit(f"--set {name}: this checkout's batch has no StepPairs attribute {name!r}")
        setattr(job.pairs, name, None if value in ("0", "None") else int(value))
    t0 = time.perf_counter()
    job.launch()
    wp.synchronize_device(args.device)
    first = time.perf_counter() - t0
    times = []
    for _ in range(args.replays):
        t0 = time.perf_counter()
        job.launch()
        wp.synchronize_device(args.device)
        times.append(time.perf_counter() - t0)
    r = job.result()
    status = dict(zip(*(x.tolist() for x in np.unique(r.status, return_counts=True))))
    setup = (f"{' ' + args.set if args.set else ''}{' step-major' if args.step_major else ''}"
             f"{f' start tables of {args.start_nodes} nodes' if args.start_nodes else ''}")
    print(f"{args.label}: {args.formulation} {args.seeds} x {args.steps} on {wp.get_device(args.device).name}"
          f"{setup}: wall min {min(times) * 1e3:.1f} ms "
          f"(all {', '.join(f'{t * 1e3:.1f}' for t in times)}; first launch {first:.1f} s); "
          f"points {int(r.count.sum())}, status {status}", flush=True)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--roots", default=os.path.dirname(HERE), help="checkouts, comma-separated (default: this one)")
    ap.add_argument("--rounds", type=int, default=2, help="times each checkout runs, alternated")
    ap.add_argument("--formulation", default="afm", choices=("ifds", "afm"))
    ap.add_argument("--seeds", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--replays", type=int, default=3, help="timed launches per process")
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--set", default="", help="StepPairs attributes, name=int pairs, comma-separated")
    ap.add_argument("--step-major", action="store_true", help="prepare_batch(step_major=True)")
    ap.add_argument("--start-nodes", type=int, default=0, help='"afm" start tables\' nodes per axis (0: the default)')
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--label", default="", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    for name, value in (("rounds", args.rounds), ("seeds", args.seeds), ("steps", args.steps),
                        ("replays", args.replays)):
        if value < 1:
            ap.error(f"--{name} must be at least 1, got {value}")
    if args.child:
        child(args)
        return
    roots = [r for r in args.roots.split(",") if r]
    for r in roots:
        if not os.path.isfile(os.path.join(r, "benchmarks", "trace_kernels.py")):
            ap.error(f"--roots: {r!r} holds no benchmarks/trace_kernels.py (expected a checkout of afm)")
    passed = [f"--{k.replace('_', '-')}={getattr(args, k)}" for k in ("formulation", "seeds", "steps", "replays",
                                                                      "device", "set")]
    if args.step_major:
        passed.append("--step-major")
    if args.start_nodes:
        passed.append(f"--start-nodes={args.start_nodes}")
    for _ in range(args.rounds):
        for j, r in enumerate(roots):
            label = f"{chr(ord('A') + j)} {os.path.basename(os.path.abspath(r))}"
            done = subprocess.run([sys.executable, os.path.abspath(__file__), f"--child={r}", f"--label={label}",
                                   *passed], check=False)
            if done.returncode != 0:
                raise SystemExit(f"{label}: the checkout's run failed (exit status {done.returncode})")


if __name__ == "__main__":
    main()
