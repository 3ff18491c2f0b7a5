"""The disturbed-velocity field v_d on the device, formulations "afm" and "ifds".

The specification is docs/method.md §3–6; the float64 reference is afm/reference.py.
Per point, each obstacle (superquadrics, then meshes: docs/meshes.md) contributes
(η_k, P_k v_T) into a per-point scratch row, then the IFDS weights combine them.
Velocities in m/s, lengths in m.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})  # no adjoints: forward-only kernels compile faster

from .geometry import (
    STATUS_CONVERGED,
    TANGENT_EPS,
    Closest,
    Superquadric,
    closest_point,
    closest_point_warm,
    gamma_grad,
    load_obstacle,
)
from .mesh import MESH_COL_LENGTH, MESH_COL_SIGN, MESH_FAR, MeshClosest, mesh_closest, mesh_gamma, mesh_tangent

FORMULATION_AFM = wp.constant(0)  # the paper's improved algorithm (eqs. 11-15)
FORMULATION_IFDS = wp.constant(1)  # the original IFDS

GOAL_EPS = 1.0e-6  # m: within this of the goal the target flow stops
GAMMA_FLOOR = 1.0e-30  # Γ floor before Γ^(1/ρ)
LOG_POWER_CAP = 60.0  # |ln Γ / ρ| cap: Γ^(1/ρ) stays in [e^-60, e^60]
FAR_GAMMA = 1.0e30  # Γ above this (or not finite in float32): the obstacle is too far to matter
GOAL_TERM_EPS = 1.0e-12  # m²: d_c d_g below this switches an IFDS obstacle off


@wp.struct
class FieldParams:
    """Flow parameters shared by every point (units as in afm.scene)."""

    goal: wp.vec3  # ξ_d (m)
    speed: float  # C (m/s)
    d0: float  # safety radius D0 (m)
    rho0: float  # repulsive parameter
    sigma0: float  # tangential parameter
    lambda0: float  # saturation threshold of λ (dimensionless)
    theta: float  # IFDS tangent angle (rad)
    cos_theta: float  # cos θ and sin θ, set with theta by the host
    sin_theta: float
    formulation: int  # FORMULATION_AFM or FORMULATION_IFDS


@wp.func
def target_velocity(p: wp.vec3, prm: FieldParams) -> wp.vec3:
    """v_T = C (ξ_d - p)/|ξ_d - p|, 0 at the goal (m/s)."""
    d = prm.goal - p
    l = wp.length(d)
    if l <= GOAL_EPS:
        return wp.vec3(0.0, 0.0, 0.0)
    return d * (prm.speed / l)


@wp.func
def saturation(s: float, lambda0: float) -> float:
    """λ of eq. 14 for s = (v̂_T·f̂)(n·v̂_T)."""
    if lambda0 <= 0.0:
        if s > 0.0:
            return 1.0
        if s < 0.0:
            return -1.0
        return 0.0
    return wp.clamp(s / lambda0, -1.0, 1.0)


@wp.func
def afm_modulate(eta: float, dist: float, n: wp.vec3, fh: wp.vec3, vt: wp.vec3, prm: FieldParams) -> wp.vec4:
    """(P v_T, η) of eq. 11 from η = δ - D0, D*, the unit normal n and the unit tangent f̂."""
    d_rho = float(1.0)
    d_sig = float(1.0)
    if eta > 0.0:
        e = wp.exp(-1.0 / eta)
        ld = wp.log(dist)
        d_rho = wp.exp(prm.rho0 * e * ld)
        d_sig = wp.exp(prm.sigma0 * e * ld)
    nv = wp.dot(n, vt)
    s = float(0.0)
    if prm.speed > 0.0:
        s = wp.dot(vt, fh) * nv / (prm.speed * prm.speed)
    lam = saturation(s, prm.lambda0)
    v = vt - n * (nv / d_rho) + fh * (lam * nv / d_sig)
    return wp.vec4(v[0], v[1], v[2], eta)


@wp.func
def afm_term(o: Superquadric, c: Closest, vt: wp.vec3, prm: FieldParams) -> wp.vec4:
    """(P v_T, η) of one obstacle for formulation "afm", from its closest point."""
    fl = wp.length(c.fu)
    fh = wp.vec3(0.0, 0.0, 0.0)
    if fl > TANGENT_EPS * o.size:
        fh = c.fu / fl
    return afm_modulate(c.sdist - prm.d0, c.dist, c.normal, fh, vt, prm)


@wp.func
def ifds_modulate(g: float, n: wp.vec3, prod: float, vt: wp.vec3, prm: FieldParams) -> wp.vec4:
    """(M v_T, η) of the IFDS matrix from Γ, n = ∇Γ and d_c d_g (docs/method.md §5)."""
    nn = wp.dot(n, n)
    if not (wp.isfinite(g) and wp.isfinite(nn)) or g > FAR_GAMMA:
        # Γ (or |∇Γ|²) beyond float32 far from a high-exponent obstacle: M = I there
        return wp.vec4(vt[0], vt[1], vt[2], FAR_GAMMA)
    eta = g - 1.0
    if nn <= 0.0:
        return wp.vec4(vt[0], vt[1], vt[2], eta)
    e = wp.exp(1.0 - 1.0 / prod)
    lg = wp.log(wp.max(g, GAMMA_FLOOR))
    g_rho = wp.exp(wp.clamp(lg / (prm.rho0 * e), -LOG_POWER_CAP, LOG_POWER_CAP))
    g_sig = g_rho
    if prm.sigma0 != prm.rho0:
        g_sig = wp.exp(wp.clamp(lg / (prm.sigma0 * e), -LOG_POWER_CAP, LOG_POWER_CAP))
    nl = wp.sqrt(nn)
    nv = wp.dot(n, vt)
    v = vt - n * (nv / (g_rho * nn))
    # t1 = (n_y, -n_x, 0) and t2 = (n_x n_z, n_y n_z, -(n_x² + n_y²)) are orthogonal with
    # |t1| = h = |n_xy| and |t2| = h |n|, so t = cos θ t1/|t1| + sin θ t2/|t2| has |t| = 1
    h2 = n[0] * n[0] + n[1] * n[1]
    if h2 > 0.0:
        h = wp.sqrt(h2)
        t = wp.vec3(n[1], -n[0], 0.0) * (prm.cos_theta / h)
        if prm.sin_theta != 0.0:
            t = t + wp.vec3(n[0] * n[2], n[1] * n[2], -h2) * (prm.sin_theta / (h * nl))
        v = v + t * (nv / (g_sig * nl))
    return wp.vec4(v[0], v[1], v[2], eta)


@wp.func
def ifds_term(o: Superquadric, p: wp.vec3, vt: wp.vec3, prm: FieldParams) -> wp.vec4:
    """(M v_T, η) of one obstacle for formulation "ifds" (original IFDS)."""
    g, n = gamma_grad(o, p)
    prod = wp.length(p - o.center) * wp.length(p - prm.goal)
    if prod * prod <= GOAL_TERM_EPS:
        return wp.vec4(vt[0], vt[1], vt[2], g - 1.0)
    return ifds_modulate(g, n, prod, vt, prm)


@wp.func
def mesh_term(c: MeshClosest, length: float, p: wp.vec3, vt: wp.vec3, prm: FieldParams) -> wp.vec4:
    """(P v_T, η) of one mesh obstacle, either formulation (docs/meshes.md §3-4).

    "afm": D* and δ from the mesh, n from the closest point, f̂ = ẑ × n normalised (0 where n
    is vertical). "ifds": Γ = max(0, 1 + δ/L)², n = ∇Γ ∥ the distance gradient, d_c = L + δ.
    """
    if c.face < 0:
        return wp.vec4(vt[0], vt[1], vt[2], MESH_FAR)  # no face: the mesh has no effect
    if prm.formulation == FORMULATION_AFM:
        return afm_modulate(c.sdist - prm.d0, c.dist, c.normal, mesh_tangent(c.normal), vt, prm)
    g = mesh_gamma(c.sdist, length)
    prod = wp.max(length + c.sdist, 0.0) * wp.length(p - prm.goal)
    if prod * prod <= GOAL_TERM_EPS:
        return wp.vec4(vt[0], vt[1], vt[2], g - 1.0)
    return ifds_modulate(g, c.normal, prod, vt, prm)


@wp.func
def combine(terms: wp.array2d(dtype=wp.vec4), i: int, count: int) -> wp.vec3:
    """Σ ω̃_k P_k v_T over the scratch row i (docs/method.md §6)."""
    kmin = int(0)
    emin = terms[i, 0][3]
    for k in range(1, count):
        ek = terms[i, k][3]
        if ek < emin:
            emin = ek
            kmin = k
    tmin = terms[i, kmin]
    if emin <= 0.0 or count == 1:
        return wp.vec3(tmin[0], tmin[1], tmin[2])
    num = wp.vec3(0.0, 0.0, 0.0)
    den = float(0.0)
    for k in range(count):
        tk = terms[i, k]
        ek = tk[3]
        w = float(1.0)
        for j in range(count):
            if j != k:
                ej = terms[i, j][3]
                w = w * (ej / (ej + ek))
        num = num + wp.vec3(tk[0], tk[1], tk[2]) * w
        den = den + w
    if den > 0.0 and wp.isfinite(den):
        return num / den
    return wp.vec3(tmin[0], tmin[1], tmin[2])


@wp.struct
class Sample:
    """The field at one point."""

    v: wp.vec3  # v_d (m/s)
    clearance: float  # min over obstacles of (signed distance - D0) (m); CLEARANCE_NONE if not computed
    nearest: int  # obstacle of least clearance (-1 if none)
    bad: int  # distance solves that did not converge


CLEARANCE_NONE = 1.0e30  # clearance where no obstacle is near enough to matter


@wp.func
def closest_any(o: Superquadric, p: wp.vec3, warm: wp.array2d(dtype=wp.vec3), i: int, k: int, use_warm: int) -> Closest:
    """Closest point, warm-started from warm[i, k] = (u, t, chart) when use_warm = 1 and
    chart >= 0 (a non-converged warm solve falls back to a cold one); stores the answer."""
    c = Closest()
    w = warm[i, k]
    # warm starts only on ellipsoids (all exponents 1, no taper): smooth and convex, so the
    # closest point of an outside point is the one local minimum and Gauss-Newton tracks it.
    # Cones have two local minima; cylinders, truncated cones and cones with f near 1/2 have
    # nearly sharp rims where a warm solve can stop on the wrong side of the rim.
    convex = o.exps[0] == 1.0 and o.exps[1] == 1.0 and o.exps[2] == 1.0 and o.taper == 0.0
    if use_warm == 1 and w[2] >= 0.0 and convex:
        c = closest_point_warm(o, p, w[0], w[1], int(w[2]))
        if c.status != STATUS_CONVERGED:
            c = closest_point(o, p)
    else:
        c = closest_point(o, p)
    if use_warm >= 0:
        warm[i, k] = wp.vec3(c.u, c.t, float(c.chart))
    return c


@wp.func
def sample_field(
    p: wp.vec3,
    rows: wp.array2d(dtype=float),
    count: int,
    meshes: wp.array(dtype=wp.uint64),
    mesh_rows: wp.array2d(dtype=float),
    mesh_count: int,
    prm: FieldParams,
    terms: wp.array2d(dtype=wp.vec4),
    i: int,
    warm: wp.array2d(dtype=wp.vec3),
    use_warm: int,
    want_clearance: int,
) -> Sample:
    """v_d at p (m/s) and, for "afm" or when asked, the clearance to the safety shells.

    Obstacles are the ``count`` superquadric rows, then the ``mesh_count`` meshes (obstacle
    ``count + j`` is mesh j). ``terms`` row i is scratch of at least ``count + mesh_count``
    entries. ``use_warm``: 1 warm-start the superquadric distance solves from ``warm`` row i
    and store the answers, 0 solve cold and store, -1 solve cold and store nothing.
    """
    out = Sample()
    out.v = target_velocity(p, prm)
    out.clearance = CLEARANCE_NONE
    out.nearest = -1
    out.bad = 0
    total = count + mesh_count
    if total == 0:
        return out
    vt = out.v
    for k in range(count):
        o = load_obstacle(rows, k)
        if prm.formulation == FORMULATION_AFM:
            c = closest_any(o, p, warm, i, k, use_warm)
            if c.status != STATUS_CONVERGED:
                out.bad = out.bad + 1
            t = afm_term(o, c, vt, prm)
            if t[3] < out.clearance:
                out.clearance = t[3]
                out.nearest = k
            terms[i, k] = t
        else:
            terms[i, k] = ifds_term(o, p, vt, prm)
            if want_clearance == 1:
                # the true distance, for obstacles whose bounding sphere is near enough
                reach = wp.length(p - o.center) - o.bound - prm.d0
                if reach < out.clearance:
                    c = closest_any(o, p, warm, i, k, use_warm)
                    if c.status != STATUS_CONVERGED:
                        out.bad = out.bad + 1
                    e = c.sdist - prm.d0
                    if e < out.clearance:
                        out.clearance = e
                        out.nearest = k
    for j in range(mesh_count):
        # meshes: an exact BVH query, always "converged"; both formulations need δ
        length = mesh_rows[j, MESH_COL_LENGTH]
        mc = mesh_closest(meshes[j], length, int(mesh_rows[j, MESH_COL_SIGN]), p)
        terms[i, count + j] = mesh_term(mc, length, p, vt, prm)
        if prm.formulation == FORMULATION_AFM or want_clearance == 1:
            e = mc.sdist - prm.d0
            if e < out.clearance:
                out.clearance = e
                out.nearest = count + j
    out.v = combine(terms, i, total)
    return out


@wp.kernel
def eval_velocity(
    points: wp.array(dtype=wp.vec3),
    rows: wp.array2d(dtype=float),
    count: int,
    meshes: wp.array(dtype=wp.uint64),
    mesh_rows: wp.array2d(dtype=float),
    mesh_count: int,
    prm: FieldParams,
    terms: wp.array2d(dtype=wp.vec4),
    warm: wp.array2d(dtype=wp.vec3),
    v_out: wp.array(dtype=wp.vec3),
    bad_out: wp.array(dtype=wp.int32),
):
    """v_d for every point; bad_out counts its non-converged distance solves."""
    i = wp.tid()
    r = sample_field(points[i], rows, count, meshes, mesh_rows, mesh_count, prm, terms, i, warm, -1, 0)
    v_out[i] = r.v
    bad_out[i] = r.bad
