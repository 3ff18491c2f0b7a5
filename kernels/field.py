"""The disturbed-velocity field v_d on the device, formulations "afm" and "ifds".

The specification is docs/method.md §3–6; the float64 reference is afm/reference.py.
Per point, each obstacle (superquadrics, then meshes: docs/meshes.md) contributes
(η_k, P_k v_T) into a per-point scratch row, then the IFDS weights combine them.
Velocities in m/s, lengths in m.
"""

import math

import warp as wp

from .options import FAST, own_module

# no adjoints, no grid-stride loop (kernels/options.py); CUDA fast math (approximate division,
# square root, exp and log, a few ulp): the field's float32 error budget is 1e-4 C anyway
wp.set_module_options(FAST)

from .geometry import (
    STATUS_CONVERGED,
    STATUS_NOT_CONVERGED,
    TANGENT_EPS,
    Closest,
    Superquadric,
    closest_from,
    ellipsoid_gamma_grad,
    is_ellipsoid,
    is_revolution,
    gamma,
    gamma_grad,
    load_obstacle,
    obstacle_row,
)
from .starts import CHART_MIXED, StartTable, closest_started, closest_started_warm, smooth_start
from .mesh import MESH_COL_LENGTH, MESH_FAR, MeshClosest, mesh_gamma, mesh_row_closest, mesh_tangent

FORMULATION_AFM = wp.constant(0)  # the paper's improved algorithm (eqs. 11-15)
FORMULATION_IFDS = wp.constant(1)  # the original IFDS

GOAL_EPS = 1.0e-6  # m: within this of the goal the target flow stops
GAMMA_FLOOR = 1.0e-30  # Γ floor before Γ^(1/ρ)
LOG_POWER_CAP = 60.0  # |ln Γ / ρ| cap: Γ^(1/ρ) stays in [e^-60, e^60]
FAR_GAMMA = 1.0e30  # Γ above this (or not finite in float32): the obstacle is too far to matter
INV_E = 0.36787944117144233  # 1/e
LN1P_C3 = 0.2881813  # ln(1 + x) ≈ x - x²/2 + C3 x³ + C4 x⁴, least squares on [0, 1]
LN1P_C4 = -0.09601476
GOAL_TERM_EPS = 1.0e-12  # m²: d_c d_g below this switches an IFDS obstacle off


@wp.struct
class FieldParams:
    """Flow parameters shared by every point (units as in afm.scene)."""

    goal: wp.vec3  # ξ_d (m)
    speed: float  # C (m/s)
    d0: float  # safety radius D0 (m)
    rho0: float  # repulsive parameter
    sigma0: float  # tangential parameter
    inv_rho0: float  # 1/ρ0 and 1/σ0, set with them by the host
    inv_sigma0: float
    lambda0: float  # saturation threshold of λ (dimensionless)
    theta: float  # IFDS tangent angle (rad)
    cos_theta: float  # cos θ and sin θ, set with theta by the host
    sin_theta: float
    formulation: int  # FORMULATION_AFM or FORMULATION_IFDS
    cull: int  # 0: every obstacle enters; m in 1..LOCAL_TERMS: only the m of least cull_key


@wp.func
def target_velocity(p: wp.vec3, dg: float, prm: FieldParams) -> wp.vec3:
    """v_T = C (ξ_d - p)/|ξ_d - p|, 0 at the goal (m/s); dg = |ξ_d - p| (m)."""
    if dg <= GOAL_EPS:
        return wp.vec3(0.0, 0.0, 0.0)
    return (prm.goal - p) * (prm.speed / dg)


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
        d_sig = d_rho
        if prm.sigma0 != prm.rho0:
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
def inverse_goal_factor(prod: float) -> float:
    """1/e = exp(1/(d_c d_g) - 1), e of the IFDS ρ; a cubic in x = 1/(d_c d_g) where
    x ≤ 1/64 (relative error < 1e-9), exp beyond."""
    x = 1.0 / prod
    if x <= 0.015625:
        return INV_E * (1.0 + x * (1.0 + x * (0.5 + x * 0.16666667)))
    return wp.exp(x - 1.0)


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
    # Γ^(-1/ρ) and Γ^(-1/σ), ρ = ρ0 e: exp(-ln Γ / ρ), no division by the power
    lg = wp.log(wp.max(g, GAMMA_FLOOR)) * inverse_goal_factor(prod)
    ig_rho = wp.exp(-wp.clamp(lg * prm.inv_rho0, -LOG_POWER_CAP, LOG_POWER_CAP))
    ig_sig = ig_rho
    if prm.sigma0 != prm.rho0:
        ig_sig = wp.exp(-wp.clamp(lg * prm.inv_sigma0, -LOG_POWER_CAP, LOG_POWER_CAP))
    nv = wp.dot(n, vt)
    inn = 1.0 / nn
    v = vt - n * (nv * inn * ig_rho)
    # t1 = (n_y, -n_x, 0) and t2 = (n_x n_z, n_y n_z, -(n_x² + n_y²)) are orthogonal with
    # |t1| = h = |n_xy| and |t2| = h |n|, so t = cos θ t1/|t1| + sin θ t2/|t2| has |t| = 1;
    # the term is t nᵀv_T / (Γ^(1/σ) |n|)
    h2 = n[0] * n[0] + n[1] * n[1]
    if h2 > 0.0:
        ihn = 1.0 / wp.sqrt(h2 * nn)  # 1 / (h |n|)
        f = nv * ig_sig * ihn
        wv = wp.vec3(n[1], -n[0], 0.0) * (prm.cos_theta * f)
        if prm.sin_theta != 0.0:
            wv = wv + wp.vec3(n[0] * n[2], n[1] * n[2], -h2) * (prm.sin_theta * f * ihn * wp.sqrt(h2))
        v = v + wv
    return wp.vec4(v[0], v[1], v[2], eta)


@wp.func
def ifds_term(o: Superquadric, p: wp.vec3, vt: wp.vec3, dg: float, prm: FieldParams) -> wp.vec4:
    """(M v_T, η) of one obstacle for formulation "ifds" (original IFDS); dg = |p - ξ_d| (m)."""
    g, n = gamma_grad(o, p)
    return ifds_term_at(o, p, g, n, vt, dg, prm)


@wp.func
def ifds_term_at(o: Superquadric, p: wp.vec3, g: float, n: wp.vec3, vt: wp.vec3, dg: float, prm: FieldParams) -> wp.vec4:
    """ifds_term from Γ and ∇Γ at p."""
    prod = wp.length(p - o.center) * dg
    if prod * prod <= GOAL_TERM_EPS:
        return wp.vec4(vt[0], vt[1], vt[2], g - 1.0)
    return ifds_modulate(g, n, prod, vt, prm)


@wp.func
def mesh_term(c: MeshClosest, length: float, p: wp.vec3, vt: wp.vec3, dg: float, prm: FieldParams) -> wp.vec4:
    """(P v_T, η) of one mesh obstacle, either formulation (docs/meshes.md §3-4).

    "afm": D* and δ from the mesh, n from the closest point, f̂ = ẑ × n normalised (0 where n
    is vertical). "ifds": Γ = max(0, 1 + δ/L)², n = ∇Γ ∥ the distance gradient, d_c = L + δ.
    """
    if c.face < 0:
        return wp.vec4(vt[0], vt[1], vt[2], MESH_FAR)  # no face: the mesh has no effect
    if prm.formulation == FORMULATION_AFM:
        return afm_modulate(c.sdist - prm.d0, c.dist, c.normal, mesh_tangent(c.normal), vt, prm)
    g = mesh_gamma(c.sdist, length)
    prod = wp.max(length + c.sdist, 0.0) * dg
    if prod * prod <= GOAL_TERM_EPS:
        return wp.vec4(vt[0], vt[1], vt[2], g - 1.0)
    return ifds_modulate(g, c.normal, prod, vt, prm)


LOCAL_TERMS = wp.constant(16)  # obstacles whose terms stay in the thread's own storage
vec_terms = wp.types.vector(length=16, dtype=float)  # one entry per local obstacle
ivec_terms = wp.types.vector(length=16, dtype=int)
# up to LOCAL_TERMS obstacles passed by value, a kernel argument: on a GPU the constant bank,
# read by uniform loads that hold no registers while in flight (an array of rows is read by
# global loads, which the compiler hoists and keeps in registers). Row k: obstacle row k
# (10 columns), then its reciprocal semi-axes (3)
TABLE_COLUMNS = 13
obstacle_table = wp.types.matrix(shape=(16, TABLE_COLUMNS), dtype=float)


@wp.func
def table_obstacle(tab: obstacle_table, k: int) -> Superquadric:
    """Obstacle k of a table, as load_obstacle (no ``bound``); k a compile-time index on a GPU
    (a run-time index makes the compiler copy the table to local memory where the function is
    not inlined)."""
    o = Superquadric()
    o.center = wp.vec3(tab[k, 0], tab[k, 1], tab[k, 2])
    o.axes = wp.vec3(tab[k, 3], tab[k, 4], tab[k, 5])
    o.exps = wp.vec3(tab[k, 6], tab[k, 7], tab[k, 8])
    o.taper = tab[k, 9]
    o.inv_axes = wp.vec3(tab[k, 10], tab[k, 11], tab[k, 12])
    o.size = wp.max(o.axes[0], wp.max(o.axes[1], o.axes[2]))
    return o


@wp.func
def combine(terms: wp.array2d(dtype=wp.vec4), i: int, count: int) -> wp.vec3:
    """Σ ω̃_k P_k v_T over the scratch row i (docs/method.md §6); more than LOCAL_TERMS terms.

    Weights relative to the obstacle m of least η, ω_k/ω_m = (η_m/η_k) Π_{j≠k,m}
    (η_j + η_m)/(η_j + η_k) ≤ 1, so that ω_m/ω_m = 1 and Σ cannot underflow however many
    obstacles there are (the plain products do below 1e-38 in float32).
    """
    m = int(0)
    em = terms[i, 0][3]
    for k in range(1, count):
        ek = terms[i, k][3]
        if ek < em:
            em = ek
            m = k
    tm = terms[i, m]
    if em <= 0.0 or count == 1:
        return wp.vec3(tm[0], tm[1], tm[2])
    num = wp.vec3(tm[0], tm[1], tm[2])
    den = float(1.0)
    for k in range(count):
        if k == m:
            continue
        tk = terms[i, k]
        ek = tk[3]
        w = em / ek
        for j in range(count):
            if j != k and j != m:
                ej = terms[i, j][3]
                w = w * ((ej + em) / (ej + ek))
        num = num + wp.vec3(tk[0], tk[1], tk[2]) * w
        den = den + w
    return num / den


@wp.func
def far_log(e: float, far: wp.vec4) -> float:
    """Σ_j ln(1 + e/η_j) over the left-out obstacles, from their moments far = (S1..S4)."""
    return e * (far[0] - e * (0.5 * far[1] - e * (LN1P_C3 * far[2] + LN1P_C4 * e * far[3])))


@wp.func
def combine_local(vx: vec_terms, vy: vec_terms, vz: vec_terms, ve: vec_terms, count: int, far: wp.vec4) -> wp.vec3:
    """Σ ω̃_k P_k v_T over ``count`` terms held in the thread's storage (same rule and
    relative weights as combine; one reciprocal per pair {j, k} serves both weights).

    far = (S1, ..., S4), S_n = Σ 1/η_j^n over obstacles left out (culling, docs/method.md §6):
    their factors Π_j η_j/(η_j + η_k) = exp(-Σ_j ln(1 + x_j)), x_j = η_k/η_j, enter each ω_k
    through ln(1 + x) ≈ x - x²/2 + LN1P_C3 x³ + LN1P_C4 x⁴ (relative error ≤ 0.15 % on [0, 1]).
    """
    m = int(0)
    em = ve[0]
    for k in range(1, count):
        if ve[k] < em:
            em = ve[k]
            m = k
    if em <= 0.0 or (count == 1 and far[0] == 0.0):
        return wp.vec3(vx[m], vy[m], vz[m])
    ws = vec_terms()
    for k in range(count):
        ws[k] = em / ve[k]
    ws[m] = 1.0
    for k in range(count):
        if k != m:
            ek = ve[k]
            for j in range(k + 1, count):
                if j != m:
                    r = 1.0 / (ve[j] + ek)
                    ws[k] = ws[k] * ((ve[j] + em) * r)
                    ws[j] = ws[j] * ((ek + em) * r)
    xm = float(0.0)
    if far[0] > 0.0:
        xm = far_log(em, far)
    num = wp.vec3(0.0, 0.0, 0.0)
    den = float(0.0)
    for k in range(count):
        w = ws[k]
        if far[0] > 0.0 and k != m:
            w = w * wp.exp(-wp.clamp(far_log(ve[k], far) - xm, -LOG_POWER_CAP, LOG_POWER_CAP))
        num = num + wp.vec3(vx[k], vy[k], vz[k]) * w
        den = den + w
    return num / den


@wp.struct
class Sample:
    """The field at one point."""

    v: wp.vec3  # v_d (m/s)
    clearance: float  # min over obstacles of (signed distance - D0) (m); CLEARANCE_NONE if not computed
    nearest: int  # obstacle of least clearance (-1 if none)
    normal: wp.vec3  # unit outward normal at the nearest obstacle's closest point (where nearest >= 0)
    sdist: float  # signed distance to the nearest obstacle (m; where nearest >= 0)
    bad: int  # distance solves that did not converge


CLEARANCE_NONE = 1.0e30  # clearance where no obstacle is near enough to matter


# one entry per (thread, obstacle) of the warm-start buffer: the last solve's (u, t, chart),
# where it was solved (m, 3 columns) and its D* (m), and 1 once set (0: empty)
warm_entry = wp.types.vector(length=8, dtype=float)


@wp.func
def warm_empty() -> warm_entry:
    """An entry with no solve: chart -1 (a cold start), no D*."""
    return warm_entry(0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@wp.func
def warm_usable(warm: wp.array2d(dtype=warm_entry), i: int, count: int) -> bool:
    """Whether ``warm`` has a row i with a column per obstacle (the host passes (1, 1) otherwise)."""
    return warm.shape[0] > i and warm.shape[1] >= count


@wp.func
def solved_bound(warm: wp.array2d(dtype=warm_entry), i: int, k: int, p: wp.vec3, lb: float) -> float:
    """The larger of lb and the bound D*(q) - |p - q| ≤ D*(p) (m) from obstacle k's last
    solve at q (the signed distance is 1-Lipschitz); lb where none is stored."""
    w = warm[i, k]
    if w[7] > 0.0:
        return wp.max(lb, w[6] - wp.length(p - wp.vec3(w[3], w[4], w[5])))
    return lb


@wp.func
def solved_entry(c: Closest, p: wp.vec3) -> warm_entry:
    """The warm entry of solve c at p (its D* kept only where it converged)."""
    ok = wp.where(c.status == STATUS_CONVERGED, 1.0, 0.0)
    return warm_entry(c.u, c.t, float(c.chart), p[0], p[1], p[2], c.sdist, ok)


@wp.func
def warm_read(o: Superquadric) -> bool:
    """Whether any_start reads obstacle o's warm entries (ellipsoids not of revolution); an
    "afm" tracer without culling need keep no other obstacle's."""
    return is_ellipsoid(o) and not is_revolution(o)


@wp.func
def keep_warm(warm: wp.array2d(dtype=warm_entry), i: int, k: int, o: Superquadric, c: Closest, p: wp.vec3):
    """Store solve c of obstacle k at p as warm[i, k] where any_start reads it (warm_read)."""
    if warm_read(o):
        warm[i, k] = solved_entry(c, p)


@wp.func
def any_start(o: Superquadric, p: wp.vec3, warm: wp.array2d(dtype=warm_entry), i: int, k: int, use_warm: int,
              st: StartTable):
    """(u, t, chart) closest_any starts obstacle k's solve at p from: warm[i, k] where use_warm
    = 1 on an ellipsoid that is not of revolution, else the start table's (smooth_start:
    chart CHART_MIXED in a cell of mixed answers), chart -1 where there is no start."""
    # warm starts from the last answer only on ellipsoids (all exponents 1, no taper): smooth
    # and convex, so the closest point of an outside point is the one local minimum and
    # Gauss-Newton tracks it. Cones have two local minima; cylinders, truncated cones and
    # cones with f near 1/2 have nearly sharp rims where a warm solve can stop on the wrong
    # side of the rim: their starts come from the tables, which know where the answer jumps.
    # Spheres and surfaces of revolution have their fast paths (closed form, 1-D).
    w = warm_empty()
    if use_warm == 1 and warm_read(o):
        w = warm[i, k]
    u = w[0]
    t = w[1]
    chart = int(w[2])
    if chart < 0 and st.n > 0:
        u, t, chart = smooth_start(o, p, st, k)
    return u, t, chart


@wp.func
def closest_any(o: Superquadric, p: wp.vec3, warm: wp.array2d(dtype=warm_entry), i: int, k: int, use_warm: int,
                st: StartTable) -> Closest:
    """Closest point, warm-started from warm[i, k] (u, t, chart) when use_warm = 1 and
    chart >= 0, else from obstacle k's start table ``st`` where the point's cell has one
    start of one kind, in a cell of mixed answers from every kind of start in it (the
    field's closest_started_warm, the nearest answer), cold where there is no start (n = 0:
    no tables); where a warm solve does not converge, cold. Stores the answer (and,
    converged, where it was solved and its D*) when use_warm >= 0. The caller passes
    use_warm = -1 where ``warm`` has no such entry."""
    u, t, chart = any_start(o, p, warm, i, k, use_warm, st)
    c = Closest()
    c.status = STATUS_NOT_CONVERGED
    if chart == CHART_MIXED:
        # a cell of mixed answers: the field's warm solves from every kind of start in it
        # (the nearest answer), cold where one of them does not converge
        c = closest_started_warm(o, p, st, k)
        chart = -1
    if c.status != STATUS_CONVERGED:
        # one call site of the full solver: on a GPU every inlined copy keeps its own local memory
        c = closest_from(o, p, u, t, chart)
    if use_warm >= 0:
        warm[i, k] = solved_entry(c, p)
    return c


@wp.func
def mesh_entry(
    meshes: wp.array(dtype=wp.uint64),
    mesh_rows: wp.array2d(dtype=float),
    j: int,
    p: wp.vec3,
    vt: wp.vec3,
    dg: float,
    prm: FieldParams,
    want_clearance: int,
):
    """(P v_T, η) of mesh j, its clearance (m; CLEARANCE_NONE if not asked for) and the
    query (an exact BVH query, always "converged"; both formulations need δ)."""
    mc = mesh_row_closest(meshes, mesh_rows, j, p)
    e = float(CLEARANCE_NONE)
    if prm.formulation == FORMULATION_AFM or want_clearance == 1:
        e = mc.sdist - prm.d0
    return mesh_term(mc, mesh_rows[j, MESH_COL_LENGTH], p, vt, dg, prm), e, mc


@wp.func
def distance_bound(rows: wp.array(dtype=obstacle_row), k: int, p: wp.vec3) -> float:
    """A lower bound of obstacle k's distance D* from p (m; ≤ 0 when p may be inside): the
    larger of the gaps to its bounding box and, with all exponents ≤ 1 (the shape inside
    the ellipsoid of its box), to the ball of its largest semi-axis."""
    r = rows[k]
    sm = wp.max(1.0, 1.0 + r[9])
    ax = wp.vec3(r[3] * sm, r[4] * sm, r[5])
    q = p - wp.vec3(r[0], r[1], r[2])
    out = wp.vec3(wp.max(wp.abs(q[0]) - ax[0], 0.0), wp.max(wp.abs(q[1]) - ax[1], 0.0), wp.max(wp.abs(q[2]) - ax[2], 0.0))
    d = wp.length(out)
    if r[6] <= 1.0 and r[7] <= 1.0 and r[8] <= 1.0:
        d = wp.max(d, wp.length(q) - wp.max(ax[0], wp.max(ax[1], ax[2])))
    return d


SLABS = 6  # boxes of an obstacle's slab_bound
# their heights |ζ| = |z - z0|/c, finer near ζ = 0 where a cusped cone's radius falls fastest
SLAB_EDGES = (0.0, 0.02, 0.08, 0.2, 0.4, 0.7, 1.0)
_slab_vec = wp.types.vector(length=SLABS + 1, dtype=float)
SLAB_Z = wp.constant(_slab_vec(*SLAB_EDGES))
SLAB_LOG_Z = wp.constant(_slab_vec(0.0, *[math.log(z) for z in SLAB_EDGES[1:]]))
SLAB_WIDEN = 1.0e-5  # relative widening of the boxes (float32 rounding of the obstacle's own shape)


@wp.func
def slab_bound(rows: wp.array(dtype=obstacle_row), k: int, p: wp.vec3) -> float:
    """A lower bound of obstacle k's distance D* from p (m; 0 where p may be inside), tighter
    than distance_bound for cones, spheres and ellipsoids: the gap to a union of SLABS boxes
    that holds the obstacle. Slab s spans the heights |ζ| in [SLAB_Z[s], SLAB_Z[s+1]], where
    the section |x/a|^2d + |y/b|^2e ≤ 1 - |ζ|^2f lies within the half-widths a·g^(1/2d),
    b·g^(1/2e), g = 1 - SLAB_Z[s]^2f, times a taper's larger scale 1 + k|ζ| on the slab;
    all widened by SLAB_WIDEN."""
    r = rows[k]
    qx = wp.abs(p[0] - r[0])
    qy = wp.abs(p[1] - r[1])
    qz = wp.abs(p[2] - r[2])
    d = float(CLEARANCE_NONE)
    w = 1.0 + SLAB_WIDEN
    for s in range(SLABS):
        z0 = SLAB_Z[s]
        z1 = SLAB_Z[s + 1]
        g = float(1.0)
        if s > 0:
            g = 1.0 - wp.exp(2.0 * r[8] * SLAB_LOG_Z[s])
        gx = wp.sqrt(g)
        gy = gx
        if r[6] != 1.0:
            gx = wp.pow(g, 0.5 / r[6])
        if r[7] != 1.0:
            gy = wp.pow(g, 0.5 / r[7])
        sm = 1.0 + r[9] * wp.where(r[9] > 0.0, z1, z0)
        dx = wp.max(qx - r[3] * sm * gx * w, 0.0)
        dy = wp.max(qy - r[4] * sm * gy * w, 0.0)
        dz = wp.max(wp.max(r[5] * z0 / w - qz, qz - r[5] * z1 * w), 0.0)
        d = wp.min(d, dx * dx + dy * dy + dz * dz)
    return wp.sqrt(d)


@wp.func
def clearance_bound(rows: wp.array(dtype=obstacle_row), warm: wp.array2d(dtype=warm_entry), i: int, k: int, p: wp.vec3,
                    d0: float, cap: float, use_solved: bool) -> float:
    """A lower bound of obstacle k's clearance D* - d0 at p (m): distance_bound, and only where
    that is below cap, the larger slab_bound and (use_solved) solved_bound from warm row i."""
    lb = distance_bound(rows, k, p)
    if lb - d0 < cap:
        lb = wp.max(lb, slab_bound(rows, k, p))
        if lb - d0 < cap and use_solved:
            lb = solved_bound(warm, i, k, p, lb)
    return lb - d0


@wp.func
def least_bound(rows: wp.array(dtype=obstacle_row), sel: ivec_terms, used: int, culled: bool, p: wp.vec3) -> int:
    """The slot s (of ``used``; obstacle sel[s] where culled, else s) of least distance_bound."""
    first = int(0)
    least = float(CLEARANCE_NONE)
    for s in range(used):
        k = s
        if culled:
            k = sel[s]
        b = distance_bound(rows, k, p)
        if b < least:
            least = b
            first = s
    return first


@wp.func
def visit(r: int, first: int) -> int:
    """The slot visited r-th when slot ``first`` goes first, the others in order."""
    if r == 0:
        return first
    if r - 1 >= first:
        return r
    return r - 1


@wp.func
def cull_key(rows: wp.array(dtype=obstacle_row), j: int, p: wp.vec3, prm: FieldParams) -> float:
    """η_j for the culling pass: Γ - 1 ("ifds"), or distance_bound - D0 ("afm": a lower
    bound of D* - D0 that needs no distance solve)."""
    if prm.formulation == FORMULATION_AFM:
        return distance_bound(rows, j, p) - prm.d0
    return gamma(load_obstacle(rows, j), p) - 1.0


CULL_KEY_MAX = 1.0e38  # culling keys above this (Γ overflowing far from high exponents) rank equal


@wp.func
def far_moments(e: float) -> wp.vec4:
    """(1/η, ..., 1/η⁴) of a left-out obstacle; 0 where η ≤ 0, not finite or at least
    CULL_KEY_MAX (a key clamped there)."""
    if not (e > 0.0 and e < CULL_KEY_MAX):
        return wp.vec4(0.0, 0.0, 0.0, 0.0)
    r = 1.0 / e
    r2 = r * r
    return wp.vec4(r, r2, r2 * r, r2 * r2)


@wp.func
def nearest_obstacles(rows: wp.array(dtype=obstacle_row), count: int, p: wp.vec3, m: int, prm: FieldParams):
    """The m obstacles (m ≤ LOCAL_TERMS ≤ count) of least cull_key, least first (ties in index
    order), in one pass, the moments Σ (1/η, ..., 1/η⁴) of the others and their least key
    ("afm": a lower bound of every left-out obstacle's clearance; unused, it compiles away).

    Each key that beats the m-th passes down the list by compare-and-swap over all
    LOCAL_TERMS slots (static indices: the list stays in registers on a GPU; slots ≥ m
    are left alone), and the key that falls off the end enters the moments. A sorted
    insertion that shifts the list from the key's place (run-time indices, so the list in
    local memory, and a loop of a different length in each thread) took 2/3 of the culled
    kernel's time on an H200 (K = 128, m = 16)."""
    sel = ivec_terms()
    key = vec_terms()
    for s in range(wp.static(LOCAL_TERMS)):
        key[s] = wp.inf
    far = wp.vec4(0.0, 0.0, 0.0, 0.0)
    rest = float(wp.inf)  # least key of the others
    worst = float(wp.inf)  # key[m - 1]
    for j in range(count):
        # finite (≤ CULL_KEY_MAX, NaN to it too), so that every key beats an empty slot's +inf
        g = wp.min(cull_key(rows, j, p, prm), CULL_KEY_MAX)
        if not (g < worst):
            far = far + far_moments(g)
            rest = wp.min(rest, g)
            continue
        gi = j
        for s in range(wp.static(LOCAL_TERMS)):
            if s < m:
                ks = key[s]
                si = sel[s]
                # the carried key may be an earlier one pushed down: on a tie the lower index
                # stays first (a new key, of the highest index yet, goes after its equals)
                take = g < ks or (g == ks and gi < si)
                key[s] = wp.where(take, g, ks)
                sel[s] = wp.where(take, gi, si)
                g = wp.where(take, ks, g)
                gi = wp.where(take, si, gi)
                if s == m - 1:
                    worst = key[s]
        far = far + far_moments(g)  # the one that fell off (+inf, no moments, until m are in)
        rest = wp.min(rest, g)
    return sel, far, rest


def _local_terms(afm: bool, lean: bool = False):
    """The field at p over superquadrics alone with every term held in the thread, compiled
    for one formulation (so that the "ifds" hot path carries no distance solver)."""

    @wp.func
    def local_terms(p: wp.vec3, rows: wp.array(dtype=obstacle_row), count: int, prm: FieldParams, vt: wp.vec3, dg: float,
                    st: StartTable):
        """v_d at p (m/s) from the ``count`` rows, or the prm.cull nearest (at most
        LOCAL_TERMS terms), and the number of distance solves that did not converge; "afm"
        starts its solves from the start tables ``st`` where they have one (n = 0: none)."""
        culled = prm.cull > 0 and count > prm.cull
        used = count
        sel = ivec_terms()
        far = wp.vec4(0.0, 0.0, 0.0, 0.0)
        if culled:
            used = prm.cull
            sel, far, rest = nearest_obstacles(rows, count, p, used, prm)
        vx = vec_terms()
        vy = vec_terms()
        vz = vec_terms()
        ve = vec_terms()
        bad = int(0)
        for s in range(used):
            k = s
            if culled:
                k = sel[s]
            o = load_obstacle(rows, k)
            t = wp.vec4()
            if wp.static(afm):
                c = wp.static(closest_started_warm if lean else closest_started)(o, p, st, k)
                if c.status != STATUS_CONVERGED:
                    bad = bad + 1
                    if wp.static(lean):
                        break  # the point goes to the full kernel
                t = afm_term(o, c, vt, prm)
            else:
                t = ifds_term(o, p, vt, dg, prm)
            vx[s] = t[0]
            vy[s] = t[1]
            vz[s] = t[2]
            ve[s] = t[3]
        return combine_local(vx, vy, vz, ve, used, far), bad

    return local_terms


local_ifds_terms = _local_terms(False)
local_afm_terms = _local_terms(True)
local_afm_warm_terms = _local_terms(True, True)  # the warm solves alone: bad > 0 means "not done"


@wp.func
def sample_field(
    p: wp.vec3,
    rows: wp.array(dtype=obstacle_row),
    count: int,
    meshes: wp.array(dtype=wp.uint64),
    mesh_rows: wp.array2d(dtype=float),
    mesh_count: int,
    prm: FieldParams,
    terms: wp.array2d(dtype=wp.vec4),
    i: int,
    warm: wp.array2d(dtype=warm_entry),
    use_warm: int,
    want_clearance: int,
    clear_cap: float,
    st: StartTable,
) -> Sample:
    """v_d at p (m/s) and, for "afm" or when asked, the clearance to the safety shells.

    Obstacles are the ``count`` superquadric rows, then the ``mesh_count`` meshes (obstacle
    ``count + j`` is mesh j). With ``prm.cull`` = m > 0 and more than m superquadrics, only
    the m of least cull_key enter the field (docs/method.md §6); the clearance covers them
    all (the left-out ones solved only where their bounds come below it). Up to LOCAL_TERMS
    terms stay in the thread's storage; beyond, ``terms`` row i is the scratch (at least
    ``count + mesh_count`` entries). ``use_warm``: 1 warm-start the superquadric distance
    solves from ``warm`` row i and store the answers, 0 solve cold and store, -1 solve cold
    and store nothing (also where ``warm`` has no column per obstacle); where it is 0 or 1,
    "ifds" also bounds each obstacle's D* from its stored solve (solved_bound). ``clear_cap`` (m):
    the clearance is exact where it is below this; above, it may be a lower bound that is
    at least this (fewer distance solves for "ifds"; CLEARANCE_NONE: always exact). ``st``:
    start tables of the superquadrics' distance solves (closest_any; n = 0: none).
    """
    out = Sample()
    dg = wp.length(prm.goal - p)
    out.v = target_velocity(p, dg, prm)
    out.clearance = CLEARANCE_NONE
    out.nearest = -1
    out.bad = 0
    total = count + mesh_count
    if total == 0:
        return out
    vt = out.v
    if use_warm >= 0 and not warm_usable(warm, i, count):
        use_warm = -1
    culled = prm.cull > 0 and count > prm.cull
    used = count
    if culled:
        used = prm.cull
    if prm.formulation == FORMULATION_IFDS and want_clearance == 0 and mesh_count == 0 and used <= LOCAL_TERMS:
        v, bad = local_ifds_terms(p, rows, count, prm, vt, dg, StartTable())
        out.v = v
        return out
    # one loop for both storages and both formulations, with one distance-solver call (each
    # inlined copy of a solver keeps its own registers and local memory on a GPU): up to
    # LOCAL_TERMS terms in the thread, beyond that the per-point scratch row i in global
    # memory (culling always fits the thread: afm.field.terms_used)
    local = used + mesh_count <= LOCAL_TERMS
    sel = ivec_terms()
    far = wp.vec4(0.0, 0.0, 0.0, 0.0)
    rest = float(CLEARANCE_NONE)
    if culled:
        sel, far, rest = nearest_obstacles(rows, count, p, used, prm)
    afm = prm.formulation == FORMULATION_AFM
    # "ifds" needs a distance only for the clearance: the obstacle of least distance_bound
    # first, then only those whose bound is below the clearance found and below clear_cap
    bounded = not afm and want_clearance == 1
    first = int(0)
    if bounded:
        first = least_bound(rows, sel, used, culled, p)
    skipped = float(CLEARANCE_NONE)  # least bound (- D0) of the obstacles not solved
    vx = vec_terms()
    vy = vec_terms()
    vz = vec_terms()
    ve = vec_terms()
    # culled, the clearance still covers every obstacle: after the m kept ones (r < used), a
    # pass over all superquadrics (r - used) bounds each left-out one and solves it (the
    # same call site) where its bound is below the clearance found and clear_cap; the
    # obstacles kept by η̂ need not be the nearest ("ifds" Γ - 1 is no distance, "afm" bounds
    # tie where boxes overlap), and a step into a left-out shell was accepted. "afm"'s keys
    # are such bounds already: where their least (rest) is not below, the pass is skipped
    extra = int(0)
    if culled and want_clearance == 1:
        extra = count
    for r in range(used + extra):
        kept = r < used
        if r == used and afm and rest >= wp.min(out.clearance, clear_cap):
            skipped = wp.min(skipped, rest)
            break
        s = int(0)
        k = r - used
        if kept:
            s = visit(r, first)
            k = s
            if culled:
                k = sel[s]
        solve = afm and kept
        if bounded or not kept:
            cap = wp.min(out.clearance, clear_cap)
            lb = clearance_bound(rows, warm, i, k, p, prm.d0, cap, use_warm >= 0 and kept)
            solve = lb < cap
            if not kept and solve:
                for q in range(used):
                    if sel[q] == k:
                        solve = False  # kept: solved or bounded above
                        lb = CLEARANCE_NONE
            if not solve:
                skipped = wp.min(skipped, lb)
        if not kept and not solve:
            continue
        o = load_obstacle(rows, k)
        c = Closest()
        if solve:
            c = closest_any(o, p, warm, i, k, wp.where(kept, use_warm, -1), st)
            if c.status != STATUS_CONVERGED:
                out.bad = out.bad + 1
            e = c.sdist - prm.d0
            if e < out.clearance:
                out.clearance = e
                out.nearest = k
                out.normal = c.normal
                out.sdist = c.sdist
        if not kept:
            continue
        t = wp.vec4()
        if afm:
            t = afm_term(o, c, vt, prm)
        else:
            t = ifds_term(o, p, vt, dg, prm)
        if local:
            vx[s] = t[0]
            vy[s] = t[1]
            vz[s] = t[2]
            ve[s] = t[3]
        else:
            terms[i, k] = t
    if skipped < out.clearance:
        # at or above clear_cap (every skipped bound is): the least may be a skipped one's
        out.clearance = skipped
        out.nearest = -1
    for j in range(mesh_count):
        t, e, mc = mesh_entry(meshes, mesh_rows, j, p, vt, dg, prm, want_clearance)
        if e < out.clearance:
            out.clearance = e
            out.nearest = count + j
            out.normal = mc.normal
            out.sdist = mc.sdist
        if local:
            vx[used + j] = t[0]
            vy[used + j] = t[1]
            vz[used + j] = t[2]
            ve[used + j] = t[3]
        else:
            terms[i, count + j] = t
    if local:
        out.v = combine_local(vx, vy, vz, ve, used + mesh_count, far)
        return out
    out.v = combine(terms, i, total)
    return out


@wp.kernel
def eval_velocity(
    points: wp.array(dtype=wp.vec3),
    rows: wp.array(dtype=obstacle_row),
    count: int,
    meshes: wp.array(dtype=wp.uint64),
    mesh_rows: wp.array2d(dtype=float),
    mesh_count: int,
    prm: FieldParams,
    terms: wp.array2d(dtype=wp.vec4),
    warm: wp.array2d(dtype=warm_entry),
    st: StartTable,
    v_out: wp.array(dtype=wp.vec3),
    bad_out: wp.array(dtype=wp.int32),
):
    """v_d for every point; bad_out counts its non-converged distance solves; ``st``: start
    tables (n = 0: none)."""
    i = wp.tid()
    r = sample_field(points[i], rows, count, meshes, mesh_rows, mesh_count, prm, terms, i, warm, -1, 0, CLEARANCE_NONE, st)
    v_out[i] = r.v
    bad_out[i] = r.bad


def _eval_local(afm: bool, lean: bool = False, registers: int | None = None):
    local_terms = (local_afm_warm_terms if lean else local_afm_terms) if afm else local_ifds_terms

    @wp.kernel(cuda_max_registers=registers)
    def eval_local(
        points: wp.array(dtype=wp.vec3),
        rows: wp.array(dtype=obstacle_row),
        count: int,
        prm: FieldParams,
        st: StartTable,
        order: wp.array(dtype=wp.int32),
        order_count: wp.array(dtype=wp.int32),
        ordered: int,
        todo: wp.array(dtype=wp.int32),
        todo_count: wp.array(dtype=wp.int32),
        v_out: wp.array(dtype=wp.vec3),
        bad_out: wp.array(dtype=wp.int32),
    ):
        """v_d for every point over superquadrics alone, at most LOCAL_TERMS terms (count, or
        prm.cull), one formulation: eval_velocity without the paths this case never takes,
        so that the GPU allocates registers for this one alone; "afm" from the start tables
        ``st`` (n = 0: none; "ifds" ignores them). ordered = 1: thread j takes point order[j]
        (points sorted along a space-filling curve: neighbouring threads take the same
        branches of the distance solves); 2: the same for j < order_count[0] alone. The lean
        "afm" kernel (the warm solves alone, a fraction of the registers) appends the points
        where a solve did not converge or had no start to ``todo`` (todo_count[0] of them)
        instead of writing them: the full kernel takes them next (ordered = 2)."""
        i = wp.tid()
        if ordered == 2:
            if i >= order_count[0]:
                return
        if ordered != 0:
            i = order[i]
        p = points[i]
        dg = wp.length(prm.goal - p)
        vt = target_velocity(p, dg, prm)
        bad = int(0)
        if count > 0:
            vt, bad = wp.static(local_terms)(p, rows, count, prm, vt, dg, st)
        if wp.static(lean):
            if bad > 0:
                todo[wp.atomic_add(todo_count, 0, 1)] = i
                return
        v_out[i] = vt
        bad_out[i] = bad

    return eval_local


eval_velocity_ifds = _eval_local(False)
eval_velocity_afm = _eval_local(True)
eval_velocity_afm_warm = _eval_local(True, True)
_WARM = {None: eval_velocity_afm_warm}


def afm_warm_kernel(registers: int | None = None):
    """eval_velocity_afm_warm compiled with at most ``registers`` registers per thread on CUDA
    (None: the compiler's choice); one kernel per cap, on first use."""
    if registers not in _WARM:
        _WARM[registers] = _eval_local(True, True, registers)
    return _WARM[registers]


UNROLL_TERMS = 8  # scenes of up to this many obstacles (no culling) get the unrolled kernels
_COMBINE = {}  # n -> combine_n


def _static_combine(n: int):
    """combine_local for exactly n terms, every index static (the terms stay in registers);
    one function per n."""
    if n in _COMBINE:
        return _COMBINE[n]

    @wp.func
    def combine_n(vx: vec_terms, vy: vec_terms, vz: vec_terms, ve: vec_terms, far: wp.vec4) -> wp.vec3:
        # m is compared, never used as an index
        m = int(0)
        em = ve[0]
        for s in range(1, wp.static(n)):
            if ve[s] < em:
                em = ve[s]
                m = s
        if em <= 0.0 or (wp.static(n == 1) and far[0] == 0.0):
            vm = wp.vec3(vx[0], vy[0], vz[0])
            for s in range(1, wp.static(n)):
                if s == m:
                    vm = wp.vec3(vx[s], vy[s], vz[s])
            return vm
        ws = vec_terms()
        for s in range(wp.static(n)):
            ws[s] = wp.where(s == m, 1.0, em / ve[s])
        for s in range(wp.static(n)):
            for j in range(wp.static(n)):
                if wp.static(j > s):
                    if s != m and j != m:
                        r = 1.0 / (ve[j] + ve[s])
                        ws[s] = ws[s] * ((ve[j] + em) * r)
                        ws[j] = ws[j] * ((ve[s] + em) * r)
        xm = float(0.0)
        if far[0] > 0.0:
            xm = far_log(em, far)
        num = wp.vec3(0.0, 0.0, 0.0)
        den = float(0.0)
        for s in range(wp.static(n)):
            w = ws[s]
            if far[0] > 0.0 and s != m:
                w = w * wp.exp(-wp.clamp(far_log(ve[s], far) - xm, -LOG_POWER_CAP, LOG_POWER_CAP))
            num = num + wp.vec3(vx[s], vy[s], vz[s]) * w
            den = den + w
        return num / den

    _COMBINE[n] = combine_n
    return combine_n


_TABLE_TERMS = {}  # (terms, ellipsoid mask) -> function


def table_ifds_terms(terms: int, ellipsoids: int = 0):
    """A function (p, tab, prm, vt, dg) -> v_d at p (m/s) over the first ``terms`` obstacles of
    an obstacle_table, every loop unrolled (local_ifds_terms's arithmetic, row order); the
    obstacles whose bit is set in the mask ``ellipsoids`` (bit s: row s) are ellipsoids whose
    terms compile without the general exponent code. Shared by the unrolled field kernel and
    the stepped tracer's step_light."""
    key = (int(terms), int(ellipsoids))
    if not 1 <= key[0] <= LOCAL_TERMS:
        raise ValueError(f"terms must be in 1..{LOCAL_TERMS}, got {terms}")
    if not 0 <= key[1] < (1 << key[0]):
        raise ValueError(f"ellipsoids must be a mask of {key[0]} bits, got {ellipsoids}")
    if key in _TABLE_TERMS:
        return _TABLE_TERMS[key]
    n, mask = key
    combine_n = _static_combine(n)

    @wp.func
    def table_terms(p: wp.vec3, tab: obstacle_table, prm: FieldParams, vt: wp.vec3, dg: float) -> wp.vec3:
        vx = vec_terms()
        vy = vec_terms()
        vz = vec_terms()
        ve = vec_terms()
        for s in range(wp.static(n)):
            o = table_obstacle(tab, s)
            t = wp.vec4()
            if wp.static((mask >> s) & 1 == 1):
                g, gn = ellipsoid_gamma_grad(o, p)
                t = ifds_term_at(o, p, g, gn, vt, dg, prm)
            else:
                t = ifds_term(o, p, vt, dg, prm)
            vx[s] = t[0]
            vy[s] = t[1]
            vz[s] = t[2]
            ve[s] = t[3]
        return combine_n(vx, vy, vz, ve, wp.vec4(0.0, 0.0, 0.0, 0.0))

    _TABLE_TERMS[key] = table_terms
    return table_terms


_UNROLLED = {}  # (terms, culled, ellipsoid mask) -> kernel


def ifds_unrolled_kernel(terms: int, culled: bool, ellipsoids: int = 0):
    """eval_velocity_ifds with the number of terms fixed at compile time (1..LOCAL_TERMS): every
    loop unrolled, so that the terms and weights stay in registers on a GPU (a loop over a
    run-time count indexes the thread's arrays, which then live in local memory). Without
    culling the obstacles come from ``tab`` (obstacle_table, a kernel argument; table_ifds_terms,
    ``ellipsoids`` its mask of ellipsoid rows); culled, from ``rows``. One small module per
    (terms, culled, ellipsoids), compiled on first use; the arithmetic is eval_velocity_ifds's.
    afm.Field's default for up to 8 obstacles without culling. Table 1 (7 terms, 4
    ellipsoids), 10⁷ points, H100: 0.64 ms launch + sync (1.1e11 pair-evals/s, 84 registers,
    no local memory) against the loop kernel's 3.71 ms; culled to 16 of 128 obstacles about
    as fast as the loops (2.32 against 2.40 ms for 10⁶ points, H100); on the CPU at 7 terms
    1.3× the loop kernel (one thread)."""
    key = (int(terms), bool(culled), int(ellipsoids))
    if not 1 <= key[0] <= LOCAL_TERMS:
        raise ValueError(f"terms must be in 1..{LOCAL_TERMS}, got {terms}")
    if culled and key[2] != 0:
        raise ValueError(f"a culled kernel takes no ellipsoid mask, got {ellipsoids}")
    if key in _UNROLLED:
        return _UNROLLED[key]
    n = key[0]
    combine_n = _static_combine(n)
    table_terms = None if culled else table_ifds_terms(n, key[2])

    @wp.kernel(**own_module())
    def eval_unrolled(
        points: wp.array(dtype=wp.vec3),
        rows: wp.array(dtype=obstacle_row),
        tab: obstacle_table,
        count: int,
        prm: FieldParams,
        v_out: wp.array(dtype=wp.vec3),
        bad_out: wp.array(dtype=wp.int32),
    ):
        i = wp.tid()
        p = points[i]
        dg = wp.length(prm.goal - p)
        vt = target_velocity(p, dg, prm)
        bad_out[i] = 0
        if count == 0:
            v_out[i] = vt
            return
        if wp.static(culled):
            sel, far, rest = nearest_obstacles(rows, count, p, n, prm)
            vx = vec_terms()
            vy = vec_terms()
            vz = vec_terms()
            ve = vec_terms()
            for s in range(wp.static(n)):
                t = ifds_term(load_obstacle(rows, sel[s]), p, vt, dg, prm)
                vx[s] = t[0]
                vy[s] = t[1]
                vz[s] = t[2]
                ve[s] = t[3]
            v_out[i] = combine_n(vx, vy, vz, ve, far)
        else:
            v_out[i] = wp.static(table_terms)(p, tab, prm, vt, dg)

    _UNROLLED[key] = eval_unrolled
    return eval_unrolled
