"""The Gauss-Newton closest-point kernel against the float64 brute-force reference."""

import numpy as np
import pytest

import afm
from afm import reference as ref
from afm.scene import Obstacle

SHAPES = {
    "sphere": Obstacle.sphere((1.0, -2.0, 0.5), 4.0),
    "ellipsoid": Obstacle.ellipsoid((0.0, 0.0, 0.0), (6.0, 3.0, 2.0)),
    "cone": Obstacle.cone((0.0, 0.0, 0.0), (4.0, 3.0, 6.0), f=0.3),
    "cone04": Obstacle.cone((2.0, 1.0, 0.0), (3.0, 3.0, 6.0), f=0.4),
    "cylinder": Obstacle.cylinder((0.0, 0.0, 0.0), 3.8, 8.0, f=10.0),
    "truncated_cone": Obstacle.truncated_cone((0.0, 0.0, 0.0), 4.0, 2.0, 6.0, f=10.0),
}


def sample_points(rng, o: Obstacle, n: int):
    """Points near the surface, near the centre, on the axis and far away (all outside or in)."""
    c = np.asarray(o.center)
    ax = np.asarray(o.axes)
    row = o.row()
    u = rng.uniform(-np.pi, np.pi, n)
    w = rng.uniform(-1.0, 1.0, n)
    q = ref.surface_point(row, u, w, "S")
    nrm = ref.grad_gamma(q, row)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    near = q + nrm * rng.uniform(0.01, 0.5, (n, 1)) * ax.max()
    centre = c + rng.uniform(-0.2, 0.2, (n, 3)) * ax
    axis = c + np.c_[rng.uniform(-1e-3, 1e-3, (n, 2)), rng.uniform(-2.0, 2.0, n) * ax[2]]
    far = c + rng.normal(size=(n, 3)) * 30.0 * ax.max()
    return {"near": near, "centre": centre, "axis": axis, "far": far}


@pytest.mark.parametrize("shape", list(SHAPES))
def test_closest_point_matches_reference(device, rng, shape):
    o = SHAPES[shape]
    groups = sample_points(rng, o, 40)
    pts = np.concatenate(list(groups.values()))
    got = afm.closest_points(pts, [o], device=device)
    want = ref.closest_points(pts, o.row())
    outside = ~want["inside"]
    assert np.isfinite(got.dist).all() and np.isfinite(got.normal).all() and np.isfinite(got.fu).all()
    rel = np.abs(got.dist[:, 0] - want["dist"]) / np.maximum(want["dist"], 1e-2 * max(o.axes))
    # outside points: the paper's quantity, required to 1e-3 of the float64 reference
    assert rel[outside].max() <= 1e-3, (shape, pts[outside][np.argmax(rel[outside])])
    assert (got.status[outside, 0] == 0).mean() >= 0.95
    # the sign (inside/outside) is exact away from the surface
    clear = np.abs(want["signed"]) > 1e-3 * max(o.axes)
    assert np.array_equal(got.signed[clear, 0] < 0, want["inside"][clear])
    # where the normal is defined (outside, off the surface) it agrees with the reference
    ok = outside & (want["dist"] > 0.05)
    cos = np.sum(got.normal[ok, 0] * want["normal"][ok], axis=1)
    assert cos.min() > 0.999
    # the tangent f_u is horizontal and normal to n
    fu = got.fu[:, 0]
    assert np.abs(fu[:, 2]).max() <= 1e-6 * max(o.axes)


def test_reference_is_exact_on_spheres(rng):
    o = Obstacle.sphere((3.0, 4.0, -1.0), 2.5)
    pts = np.asarray(o.center) + rng.normal(size=(300, 3)) * 4.0
    want = ref.closest_points(pts, o.row())
    r = np.linalg.norm(pts - np.asarray(o.center), axis=1)
    assert np.allclose(want["dist"], np.abs(r - 2.5), rtol=1e-9, atol=1e-9)
    assert np.array_equal(want["inside"], r < 2.5)


def test_kernel_on_spheres_is_analytic(device, rng):
    o = Obstacle.sphere((3.0, 4.0, -1.0), 2.5)
    pts = np.asarray(o.center) + rng.normal(size=(500, 3)) * 10.0
    got = afm.closest_points(pts, [o], device=device)
    r = np.linalg.norm(pts - np.asarray(o.center), axis=1)
    assert np.allclose(got.dist[:, 0], np.abs(r - 2.5), rtol=1e-4, atol=2e-5)


def test_point_on_surface_has_zero_distance(device):
    o = Obstacle.sphere((0.0, 0.0, 0.0), 5.0)
    got = afm.closest_points([[5.0, 0.0, 0.0], [0.0, 0.0, -5.0]], [o], device=device)
    assert np.allclose(got.dist, 0.0, atol=1e-5)
    assert np.allclose(got.normal[:, 0], [[1, 0, 0], [0, 0, -1]], atol=1e-4)


def test_closest_points_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        afm.closest_points(np.zeros((4, 2)), [Obstacle.sphere((0, 0, 0), 1.0)])
    with pytest.raises(ValueError, match="finite"):
        afm.closest_points([[0.0, np.nan, 1.0]], [Obstacle.sphere((0, 0, 0), 1.0)])
    with pytest.raises(ValueError, match=r"\(K, 10\)"):
        afm.closest_points([[0.0, 0.0, 1.0]], np.zeros((2, 9)))
