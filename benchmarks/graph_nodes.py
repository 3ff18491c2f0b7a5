"""What one node of a CUDA graph costs on this card, for the stepped tracer's plan.

    python benchmarks/graph_nodes.py [--device cuda:0] [--nodes 1000] [--threads 100000]

Captures graphs of ``--nodes`` nodes in a chain, each of one kind, and prints the replay's wall
time per node (median of 5 replays): a launch of an empty kernel over ``--threads`` threads
(blocks of 64) and over 64; a memset of three int32; a conditional node (wp.capture_if) whose
count is 0 (its body skipped) and one whose count is 1 (its body an empty launch). The
stepped tracer's steps are such chains (afm/paths.py ``_launch_stepped``): what its kernels
leave of a step's time is these costs. CUDA devices with conditional graph nodes only.
"""

from __future__ import annotations

import argparse
import statistics
import time

import warp as wp


@wp.kernel
def touch(flag: wp.array(dtype=wp.int32), out: wp.array(dtype=wp.int32)):
    """Writes only where flag[0] = 2 (never here): the launch is the cost."""
    i = wp.tid()
    if flag[0] == 2:
        out[i] = i


def per_node(device: str, nodes: int, body) -> float:
    """Wall seconds per node of a replayed chain of ``nodes`` calls of body()."""
    with wp.ScopedCapture(device=device) as cap:
        for _ in range(nodes):
            body()
    wp.capture_launch(cap.graph)
    wp.synchronize_device(device)
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        wp.capture_launch(cap.graph)
        wp.synchronize_device(device)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) / nodes


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--nodes", type=int, default=1000)
    ap.add_argument("--threads", type=int, default=100_000)
    args = ap.parse_args(argv)
    wp.init()
    dev = wp.get_device(args.device)
    if not dev.is_cuda or not wp.is_conditional_graph_supported():
        raise SystemExit(f"--device must be a CUDA device with conditional graph nodes, got {args.device!r}")
    flag = wp.zeros(1, dtype=wp.int32, device=dev)
    out = wp.zeros(max(args.threads, 64), dtype=wp.int32, device=dev)
    zero = wp.zeros(1, dtype=wp.int32, device=dev)
    one = wp.ones(1, dtype=wp.int32, device=dev)
    small = wp.zeros(3, dtype=wp.int32, device=dev)
    wp.load_module(touch.module, device=dev, block_dim=64)

    def launch(n: int):
        return lambda: wp.launch(touch, dim=n, inputs=[flag, out], device=dev, block_dim=64)

    cases = [
        (f"empty launch, {args.threads} threads", launch(args.threads)),
        ("empty launch, 64 threads", launch(64)),
        ("memset of 3 int32", small.zero_),
        ("conditional, count 0 (skipped)", lambda: wp.capture_if(zero, on_true=launch(64))),
        ("conditional, count 1 (an empty launch of 64)", lambda: wp.capture_if(one, on_true=launch(64))),
    ]
    print(f"{dev.name}, warp {wp.__version__}, chains of {args.nodes} nodes, wall per node:")
    for label, body in cases:
        print(f"  {label:46s} {per_node(dev, args.nodes, body) * 1e6:7.2f} us", flush=True)


if __name__ == "__main__":
    main()
