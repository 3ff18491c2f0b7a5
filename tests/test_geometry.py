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


def excess_over_reference(pts, got, want, row, i: int = 0) -> np.ndarray:
    """(D* - D*_ref)⁺ / max(D*_ref, L/100) per point: how much farther the kernel's answer is
    than the float64 reference's. The reference samples the surface by brute force, so it can
    miss a minimum near a cusp; where the kernel's answer is nearer by more than 1e-3, check
    that its Q* is a genuine surface point at that distance (then the reference is the worse)."""
    L = row[3:6].max()
    scale = np.maximum(want["dist"], 1e-2 * L)
    d = got.dist[:, i].astype(np.float64)
    nearer = (want["dist"] - d) / scale > 1e-3
    if nearer.any():
        q = got.q[nearer, i].astype(np.float64)
        assert np.abs(ref.gamma(q, row) - 1.0).max() <= 1e-3, "a nearer answer off the surface"
        assert np.allclose(np.linalg.norm(pts[nearer] - q, axis=1), d[nearer], rtol=1e-4, atol=1e-5 * L)
    return np.maximum(d - want["dist"], 0.0) / scale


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
    rel = excess_over_reference(pts, got, want, o.row())
    # outside points: the paper's quantity, required to 1e-3 of the float64 reference (or nearer)
    assert rel[outside].max() <= 1e-3, (shape, pts[outside][np.argmax(rel[outside])])
    assert (got.status[outside, 0] == 0).mean() >= 0.95
    # the sign (inside/outside) is exact away from the surface
    clear = np.abs(want["signed"]) > 1e-3 * max(o.axes)
    assert np.array_equal(got.signed[clear, 0] < 0, want["inside"][clear])
    # where the normal is defined (outside, off the surface) it agrees with the reference
    # (at the same closest point: a point equidistant from two, e.g. across a crease, may get
    # either, and each one's normal is exact for it)
    assert np.allclose(np.linalg.norm(pts - got.q[:, 0], axis=1), got.dist[:, 0], rtol=1e-4, atol=1e-5 * max(o.axes))
    ok = outside & (want["dist"] > 0.05) & (np.linalg.norm(got.q[:, 0] - want["q"], axis=1) <= 1e-2 * max(o.axes))
    cos = np.sum(got.normal[ok, 0] * want["normal"][ok], axis=1)
    assert cos.min() > 0.999
    # the tangent f_u is horizontal and normal to n
    fu = got.fu[:, 0]
    assert np.abs(fu[:, 2]).max() <= 1e-6 * max(o.axes)



def lobed_superquadric(rng, sharpest: float) -> Obstacle:
    """A random superquadric whose horizontal sections are not ellipses: one of d, e in
    [0.4, sharpest] (lobed, with concave sides), the other in [0.4, 3], f in [0.5, 4]."""
    d, e = rng.uniform(0.4, sharpest), rng.uniform(0.4, 3.0)
    if rng.random() < 0.5:
        d, e = e, d
    return Obstacle.superquadric(rng.uniform(-5, 5, 3), rng.uniform(1.5, 5.0, 3), (d, e, rng.uniform(0.5, 4.0)))


def shell_check(rng, o: Obstacle, n: int, r0: float, r1: float, device):
    """Cold solves at n points r0-r1 L from the centre in random directions against the
    reference: (excess_over_reference, unconverged flags) of the outside points."""
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    pts = np.asarray(o.center) + dirs * rng.uniform(r0, r1, (n, 1)) * max(o.axes)
    want = ref.closest_points(pts, o.row())
    got = afm.closest_points(pts, [o], device=device)
    assert np.isfinite(got.dist).all()
    out = ~want["inside"]
    return excess_over_reference(pts, got, want, o.row())[out], got.status[out, 0] != 0


def test_superquadric_sections_find_the_nearest_lobe(device, rng):
    """Random superquadrics whose horizontal sections are not ellipses (d ≠ 1 or e ≠ 1, one of
    them below 0.7: lobed, with concave sides), points 2-12 L away: the cold solve samples
    their azimuths widely enough to start on the nearest lobe (from the point's azimuth and
    its quarter turns alone, 1-4 % of such points ended on a farther one, up to 10 % farther;
    near the tips of the lobes some points still do, measured in benchmarks/README.md)."""
    rels = []
    for _ in range(6):
        rels.append(shell_check(rng, lobed_superquadric(rng, 0.7), 200, 2.0, 12.0, device)[0])
    rel = np.concatenate(rels)
    assert rel.max() <= 1e-2, rel.max()


def test_superquadric_tips_pick_the_nearer_flank(device, rng):
    """Sections with an exponent d or e in [0.4, 0.55] have sharp tips, where ∂Q/∂u vanishes and
    the two flanks lie close together; points near the surface (D* up to L/2): a converged answer
    on the far flank or stalled at the tip is re-run from the near flank (or its mirror image:
    the nearest point lies in the point's octant). Before, six draws of these 2,400 points had
    4-13 converged answers over 1 % too far (up to 2.25 D* in other draws); since, 0.24 on
    average over 141 draws on the CPU (0 in 115, 1 in 19, 2 in 4, 3 in 2, 4 in 1; at most 7.9 %
    too far in the 81 where that was kept: tips on flat tops, left open, benchmarks/README.md).
    A draw passes with at most 5 and none over 25 % too far: all 141 would, the old solver's
    draws (4-13 each) mostly would not, and its answers up to 2.25 D* never."""
    rels, oks = [], []
    for _ in range(40):
        o = lobed_superquadric(rng, 0.55)
        pts = sample_points(rng, o, 60)["near"]
        got = afm.closest_points(pts, [o], device=device)
        assert np.isfinite(got.dist).all()
        rels.append(excess_over_reference(pts, got, ref.closest_points(pts, o.row()), o.row()))
        oks.append(got.status[:, 0] == 0)
    rel, ok = np.concatenate(rels), np.concatenate(oks)
    assert ok.mean() >= 0.99
    assert (rel[ok] > 1e-2).sum() <= 5, np.sort(rel[ok])[-7:]
    assert rel[ok].max() <= 0.25, np.sort(rel[ok])[-7:]


def test_boxy_superquadrics_converge(device, rng):
    """Superquadrics with every exponent in [1.5, 5] (boxy sections and tops), points 1-3 L
    away: beside u = π/2 (cos u = 0, d > 1) ∂Q/∂u is ~10⁴ times ∂Q/∂t once u is within float32
    of it, and a damping sized by the trace of JᵀJ froze the meridian's step there; damped by
    its own size, the solve converges."""
    rels, bad = [], []
    for _ in range(12):
        o = Obstacle.superquadric(rng.uniform(-5, 5, 3), rng.uniform(1.0, 6.0, 3), tuple(rng.uniform(1.5, 5.0, 3)))
        rel, unconverged = shell_check(rng, o, 300, 1.0, 3.0, device)
        rels.append(rel)
        bad.append(unconverged)
    bad = np.concatenate(bad)
    # 150 draws: 0-0.2 % unconverged, 0-6 points over 1 % too far (before, 60 draws: 1.6-4.8 %
    # and 6-30); the points over 1 % now lie beside flat faces, where float32's u near π/2
    # cannot put Q* nearer than ~10⁻² L to the answer
    assert bad.mean() <= 6e-3, (bad.sum(), bad.size)
    assert (np.concatenate(rels) > 1e-2).sum() <= 10


def test_tangents_above_poles_and_apices(device, rng):
    """f_u (the tangential term's direction) at points above the poles and apices of random
    elliptic-section superquadrics and cones: there D*² is nearly flat in u, and the
    trace-damped polish step left tangents up to 7° off (over 0.5°: 0.30-0.55 % of 2,000
    points before, 0-0.05 % after, in six draws; in 70 later draws at most 4 points, 0.2 %,
    and the code before the fix 0.35-0.75 % in six of them)."""
    angles = []
    for _ in range(20):
        ax = rng.uniform(1.5, 5.0, 3)
        o = Obstacle.superquadric(rng.uniform(-5, 5, 3), ax, (1.0, 1.0, float(rng.choice([0.3, 0.45, 0.49, 0.7, 1.0, 2.0]))))
        n = 100
        side = np.sign(rng.uniform(-1, 1, n)) * ax[2] * rng.uniform(1.1, 3.0, n)
        pts = np.asarray(o.center) + np.c_[rng.normal(0, 0.3, (n, 2)) * ax[:2], side]
        want = ref.closest_points(pts, o.row())
        got = afm.closest_points(pts, [o], device=device)
        fr, fg = np.linalg.norm(want["fu"], axis=1), np.linalg.norm(got.fu[:, 0], axis=1)
        ok = ~want["inside"] & (fr > 1e-3 * ax.max()) & (got.status[:, 0] == 0)
        cos = np.sum(want["fu"] * got.fu[:, 0], axis=1)[ok] / (fr[ok] * fg[ok])
        angles.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    a = np.concatenate(angles)
    assert a.size > 1500
    assert np.mean(a > 0.5) <= 0.0025, (np.mean(a > 0.5), np.sort(a)[-5:])


def test_points_beyond_boxy_caps_find_the_cap(device, rng):
    """Points beyond the caps (within their footprint) of boxy, tapered superquadrics: on a
    boxy cap x ∝ (r cos u)^(1/d) puts most of it within r ≲ 0.1 of chart P's pole, between two
    start samples, and a side point's basin could win (D* up to 33 times the true one, reported
    converged, in 3,000-point draws; after the cap start, within 0.5 % of L); 4,500 points here.
    Less the float32 floor of the azimuth: |cos u|, |sin u| come no nearer 0 than ~2 ulps of
    π/2 (2.4e-7), so a foot on a boxy cap nearer an axis than a s (r₀ 2.4e-7)^(1/e) (a of that
    axis, s the cap's taper scale, e its exponent: 7 cm for e = 4.7, a s = 4.4 m) has no
    float32 azimuth; it can sit that far off."""
    worst = []
    for _ in range(30):
        ax = rng.uniform(1.0, 5.0, 3)
        k = float(rng.choice([0.0, rng.uniform(-0.5, 1.0)]))
        o = Obstacle.superquadric(rng.uniform(-5, 5, 3), ax, tuple(rng.uniform(1.5, 5.0, 3)), taper=k)
        n = 150
        lateral = rng.uniform(-1, 1, (n, 2)) * ax[:2] * (1 + max(k, 0.0))
        pts = np.asarray(o.center) + np.c_[lateral, np.sign(rng.uniform(-1, 1, n)) * ax[2] * rng.uniform(1.02, 2.0, n)]
        want = ref.closest_points(pts, o.row())
        got = afm.closest_points(pts, [o], device=device)
        out = ~want["inside"]
        # a wrong basin is far off both relatively and in m over L (beside the cap's middle,
        # float32's u steps still leave ~1 cm at D* of a few cm: benchmarks/README.md)
        e, sc = np.asarray(o.exponents), 1.0 + k
        r0 = np.hypot(*[(np.abs(lateral[:, a]) / (ax[a] * sc)) ** e[a] for a in range(2)])
        floor = np.max([np.maximum(sc * ax[a] * (r0 * 2.4e-7) ** (1.0 / e[a]) - np.abs(lateral[:, a]), 0.0)
                        for a in range(2)], axis=0)  # where the foot's coordinate is nearer 0 than that
        allow = (np.hypot(want["dist"], floor) - want["dist"])[out]
        rel = np.maximum(excess_over_reference(pts, got, want, o.row())[out]
                         - allow / np.maximum(want["dist"][out], 0.01 * ax.max()), 0.0) / 0.3
        over = (got.dist[out, 0] - want["dist"][out] - allow) / (0.01 * ax.max())
        worst.append(np.minimum(rel, over).max())
    assert max(worst) <= 1.0, np.sort(worst)[-3:]


def test_flat_superquadrics_converge(device, rng):
    """Superquadrics with one short axis (0.5-1.5 m against 3-6 m), elliptic or any sections,
    points 1-3 L away: far from such a surface the Newton matrix is nearly singular and its
    step may turn the azimuth by 10-30 rad; clipping du alone to the largest turn left dt
    whole and the step uphill, and the run stopped at its start; now the step is shortened
    whole."""
    n_bad = n_far = n_bad_far = 0
    for i in range(30):
        ax = rng.uniform(3.0, 6.0, 3)
        ax[rng.integers(3)] = rng.uniform(0.5, 1.5)
        ex = (1.0, 1.0, rng.uniform(0.5, 4.0)) if i % 2 == 0 else tuple(rng.uniform(0.4, 5.0, 3))
        rel, unconverged = shell_check(rng, Obstacle.superquadric(rng.uniform(-5, 5, 3), ax, ex), 300, 1.0, 3.0, device)
        n_bad += unconverged.sum()
        n_far += (rel > 1e-3).sum()
        n_bad_far += (unconverged & (rel > 1e-3)).sum()
    # ~9,000 points: 7-20 unconverged before in 10 draws (8-41 in 12 later ones, 8-35 of
    # them over 10⁻³ off: the runs stopped at their start); after, 0-6 unconverged in 70
    # draws, at most 1 of them off (the others met the distance, not the stop test). The
    # points over 10⁻³ are those and, converged, some beside flat faces: float32's u there.
    assert n_bad <= 10 and n_bad_far <= 3 and n_far <= 12, (n_bad, n_bad_far, n_far)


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


# ----------------------------------------------------------------------------- fast paths
# spheres: closed form; surfaces of revolution (a = b, d = e = 1): 1-D solves in the meridian
# plane of the point (kernels/geometry.py closest_sphere, closest_revolution)

REV_F = (0.3, 0.45, 0.7, 1.0, 2.0, 5.0, 10.0)


def revolution_row(rng):
    """A random surface of revolution: a = b, c, f from REV_F, taper 0 or ±0.5 (kernel row)."""
    a = float(rng.uniform(1.0, 6.0))
    c = float(rng.uniform(1.0, 8.0))
    return np.array([*rng.uniform(-20.0, 20.0, 3), a, a, c, 1.0, 1.0, float(rng.choice(REV_F)),
                     float(rng.choice([0.0, 0.5, -0.5]))])


def revolution_points(rng, row, n):
    """Points near the surface, inside, on the axis, at the poles and rims, and far away."""
    c, ax = row[:3], row[3:6]
    L = ax.max()
    u = rng.uniform(-np.pi, np.pi, n)
    q = ref.surface_point(row, u, rng.uniform(-1.0, 1.0, n), "S")
    qp = ref.surface_point(row, u, rng.uniform(-0.5 * np.pi, 0.5 * np.pi, n), "P")
    nrm = ref.grad_gamma(q, row)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    near = q + nrm * rng.uniform(0.01, 0.5, (n, 1)) * L
    inside = c + rng.uniform(-0.6, 0.6, (n, 3)) * ax
    axis = c + np.c_[np.zeros((n, 2)), rng.uniform(-2.0, 2.0, n) * ax[2]]
    axis[: n // 2, :2] += rng.uniform(-1e-3, 1e-3, (n // 2, 2))
    special = c + np.array([[0, 0, 0], [0, 0, ax[2]], [0, 0, -ax[2]], [ax[0], 0, 0], [0, -ax[0], 0],
                            [ax[0] * 1.3, 0, ax[2] * 1.3], [0, 1e4 * L, 0], [0, 0, -1e4 * L],
                            [1e4 * L, 1e4 * L, 1e4 * L]], dtype=float)
    far = c + rng.normal(size=(n, 3)) * 30.0 * L
    pts = np.concatenate([near, qp, q, inside, axis, special, far])
    on = np.zeros(len(pts), bool)
    on[n:3 * n] = True  # exactly on the surface (float32 rounds them off by ~1e-7 |x|)
    return pts, on


def test_revolution_fast_path_matches_reference(device, rng):
    rows = np.stack([revolution_row(rng) for _ in range(10)])
    for k, row in enumerate(rows):
        pts, on = revolution_points(rng, row, 25)
        got = afm.closest_points(pts, row[None], device=device)
        want = ref.closest_points(pts, row)
        L = row[3:6].max()
        what = f"row {row.tolist()}"
        assert np.isfinite(got.dist).all() and np.isfinite(got.normal).all() and np.isfinite(got.fu).all(), what
        assert np.isfinite(got.q).all() and np.isfinite(got.signed).all(), what
        outside = ~want["inside"]
        rel = excess_over_reference(pts, got, want, row)
        # on the surface D* is float32 noise, amplified at a cone's cusp (as the general solver)
        assert (got.dist[on, 0] <= 1e-3 * L).all(), what
        outside &= ~on
        assert rel[outside].max() <= 1e-3, (what, pts[outside][np.argmax(rel[outside])])
        assert (got.status[outside, 0] == 0).mean() >= 0.95, what
        clear = np.abs(want["signed"]) > 1e-3 * L
        assert np.array_equal(got.signed[clear, 0] < 0, want["inside"][clear]), what
        # at the same closest point (one equidistant from two may get either)
        ok = outside & (want["dist"] > 0.05) & (np.linalg.norm(got.q[:, 0] - want["q"], axis=1) <= 1e-2 * L)
        assert np.sum(got.normal[ok, 0] * want["normal"][ok], axis=1).min() > 0.999, what
        # Q* is D* away; f_u is horizontal and normal to n (off the surface: there n is
        # along x - Q*, which float32 resolves)
        assert np.allclose(np.linalg.norm(pts - got.q[:, 0], axis=1), got.dist[:, 0], rtol=1e-4, atol=1e-5 * L)
        fu = got.fu[:, 0]
        assert np.abs(fu[:, 2]).max() == 0.0
        off = got.dist[:, 0] > 1e-3 * L
        dot = np.abs(np.sum(fu * got.normal[:, 0], axis=1))
        assert (dot[off] <= 1e-4 * np.linalg.norm(fu[off], axis=1) + 1e-6 * L).all(), what


def test_sphere_fast_path_is_exact(device, rng):
    c = rng.uniform(-10.0, 10.0, 3)
    R = float(rng.uniform(0.5, 8.0))
    o = Obstacle.sphere(tuple(c), R)
    d = rng.normal(size=(400, 3))
    d[:50, :2] = 0.0  # on the axis
    r = np.concatenate([rng.uniform(0.0, 3.0, 300), np.full(50, 1.0), rng.uniform(1e2, 1e4, 50)]) * R
    pts = np.concatenate([c + d / np.linalg.norm(d, axis=1, keepdims=True) * r[:, None], c[None]])
    got = afm.closest_points(pts, [o], device=device)
    x = pts - c
    rx = np.linalg.norm(x, axis=1)
    m = rx > 1e-2 * R  # directions: float32 rounds the points by ~1e-7 (|c| + R)
    assert np.allclose(got.dist[:, 0], np.abs(rx - R), rtol=1e-5, atol=1e-5 * R)
    assert np.allclose(got.signed[m, 0], rx[m] - R, rtol=1e-5, atol=1e-5 * R)
    assert np.allclose(got.q[m, 0], c + R * x[m] / rx[m, None], atol=1e-5 * (R + np.abs(c).max()))
    # the direction of a point rounded to float32 (~6e-8 of its coordinates) turns by that over rx
    tol_n = 1e-5 + 1e-6 * (np.abs(c).max() + rx[m]) / rx[m]
    assert (np.abs(got.normal[m, 0] - x[m] / rx[m, None]) <= tol_n[:, None]).all()
    fu = R * np.c_[-x[:, 1], x[:, 0], np.zeros(len(x))] / np.where(m, rx, 1.0)[:, None]
    assert (np.abs(got.fu[m, 0] - fu[m]) <= R * tol_n[:, None]).all()
    assert np.abs(got.fu[:50, 0]).max() <= 1e-6 * R  # on the axis: a pole, f_u = 0
    assert (got.status == 0).all()
    # the centre: Q* = c + (R, 0, 0), finite normal and tangent
    assert got.dist[-1, 0] == pytest.approx(R, rel=1e-6) and got.signed[-1, 0] == pytest.approx(-R, rel=1e-6)
    assert np.allclose(got.q[-1, 0], c + [R, 0.0, 0.0], atol=1e-5 * (R + np.abs(c).max()))
    assert np.allclose(got.normal[-1, 0], [1.0, 0.0, 0.0]) and np.allclose(got.fu[-1, 0], [0.0, R, 0.0])


def test_cusped_elliptic_cones_find_the_nearest_kind_of_minimum(device, rng):
    """Elliptic cones with f < 1/2 have edge minima (rim ζ = 0, apex) beside the smooth ones
    on their sheets; Gauss-Newton started near one kind can end on another. Over random such
    cones and points around them, converged answers are within 1e-3 of the float64 distance
    (at most 2 of ~6,000 may miss: a start sample can still fall wrong) and ≥ 99 % converge."""
    wrong = total = unconverged = 0
    for _ in range(20):
        a, b = rng.uniform(1.0, 5.0, 2)
        c, f = rng.uniform(2.0, 8.0), rng.uniform(0.25, 0.5)
        row = np.array([0.0, 0.0, 0.0, a, b, c, 1.0, 1.0, f, 0.0])
        d = rng.normal(size=(300, 3))
        pts = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.5, 4.0, (300, 1)) * max(a, b, c)
        got = afm.closest_points(pts, row[None], device=device)
        want = ref.closest_points(pts, row)
        out = ~want["inside"]
        rel = excess_over_reference(pts, got, want, row)
        conv = got.status[:, 0] == 0
        wrong += int((out & conv & (rel > 1e-3)).sum())
        total += int(out.sum())
        unconverged += int((out & ~conv).sum())
    assert wrong <= 2, f"{wrong} of {total} converged answers off by more than 1e-3"
    assert unconverged <= 0.01 * total, f"{unconverged} of {total} did not converge"


def test_gamma_kernels_match_reference(device, rng):
    """Γ and ∇Γ on the device (the general code, the ellipsoid fast paths of ``gamma`` and of
    the unrolled field kernel) against the float64 reference, random obstacles of every shape."""
    import warp as wp

    from afm.field import obstacle_array
    from afm.kernels import field as kf
    from afm.kernels import geometry as kg
    from afm.kernels import options as ko

    @wp.kernel(**ko.own_module())  # as the field's
    def gammas(points: wp.array(dtype=wp.vec3), rows: wp.array(dtype=kg.obstacle_row),
               g_out: wp.array2d(dtype=wp.vec3), n_out: wp.array2d(dtype=wp.vec3), ne_out: wp.array2d(dtype=wp.vec3)):
        i, k = wp.tid()
        o = kg.load_obstacle(rows, k)
        g, n = kg.gamma_grad(o, points[i])
        ge, ne = kf.ellipsoid_gamma_grad(o, points[i])
        g_out[i, k] = wp.vec3(kg.gamma(o, points[i]), g, ge)
        n_out[i, k] = n
        ne_out[i, k] = ne

    from afm import generate

    sc = generate.random_scene(rng, 40, box=((0, 0, 0), (20, 20, 6)), size=(1.0, 4.0))
    # shapes random scenes do not make: tapered ellipsoids (exponents 1, not the fast path),
    # non-integer and mixed exponents
    extra = [Obstacle.superquadric(rng.uniform(0, 20, 3), rng.uniform(1, 4, 3), ex, taper)
             for ex, taper in (((1, 1, 1), 0.5), ((1, 1, 1), -0.5), ((0.7, 1.3, 2.5), 0.0), ((2, 1, 0.6), 0.3))]
    rows = np.vstack([sc.obstacle_rows] + [o.row() for o in extra])
    pts = rng.uniform((-5, -5, -3), (25, 25, 9), size=(300, 3))
    n, k = len(pts), len(rows)
    g_out = wp.empty((n, k), dtype=wp.vec3, device=device)
    n_out = wp.empty((n, k), dtype=wp.vec3, device=device)
    ne_out = wp.empty((n, k), dtype=wp.vec3, device=device)
    wp.launch(gammas, dim=(n, k), inputs=[wp.array(pts.astype(np.float32), dtype=wp.vec3, device=device),
                                         obstacle_array(rows, device)], outputs=[g_out, n_out, ne_out], device=device)
    got, grad, grad_e = g_out.numpy(), n_out.numpy(), ne_out.numpy()
    ellipsoid = np.all(rows[:, 6:9] == 1.0, axis=1) & (rows[:, 9] == 0.0)
    assert 0 < ellipsoid.sum() < k
    checked = 0
    for j, row in enumerate(rows):
        want = ref.gamma(pts, row)
        wgrad = ref.grad_gamma(pts, row)
        ok = (want < 1e6) & (want > 1e-3)  # float32 range of the high-exponent shapes
        scale = np.linalg.norm(wgrad, axis=1)[ok][:, None]
        for col, label in ((0, "gamma"), (1, "gamma_grad")):
            err = np.abs(got[ok, j, col] - want[ok]) / want[ok]
            assert err.max() <= 1e-4, (label, j, err.max())
        assert (np.linalg.norm(grad[ok, j] - wgrad[ok], axis=1)[:, None] / scale).max() <= 1e-4, j
        if ellipsoid[j]:
            assert (np.abs(got[ok, j, 2] - want[ok]) / want[ok]).max() <= 1e-5, j
            assert (np.linalg.norm(grad_e[ok, j] - wgrad[ok], axis=1)[:, None] / scale).max() <= 1e-5, j
        checked += int(ok.sum())
    assert checked >= 0.5 * n * k


def test_no_stop_on_an_ellipsoid_pole(device, rng):
    """Above the pole of an ellipsoid whose curvature radius there (a²/c) is below the
    distance, the pole is a stationary point but no minimum: the solve leaves it."""
    wrong, total = 0, 0
    for _ in range(10):
        c = rng.uniform(2.0, 5.0)
        a, b = rng.uniform(0.5, 0.8) * c, rng.uniform(1.05, 1.5) * c
        row = np.array([[0.0, 0.0, 0.0, a, b, c, 1.0, 1.0, 1.0, 0.0]])
        n = 200
        z = np.sign(rng.uniform(-1, 1, n)) * (c + rng.uniform(1.5, 4.0, n) * a * a / c)
        pts = np.c_[rng.normal(size=n) * 0.02 * a, rng.normal(size=n) * 0.3 * b, z]
        got = afm.closest_points(pts, row, device=device).dist[:, 0]
        want = ref.closest_points(pts, row[0])["dist"]
        wrong += int(np.sum(got > want + 1e-4 * (1 + want)))
        total += n
    assert wrong <= 1, (wrong, total)  # 9 of 4,000 stopped on the pole before the probes
