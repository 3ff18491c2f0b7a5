"""Tests of afm/reference.py, the float64 NumPy reference of docs/method.md."""

import importlib.util
import os

import numpy as np
import pytest

# Load the reference from its file, so that these tests do not depend on the state of the
# Warp kernels (importing the ``afm`` package also maps ``kernels/``).
_PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir, "afm", "reference.py")
_spec = importlib.util.spec_from_file_location("afm_reference_under_test", _PATH)
ref = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ref)


def ob(x0=0.0, y0=0.0, z0=0.0, a=1.0, b=1.0, c=1.0, d=1.0, e=1.0, f=1.0, k=0.0):
    return np.array([x0, y0, z0, a, b, c, d, e, f, k], dtype=np.float64)


SHAPES = {
    "ellipsoid": ob(1.0, -2.0, 0.5, 4, 3, 6),
    "cone03": ob(0, 0, 0, 4, 3, 6, f=0.3),
    "cone04": ob(2, 1, 0, 3, 3, 5, f=0.4),
    "cylinder": ob(0, 0, 0, 3, 3, 5, f=10),
    "tcone_narrow": ob(0, 0, 0, 3, 3, 5, f=10, k=-0.5),   # R1 = 3, R2 = 1.5
    "tcone_wide": ob(-1, 2, 0, 2, 2, 4, f=10, k=0.75),    # R1 = 2, R2 = 3.5
    "superquadric": ob(0, 0, 0, 3, 2, 4, d=2.0, e=0.7, f=1.5, k=0.2),
}

# a scene of well separated obstacles (sphere, cone, cylinder, truncated cone, ellipsoid)
SCENE = np.array([
    ob(0, 0, 0, 2, 2, 2),
    ob(10, 0, 0, 4, 3, 6, f=0.3),
    ob(0, 12, 0, 2, 2, 5, f=10),
    ob(12, 12, 0, 3, 3, 4, f=10, k=-0.5),
    ob(-10, 5, 2, 3, 2, 4),
])
GOAL = np.array([30.0, 30.0, 3.0])


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def random_surface(o, n, rng):
    """Random surface points of both charts."""
    u = rng.uniform(0, 2 * np.pi, n)
    h = n // 2
    qp = ref.surface_point(o, u[:h], rng.uniform(-np.pi / 2, np.pi / 2, h), "P")
    qs = ref.surface_point(o, u[h:], rng.uniform(-1, 1, n - h), "S")
    return np.concatenate([qp, qs])


def sin_angle(a, b):
    """Sine of the angle between a and b (0 where either is 0)."""
    na = np.linalg.norm(a, axis=-1)
    nb = np.linalg.norm(b, axis=-1)
    den = np.where((na > 0) & (nb > 0), na * nb, np.inf)
    return np.linalg.norm(np.cross(a, b), axis=-1) / den


# ----------------------------------------------------------------------------- §1


@pytest.mark.parametrize("name", list(SHAPES))
def test_charts_on_surface_and_derivatives(name):
    o = SHAPES[name]
    rng = np.random.default_rng(10)
    for ch, lo, hi in (("P", -1.45, 1.45), ("S", -0.9, 0.9)):
        u = rng.uniform(0, 2 * np.pi, 300)
        t = rng.uniform(lo, hi, 300)
        t = t[np.abs(t) > 0.05]  # away from the crease / rim and chart P's wall squeeze
        u = u[: t.size]
        q = ref.surface_point(o, u, t, ch)
        assert q.shape == (t.size, 3)
        np.testing.assert_allclose(ref.gamma(q, o), 1.0, atol=1e-12)
        h = 1e-6
        fd_u = (ref.surface_point(o, u + h, t, ch) - ref.surface_point(o, u - h, t, ch)) / (2 * h)
        fd_t = (ref.surface_point(o, u, t + h, ch) - ref.surface_point(o, u, t - h, ch)) / (2 * h)
        fu = ref.surface_tangent_u(o, u, t, ch)
        ft = ref.surface_tangent_t(o, u, t, ch)
        scale = np.abs(fd_u).max(axis=1, keepdims=True) + 1.0
        assert np.all(np.abs(fu - fd_u) <= 1e-5 * scale)
        assert np.all(np.abs(fu[:, 2]) == 0.0)  # horizontal
        scale_t = np.abs(fd_t).max(axis=1, keepdims=True) + 1.0
        assert np.all(np.abs(ft - fd_t) <= 1e-4 * scale_t)
        # the tangents are orthogonal to ∇Γ
        g = ref.grad_gamma(q, o)
        assert np.all(np.abs(np.sum(unit(g) * fu, 1)) <= 1e-8 * (np.linalg.norm(fu, axis=1) + 1))


def test_charts_agree_and_poles():
    o = SHAPES["cylinder"]
    u = np.linspace(0, 2 * np.pi, 7)
    w = np.full(7, 0.95)
    qs = ref.surface_point(o, u, w, "S")
    v = np.arcsin(w ** o[8])  # chart P: ζ = sin(v)^(1/f)
    qp = ref.surface_point(o, u, v, "P")
    np.testing.assert_allclose(qs, qp, atol=1e-12)
    np.testing.assert_allclose(ref.surface_tangent_u(o, u, w, "S"),
                               ref.surface_tangent_u(o, u, v, "P"), atol=1e-12)
    # the tangent f_u vanishes at the poles
    assert np.all(np.abs(ref.surface_tangent_u(o, u, np.full(7, np.pi / 2), "P")) <= 1e-15)
    with pytest.raises(ValueError):
        ref.surface_point(o, u, w, "Q")


@pytest.mark.parametrize("name", list(SHAPES))
def test_grad_gamma_finite_differences(name):
    o = SHAPES[name]
    rng = np.random.default_rng(11)
    p = o[:3] + rng.normal(size=(400, 3)) * o[3:6] * 1.5
    # keep away from the kinks ζ = 0 (taper, cone rim) and the planes X = 0, Y = 0
    rel = (p - o[:3]) / o[3:6]
    p = p[np.all(np.abs(rel) > 0.05, axis=1)]
    g = ref.grad_gamma(p, o)
    h = 1e-6
    fd = np.stack([(ref.gamma(p + h * e, o) - ref.gamma(p - h * e, o)) / (2 * h)
                   for e in np.eye(3)], axis=1)
    # central differences lose ~1e-16·Γ/h to round-off: compare against each row's size
    err = np.linalg.norm(g - fd, axis=1)
    assert np.all(err <= 1e-5 * np.linalg.norm(g, axis=1) + 1e-16 * np.abs(ref.gamma(p, o)) / h + 1e-7)


def test_grad_gamma_conventions_small_exponents():
    o = SHAPES["cone03"]  # 2f = 0.6 < 1
    # exactly ζ = 0: the ζ derivative is 0
    g0 = ref.grad_gamma([[1.0, 0.5, 0.0]], o)
    assert g0[0, 2] == 0.0
    # tiny ζ: |ζ| floored at 1e-6 in |ζ|^(2f-1), finite
    z = 1e-12 * o[5]
    g1 = ref.grad_gamma([[1.0, 0.5, z]], o)
    np.testing.assert_allclose(g1[0, 2], 0.6 * (1e-6) ** (-0.4) / o[5], rtol=1e-12)
    gm = ref.grad_gamma([[1.0, 0.5, -z]], o)
    assert gm[0, 2] == -g1[0, 2]
    # the taper is in Γ: a truncated cone's radius at ζ = ±1 is a (1 + k)
    t = SHAPES["tcone_narrow"]
    np.testing.assert_allclose(ref.gamma([[1.5, 0, 0.0], [0.75, 0, 5.0], [0.75, 0, -5.0]], t),
                               [0.25, 1.25, 1.25], rtol=1e-12)
    # beyond the caps the scale stays 1 + k (docs/method.md §1): s = 0.5 at ζ = 3, no taper
    # term in ∇Γ there
    np.testing.assert_allclose(ref.gamma([[0.75, 0, 15.0]], t), [0.25 + 3.0 ** 20], rtol=1e-12)
    g3 = ref.grad_gamma([[0.75, 0, 15.0]], t)
    np.testing.assert_allclose(g3[0], [2 * 0.5 / 1.5, 0, 20 * 3.0 ** 19 / 5.0], rtol=1e-12)


# ----------------------------------------------------------------------------- §2


def test_closest_points_sphere_analytic():
    c = np.array([3.0, -2.0, 5.0])
    R = 2.5
    o = ob(*c, R, R, R)
    rng = np.random.default_rng(0)
    n = 600
    d = unit(rng.normal(size=(n, 3)))
    rad = np.concatenate([rng.uniform(0.05, R, 150),          # inside
                          R + rng.uniform(-0.2, 0.2, 250),    # near
                          R + rng.uniform(-1e-5, 1e-5, 50),   # very near
                          rng.uniform(100, 1e4, 150)])        # far
    p = c + d * rad[:, None]
    cp = ref.closest_points(p, o)
    exact = np.abs(rad - R)
    assert np.all(np.abs(cp["dist"] - exact) <= 1e-9 * np.maximum(exact, R * 1e-3))
    np.testing.assert_allclose(cp["q"], c + R * d, atol=1e-9 * R)
    np.testing.assert_allclose(cp["normal"], d, atol=1e-9)
    np.testing.assert_array_equal(cp["inside"], rad < R)
    np.testing.assert_allclose(cp["signed"], np.where(rad < R, -exact, exact),
                               atol=1e-9 * R)
    np.testing.assert_allclose(ref.gamma(cp["q"], o), 1.0, atol=1e-12)
    # f_u is horizontal and tangent, and it is the chart's ∂Q/∂u at the reported (u, t)
    assert np.all(cp["fu"][:, 2] == 0.0)
    assert np.all(np.abs(np.sum(cp["fu"] * d, 1)) <= 1e-9 * R)
    for ch in ("P", "S"):
        m = cp["chart"] == ch
        np.testing.assert_allclose(ref.surface_tangent_u(o, cp["u"][m], cp["t"][m], ch),
                                   cp["fu"][m], atol=1e-12)
    # at the centre every surface point is closest; on the surface the normal is ∇Γ's
    cc = ref.closest_points([c, c + [0, 0, R], c + R * d[0]], o)
    np.testing.assert_allclose(cc["dist"], [R, 0, 0], atol=1e-9)
    np.testing.assert_allclose(cc["normal"][1:], [[0, 0, 1], d[0]], atol=1e-9)


def _dense_surface(o, rng, n=300):
    out = []
    for ch, lo, hi in (("P", -np.pi / 2, np.pi / 2), ("S", -1.0, 1.0)):
        out.append(ref.surface_point(o, rng.uniform(0, 2 * np.pi, n * n),
                                     rng.uniform(lo, hi, n * n), ch))
        U, T = np.meshgrid(np.linspace(0, 2 * np.pi, n, endpoint=False) + 1e-3,
                           np.linspace(lo, hi, n))
        out.append(ref.surface_point(o, U.ravel(), T.ravel(), ch))
    u = np.linspace(0, 2 * np.pi, 20000, endpoint=False)
    out.append(ref.surface_point(o, u, np.zeros_like(u), "S"))   # crease / rim
    return np.concatenate(out)


@pytest.mark.parametrize("name", list(SHAPES))
def test_closest_points_general_shapes(name):
    o = SHAPES[name]
    c, L = o[:3], o[3:6].max()
    rng = np.random.default_rng(1)
    n = 60
    q0 = random_surface(o, n, rng)
    g0 = unit(ref.grad_gamma(q0, o))
    near = q0 + g0 * rng.uniform(-0.3, 0.3, n)[:, None] * L
    far = c + unit(rng.normal(size=(n // 2, 3))) * rng.uniform(100, 1e4, n // 2)[:, None]
    inside = c + (q0 - c) * rng.uniform(0, 1, n)[:, None]
    axis = c + np.outer(np.linspace(-3, 3, 25) * o[5], [0, 0, 1.0])
    centre = c + rng.normal(size=(5, 3)) * 1e-3
    p = np.concatenate([near, far, inside, axis, centre, c[None], q0[:5]])
    cp = ref.closest_points(p, o)
    q, dist = cp["q"], cp["dist"]

    # Q* is on the surface, D* is its distance, the flags and signs agree
    np.testing.assert_allclose(ref.gamma(q, o), 1.0, atol=1e-9)
    np.testing.assert_allclose(dist, np.linalg.norm(p - q, axis=1), rtol=1e-14, atol=1e-14)
    np.testing.assert_array_equal(cp["inside"], ref.gamma(p, o) < 1)
    np.testing.assert_array_equal(cp["signed"], np.where(cp["inside"], -dist, dist))
    np.testing.assert_allclose(np.linalg.norm(cp["normal"], axis=1), 1.0, atol=1e-12)

    # no densely sampled surface point is closer
    S = _dense_surface(o, rng) - c
    pc = p - c
    ss = np.sum(S * S, axis=1)
    dmin = np.empty(len(p))
    for i in range(0, len(p), 32):
        j = np.argmin(ss[None, :] - 2.0 * pc[i:i + 32] @ S.T, axis=1)  # nearest sample
        dmin[i:i + 32] = np.linalg.norm(pc[i:i + 32] - S[j], axis=1)
    assert np.all(dist <= dmin + 1e-9 * np.maximum(dist, L))

    if name == "superquadric":
        # d, e != 1: the charts are singular at cos u = 0 / sin u = 0 and at the poles
        # (x ∝ spow(r cos u, 1/d)); D* is right (above) but R − Q* ∥ ∇Γ only roughly there
        return
    # optimality: R − Q* ∥ ∇Γ(Q*), away from creases/rims (ζ = 0 with k ≠ 0 or f < 1/2)
    # and from points too close to resolve
    zq = (q[:, 2] - c[2]) / o[5]
    smooth = (np.abs(zq) > 1e-3) | ((o[9] == 0) & (2 * o[8] >= 1))
    ok = smooth & (dist > 1e-6 * L)
    gq = ref.grad_gamma(q, o)
    tol = 1e-8
    assert np.all(sin_angle(p - q, gq)[ok] <= tol)
    # n is outward: along ∇Γ(Q*) (the same direction up to the tolerance above)
    assert np.all(np.sum(cp["normal"] * unit(gq), 1)[ok] >= 1 - tol)
    # f_u is tangent at Q*: ⟂ to n
    fu = cp["fu"]
    fn = np.linalg.norm(fu, axis=1)
    assert np.all(np.abs(np.sum(fu * cp["normal"], 1))[ok] <= tol * np.maximum(fn[ok], 1e-300))
    assert np.all(fu[:, 2] == 0.0)


def test_closest_points_cone_and_cylinder_axes():
    # points on the symmetry axis: above the tip/cap the closest point is the pole
    for o in (SHAPES["cone03"], SHAPES["cylinder"], SHAPES["tcone_narrow"]):
        c = o[:3]
        zs = np.array([1.5, 3.0, 50.0, 1e4]) * o[5]
        p = c + np.outer(np.concatenate([zs, -zs]), [0, 0, 1.0])
        cp = ref.closest_points(p, o)
        pole = np.concatenate([np.full(4, 1.0), np.full(4, -1.0)]) * o[5]
        np.testing.assert_allclose(cp["dist"], np.abs(np.concatenate([zs, -zs]) - pole),
                                   rtol=1e-10)
        np.testing.assert_allclose(cp["normal"], np.outer(np.sign(pole), [0, 0, 1.0]),
                                   atol=1e-8)
        assert np.all(np.linalg.norm(cp["fu"], axis=1) <= 1e-6)
    # inside a cylinder on its axis, at the centre: the wall is closest (radius 3 < 5)
    cp = ref.closest_points([[0, 0, 0.0], [0, 0, 1.0]], SHAPES["cylinder"])
    np.testing.assert_allclose(cp["dist"], 3.0, rtol=1e-10)
    assert np.all(cp["inside"])


# ----------------------------------------------------------------------------- §3


def test_target_velocity():
    p = np.array([[0, 0, 0.0], [30, 30, 3.0], [30, 30, 3.0 + 5e-7], [1e4, 0, 0]])
    v = ref.target_velocity(p, GOAL, 2.0)
    np.testing.assert_allclose(np.linalg.norm(v[[0, 3]], axis=1), 2.0)
    np.testing.assert_allclose(v[0], 2.0 * unit(GOAL))
    assert np.all(v[1:3] == 0.0)


# ----------------------------------------------------------------------------- §6


def test_weights():
    rng = np.random.default_rng(3)
    eta = rng.uniform(0.01, 10, size=(50, 4))
    w = ref.weights(eta)
    np.testing.assert_allclose(w.sum(1), 1.0, rtol=1e-14)
    assert np.all(w > 0)
    # the explicit product formula
    k = 2
    om = [np.prod([eta[:, i] / (eta[:, i] + eta[:, j]) for i in range(4) if i != j], axis=0)
          for j in range(4)]
    om = np.array(om).T
    np.testing.assert_allclose(w, om / om.sum(1, keepdims=True), rtol=1e-13)
    # the least η has the largest weight
    np.testing.assert_array_equal(np.argmax(w, 1), np.argmin(eta, 1))
    # η_k = 0: ω̃_k = 1
    e0 = eta.copy()
    e0[:, k] = 0.0
    np.testing.assert_array_equal(ref.weights(e0), np.eye(4)[np.full(50, k)])
    # some η < 0: the least takes the whole weight
    e1 = eta.copy()
    e1[:, 1] = -0.5
    e1[:, 3] = -0.25
    np.testing.assert_array_equal(ref.weights(e1), np.eye(4)[np.full(50, 1)])
    # K = 1, K = 0
    np.testing.assert_array_equal(ref.weights(np.array([[3.0], [-1.0], [0.0]])), 1.0)
    assert ref.weights(np.zeros((5, 0))).shape == (5, 0)
    # every ω underflows (K = 1200 equal η: ω = 2^-1199): the least η (first) takes all
    wu = ref.weights(np.full((2, 1200), 1.0))
    assert np.all(np.isfinite(wu))
    np.testing.assert_allclose(wu.sum(1), 1.0)
    # large K that does not underflow: still sums to 1
    wl = ref.weights(rng.uniform(0.5, 50, size=(3, 300)))
    np.testing.assert_allclose(wl.sum(1), 1.0, rtol=1e-12)


# ----------------------------------------------------------------------------- §4-§6 field


def test_api_errors_and_no_obstacles():
    p = np.array([[0, 0, 0.0], [5, 5, 5.0]])
    with pytest.raises(ValueError, match="afm.*ifds"):
        ref.velocity(p, SCENE, GOAL, formulation="potential")
    with pytest.raises(ValueError, match="afm.*ifds"):
        ref.obstacle_terms(p, SCENE, GOAL, formulation="AFM", speed=1.0, d0=0.5, rho0=1.0,
                           sigma0=1.0, lambda0=0.1, theta=0.0)
    for form in ref.FORMULATIONS:
        np.testing.assert_array_equal(ref.velocity(p, np.zeros((0, 10)), GOAL, formulation=form,
                                                   speed=3.0),
                                      ref.target_velocity(p, GOAL, 3.0))
    eta, mv = ref.obstacle_terms(p, SCENE, GOAL, formulation="ifds", speed=1.0, d0=0.5,
                                 rho0=1.0, sigma0=1.0, lambda0=0.1, theta=0.0)
    assert eta.shape == (2, 5) and mv.shape == (2, 5, 3)
    with pytest.raises(ValueError):
        ref.velocity(p, np.ones((2, 9)), GOAL)


def _safety_points(o, d0, n, rng, others=()):
    """Points at distance exactly D0 outside obstacle o (q + D0 n), outside the other shells."""
    q = random_surface(o, n, rng)
    x = q + d0 * unit(ref.grad_gamma(q, o))
    cp = ref.closest_points(x, o)
    keep = np.abs(cp["signed"] - d0) <= 1e-10  # q is the closest point (non-convex places)
    for other in others:
        keep &= ref.closest_points(x, other)["signed"] > d0 + 1e-3
    return x[keep], cp["normal"][keep]


@pytest.mark.parametrize("d0,lambda0", [(0.5, 0.1), (1.5, 0.0)])
def test_afm_no_penetration_on_safety_surface(d0, lambda0):
    rng = np.random.default_rng(4)
    speed = 2.0
    for j, o in enumerate(SCENE):
        others = [SCENE[i] for i in range(len(SCENE)) if i != j]
        x, n = _safety_points(o, d0, 24, rng, others)
        assert len(x) >= 8
        for obstacles in (o[None], SCENE):
            v = ref.velocity(x, obstacles, GOAL, formulation="afm", speed=speed, d0=d0,
                             lambda0=lambda0)
            assert np.all(np.isfinite(v))
            assert np.all(np.abs(np.sum(n * v, 1)) <= 1e-7 * speed)
            # and not trivially: the field is not zero there
            assert np.median(np.linalg.norm(v, axis=1)) > 0.1 * speed


def test_ifds_no_penetration_on_surface():
    rng = np.random.default_rng(5)
    speed = 1.5
    for j, o in enumerate(SCENE):
        q = random_surface(o, 60, rng)
        zq = (q[:, 2] - o[2]) / o[5]
        q = q[np.abs(zq) > 1e-3]  # ∇Γ is singular on the rim of a cone / crease of a taper
        others = [SCENE[i] for i in range(len(SCENE)) if i != j]
        for other in others:
            q = q[ref.gamma(q, other) > 1.01]
        g = unit(ref.grad_gamma(q, o))
        for obstacles in (o[None], SCENE):
            for theta in (0.0, 0.7, np.pi / 2):
                v = ref.velocity(q, obstacles, GOAL, formulation="ifds", speed=speed,
                                 theta=theta)
                assert np.all(np.isfinite(v))
                assert np.all(np.abs(np.sum(g * v, 1)) <= 1e-9 * speed)


def _outside_points(rng, n=400):
    lo = SCENE[:, :3].min(0) - 8
    hi = SCENE[:, :3].max(0) + 8
    return rng.uniform(lo, hi, size=(n, 3))


@pytest.mark.parametrize("d0,lambda0", [(1.0, 0.1), (2.0, 0.0)])
def test_afm_progress_outside_shells(d0, lambda0):
    rng = np.random.default_rng(6)
    p = _outside_points(rng, 240)
    speed = 1.0
    eta, mv = ref.obstacle_terms(p, SCENE, GOAL, formulation="afm", speed=speed, d0=d0,
                                 rho0=1.0, sigma0=1.0, lambda0=lambda0, theta=0.0)
    out = np.all(eta > 0, axis=1)
    assert out.sum() > 80
    vt = ref.target_velocity(p, GOAL, speed)
    # per obstacle: v_Tᵀ P_k v_T >= 0 where D*^ρ >= 1
    assert np.all(np.einsum("ni,nki->nk", vt, mv)[out] >= -1e-12)
    # combined (velocity() = Σ ω̃_k P_k v_T, checked on a few points)
    v = np.einsum("nk,nki->ni", ref.weights(eta), mv)
    assert np.all(np.sum(vt * v, 1)[out] >= -1e-12)
    few = np.flatnonzero(out)[:20]
    np.testing.assert_allclose(ref.velocity(p[few], SCENE, GOAL, formulation="afm",
                                            speed=speed, d0=d0, lambda0=lambda0),
                               v[few], rtol=1e-12, atol=1e-14)


def test_afm_progress_small_safety_radius_bound():
    # D0 = 0.5 m < 1 m: v_T·v_d >= −max(1/Dρ − 1) C² ≈ −0.0094 C² (docs/method.md §4)
    rng = np.random.default_rng(7)
    o = SCENE[0]
    q = random_surface(o, 300, rng)
    p = q + unit(ref.grad_gamma(q, o)) * rng.uniform(0.5, 1.0, 300)[:, None]
    v = ref.velocity(p, o[None], GOAL, formulation="afm", speed=1.0, d0=0.5)
    vt = ref.target_velocity(p, GOAL, 1.0)
    assert np.all(np.sum(vt * v, 1) >= -0.0095)


def test_ifds_absent_where_gamma_is_huge():
    # §5 (6): Γ > 1e30, or Γ or |∇Γ|² overflowing float32, the obstacle is absent
    cyl = SCENE[2]                       # c = 5, 2f = 20
    p = np.array([[0, 12, 5 * 40.0],     # Γ = 40^20 ≈ 1.1e32 > 1e30
                  [0, 12, 5 * 12.0],     # Γ ≈ 3.8e21, |∇Γ|² ≈ 4e40 > float32 max
                  [0, 12, 5 * 3.0]])     # Γ ≈ 3.5e9: present
    eta, mv = ref.obstacle_terms(p, cyl[None], GOAL, formulation="ifds", speed=1.0, d0=0.5,
                                 rho0=1.0, sigma0=1.0, lambda0=0.1, theta=0.0)
    vt = ref.target_velocity(p, GOAL, 1.0)
    np.testing.assert_array_equal(eta[:2, 0], 1e30)
    np.testing.assert_array_equal(mv[:2, 0], vt[:2])
    np.testing.assert_allclose(eta[2, 0], 3.0 ** 20 - 1, rtol=1e-12)
    assert np.abs(mv[2, 0] - vt[2]).max() > 1e-6


def test_far_field_is_target_flow():
    rng = np.random.default_rng(8)
    p = unit(rng.normal(size=(100, 3))) * 1e4
    vt = ref.target_velocity(p, GOAL, 1.0)
    v = ref.velocity(p, SCENE, GOAL, formulation="afm", d0=0.5)
    assert np.abs(v - vt).max() <= 1e-3
    # IFDS: Γ^(1/ρ) grows slowly (|ζ|^(0.6) for cones along z): use the other obstacles
    smooth = SCENE[[0, 2, 3, 4]]
    v = ref.velocity(p, smooth, GOAL, formulation="ifds")
    assert np.abs(v - vt).max() <= 1e-2


def test_finite_at_singular_places():
    sphere, cone, cyl, tcone = SCENE[0], SCENE[1], SCENE[2], SCENE[3]
    pts = [GOAL]
    for o in SCENE:
        c = o[:3]
        pts += [c, c + [0, 0, o[5]], c - [0, 0, o[5]], c + [0, 0, 3 * o[5]],
                c + [0, 0, 0.5 * o[5]], c + [o[3], 0, 0], c + [0, o[4], 0]]
    pts += [sphere[:3] + [0, 0, 3.0], sphere[:3] + [0, 0, 2.5 + 1e-9]]   # above the pole
    u = np.linspace(0, 2 * np.pi, 9)
    for o in (cone, cyl, tcone):
        pts += list(ref.surface_point(o, u, np.zeros(9), "S"))        # rim / crease
        pts += list(ref.surface_point(o, u, np.full(9, 0.999), "S"))  # near the poles
    pts = np.array(pts, dtype=np.float64)
    near_centre = SCENE[:, :3] + 1e-3
    for obstacles in ([SCENE[i]] for i in range(len(SCENE))):
        for form in ref.FORMULATIONS:
            v = ref.velocity(pts, np.array(obstacles), GOAL, formulation=form)
            assert np.all(np.isfinite(v)), form
    for form in ref.FORMULATIONS:
        v = ref.velocity(pts, SCENE, GOAL, formulation=form, lambda0=0.0)
        assert np.all(np.isfinite(v)), form
        # at the goal the flow stops
        np.testing.assert_array_equal(v[0], 0.0)
    # afm is finite near the centres as well
    assert np.all(np.isfinite(ref.velocity(near_centre, SCENE, GOAL, formulation="afm")))
    # a goal inside the field of the obstacles, right at an obstacle's surface: finite
    g2 = sphere[:3] + [0, 0, 2.0]
    for form in ref.FORMULATIONS:
        assert np.all(np.isfinite(ref.velocity(pts, SCENE, g2, formulation=form)))
