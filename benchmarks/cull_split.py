"""Time of the culled "ifds" field and of its culling pass's parts, one device.

    python benchmarks/cull_split.py [--device cuda:0] [--n 1000000] [--k 128] [--m 16]

The random K-obstacle scene of ``afm bench field``, N points in its bounds: the culled field
(m nearest, the loop kernel, launch + synchronize, median of 7), then kernels doing only
the culling pass (kernels/field.py nearest_obstacles), only its keys with the far moments,
and only the keys (Γ − 1 of every obstacle).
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
from afm.bench import scene_with  # noqa: E402
from afm.device import available_devices, resolve_device  # noqa: E402
from afm.field import field_params, obstacle_array  # noqa: E402
from afm.kernels import field as kf  # noqa: E402
from afm.kernels import options as ko  # noqa: E402

OPT = ko.own_module()


@wp.kernel(**OPT)
def cull_pass(points: wp.array(dtype=wp.vec3), rows: wp.array(dtype=kf.obstacle_row), count: int, m: int,
              prm: kf.FieldParams, out: wp.array(dtype=float)):
    i = wp.tid()
    sel, far = kf.nearest_obstacles(rows, count, points[i], m, prm)
    out[i] = float(sel[0]) + far[0]


@wp.kernel(**OPT)
def keys_and_moments(points: wp.array(dtype=wp.vec3), rows: wp.array(dtype=kf.obstacle_row), count: int, m: int,
                     prm: kf.FieldParams, out: wp.array(dtype=float)):
    i = wp.tid()
    far = wp.vec4()
    for j in range(count):
        far = far + kf.far_moments(kf.cull_key(rows, j, points[i], prm))
    out[i] = far[0]


@wp.kernel(**OPT)
def keys(points: wp.array(dtype=wp.vec3), rows: wp.array(dtype=kf.obstacle_row), count: int, m: int,
         prm: kf.FieldParams, out: wp.array(dtype=float)):
    i = wp.tid()
    s = float(0.0)
    for j in range(count):
        s += kf.cull_key(rows, j, points[i], prm)
    out[i] = s


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default=None, help="a Warp device (default: the first CUDA device, else cpu)")
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--k", type=int, default=128)
    ap.add_argument("--m", type=int, default=16)
    args = ap.parse_args(argv)
    dev = resolve_device(args.device if args.device else ("cuda:0" if "cuda:0" in available_devices() else "cpu"))
    n = args.n
    sc = scene_with(args.k).replace(planner={"nearest": args.m, "formulation": "ifds"})
    pts = np.random.default_rng(0).uniform(sc.bounds[0], sc.bounds[1], size=(n, 3)).astype(np.float32)
    rows = obstacle_array(sc.obstacle_rows.astype(np.float32), dev)
    prm = field_params(sc)
    p = wp.array(pts, dtype=wp.vec3, device=dev)
    out = wp.empty(n, dtype=float, device=dev)
    field = afm.Field(sc, device=dev, unroll=False)
    v = wp.empty(n, dtype=wp.vec3, device=dev)
    bad = wp.empty(n, dtype=wp.int32, device=dev)

    def timed(fn) -> float:
        fn()
        wp.synchronize_device(dev)
        ts = []
        for _ in range(7):
            t0 = time.perf_counter()
            fn()
            wp.synchronize_device(dev)
            ts.append(time.perf_counter() - t0)
        return float(np.median(ts)) * 1e3

    print(f"{wp.get_device(dev).name}: N = {n}, K = {args.k}, m = {args.m}")
    print(f"  culled field            {timed(lambda: field.launch(p, v, bad)):9.3f} ms")
    for name, kern in (("culling pass", cull_pass), ("keys and far moments", keys_and_moments), ("keys", keys)):
        t = timed(lambda: wp.launch(kern, dim=n, inputs=[p, rows, args.k, args.m, prm, out], device=dev, block_dim=128))
        print(f"  {name:22s}  {t:9.3f} ms")


if __name__ == "__main__":
    main()
