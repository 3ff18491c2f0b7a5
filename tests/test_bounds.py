"""The distance bounds of the least-clearance passes (kernels/field.py slab_bound,
kernels/trace.py union_gap) against float64 NumPy, on every device."""

import numpy as np
import warp as wp

from afm import generate, reference as ref
from afm.field import obstacle_array
from afm.kernels import field as kf
from afm.kernels import geometry as kg
from afm.kernels import options as ko
from afm.kernels import trace as kt
from afm.scene import Obstacle


@wp.kernel(**ko.own_module())  # as the tracer's
def _slab_bounds(points: wp.array(dtype=wp.vec3), rows: wp.array(dtype=kg.obstacle_row), out: wp.array2d(dtype=float)):
    i, k = wp.tid()
    out[i, k] = kf.slab_bound(rows, k, points[i])


@wp.kernel(**ko.own_module())
def _union_gaps(p: wp.array(dtype=wp.vec3), qa: wp.array(dtype=wp.vec3), ra: wp.array(dtype=float),
                qb: wp.array(dtype=wp.vec3), rb: wp.array(dtype=float), out: wp.array(dtype=float)):
    i = wp.tid()
    out[i] = kt.union_gap(p[i], qa[i], ra[i], qb[i], rb[i])


def _slab_bound_np(pts, row):
    """slab_bound in float64 from the scene row (the same boxes, unwidened)."""
    a, b, c = row[3:6]
    d, e, f = row[6:9]
    edges = np.asarray(kf.SLAB_EDGES)
    g = 1.0 - edges[:-1] ** (2.0 * f)
    sm = 1.0 + row[9] * (edges[1:] if row[9] > 0.0 else edges[:-1])
    hx, hy = a * sm * g ** (1.0 / (2.0 * d)), b * sm * g ** (1.0 / (2.0 * e))
    q = np.abs(pts - row[:3])
    dx = np.maximum(q[:, None, 0] - hx, 0.0)
    dy = np.maximum(q[:, None, 1] - hy, 0.0)
    dz = np.maximum(np.maximum(c * edges[:-1] - q[:, None, 2], q[:, None, 2] - c * edges[1:]), 0.0)
    return np.sqrt(dx * dx + dy * dy + dz * dz).min(axis=1)


def test_slab_bound(device, rng):
    """The kernel's bound matches its float64 formula, never exceeds the float64 distance
    (every shape, tapered and mixed exponents too) and is tighter than the bounding box
    for cones."""
    sc = generate.random_scene(rng, 40, box=((0, 0, 0), (20, 20, 6)), size=(1.0, 4.0))
    extra = [Obstacle.superquadric(rng.uniform(0, 20, 3), rng.uniform(1, 4, 3), ex, taper)
             for ex, taper in (((1, 1, 1), 0.5), ((1, 1, 0.4), -0.5), ((0.7, 1.3, 2.5), 0.0), ((2, 1, 0.3), 0.3))]
    rows = np.vstack([sc.obstacle_rows] + [o.row() for o in extra])
    pts = rng.uniform((-5, -5, -3), (25, 25, 9), size=(400, 3))
    out = wp.empty((len(pts), len(rows)), dtype=float, device=device)
    wp.launch(_slab_bounds, dim=out.shape, inputs=[wp.array(pts.astype(np.float32), dtype=wp.vec3, device=device),
                                                   obstacle_array(rows, device), out],
              device=device)
    got = out.numpy()
    tighter = 0
    for k, row in enumerate(rows):
        want = _slab_bound_np(pts.astype(np.float32).astype(np.float64), row)
        assert np.allclose(got[:, k], want, atol=1e-4 * row[3:6].max() + 1e-5), f"obstacle {k}"
        dist = ref.closest_points(pts, row)["signed"]
        assert (got[:, k] <= np.maximum(dist, 0.0) + 1e-5).all(), f"obstacle {k}: a bound above the distance"
        sm = max(1.0, 1.0 + row[9])
        box = np.linalg.norm(np.maximum(np.abs(pts - row[:3]) - row[3:6] * [sm, sm, 1.0], 0.0), axis=1)
        if row[8] < 1.0:
            tighter += int((got[:, k] > box + 0.1).sum())
    assert tighter > 0


def test_union_gap(device, rng):
    """union_gap against the distance to the outside of two balls by dense sampling of their
    spheres in float64: a lower bound, within the sampling's resolution of it, and at least
    each ball's own gap."""
    n = 300
    qa = rng.uniform(-1, 1, (n, 3))
    ra = rng.uniform(0.2, 2.0, n)
    qb = qa + rng.normal(size=(n, 3)) * rng.uniform(0.0, 2.5, (n, 1))
    rb = rng.uniform(0.2, 2.0, n)
    rb[:20] = -1.0  # no second ball
    w = rng.uniform(0, 1, (n, 1))
    p = qa * (1 - w) + qb * w + rng.normal(scale=0.3, size=(n, 3))
    arr = lambda x, t=wp.vec3: wp.array(np.asarray(x, np.float32), dtype=t, device=device)  # noqa: E731
    out = wp.empty(n, dtype=float, device=device)
    wp.launch(_union_gaps, dim=n, inputs=[arr(p), arr(qa), arr(ra, float), arr(qb), arr(rb, float), out], device=device)
    got = out.numpy().astype(np.float64)
    # unit directions on a fine spiral
    m = 40000
    z = 1 - (2 * np.arange(m) + 1) / m
    phi = np.arange(m) * np.pi * (3 - np.sqrt(5))
    dirs = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], axis=1)
    res = np.sqrt(4 * np.pi / m) * 2.0  # spacing on the largest sphere
    for i in range(n):
        single = max(ra[i] - np.linalg.norm(p[i] - qa[i]), rb[i] - np.linalg.norm(p[i] - qb[i]) if rb[i] > 0 else -np.inf)
        cands = [qa[i] + ra[i] * dirs]
        if rb[i] > 0:
            cands.append(qb[i] + rb[i] * dirs)
        pts = np.vstack(cands)
        outside = np.linalg.norm(pts - qa[i], axis=1) >= ra[i] - 1e-12
        if rb[i] > 0:
            outside &= np.linalg.norm(pts - qb[i], axis=1) >= rb[i] - 1e-12
        if single <= 0:
            assert got[i] <= single + 1e-5, i
            continue
        want = np.linalg.norm(pts[outside] - p[i], axis=1).min()
        assert got[i] <= want + 1e-5, f"case {i}: {got[i]} above the true gap {want}"
        assert got[i] >= want - res, f"case {i}: {got[i]} below the true gap {want} by more than the sampling"
        assert got[i] >= single - 1e-5, i
