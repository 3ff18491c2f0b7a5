"""Superquadric geometry on the device: Γ, ∇Γ, the parametric surface and the closest point.

All lengths in metres, in the obstacle's local frame (origin at its centre) unless said.
The specification is docs/method.md §1–2; the float64 reference is afm/reference.py.
An obstacle is one row of a float32 array (K, 10): centre, semi-axes, exponents, taper.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})  # no adjoints: forward-only kernels compile faster

COL_CX = 0  # centre x (m); y, z follow
COL_A = 3  # semi-axis a (m); b, c follow
COL_D = 6  # exponent d; e, f follow
COL_K = 9  # taper k (dimensionless), 0 but for truncated cones
OBSTACLE_COLUMNS = 10  # floats per obstacle row

POW_FLOOR = 1.0e-20  # |x| floor under a negative power (derivative of spow at 0)
ZETA_FLOOR = 1.0e-6  # |ζ| floor in ∂Γ/∂ζ for exponents 2p < 1 (docs/method.md §5)
R_FLOOR = 1.0e-12  # floor of the profile radius in chart S's derivative
GN_ITERATIONS = 40  # Gauss-Newton iterations per chart
GN_BACKTRACK = 12  # step halvings tried per iteration (stops past the best)
GN_DAMPING = 1.0e-4  # Levenberg damping, relative to trace(JᵀJ): tames zero columns at poles
GN_DAMPING_ABS = 1.0e-20  # absolute damping (m²), against 0/0 at a degenerate point
GN_POLISH = 2  # gradient-driven Newton steps after the line-searched ones
GN_POLISH_SLACK = 1.0e-6  # a polish step may lengthen D*² by this fraction (float32 noise)
GN_POLISH_MOVE = 1.0e-2  # and move Q* by at most this × L
GN_FD_STEP = 1.0e-3  # step (rad or 1) of the finite-difference curvature
GN_MAX_TURN = 0.5  # largest azimuth step per iteration (rad)
GN_STEP_TOL = 1.0e-6  # stop when Q moves less than this × L (L = largest semi-axis)
GN_COS_TOL = 1.0e-3  # converged when |cos(residual, tangent)| ≤ this for both tangents
GN_RESIDUAL_TOL = 1.0e-4  # or when the distance is below this × L
GN_PROBE = 1.0e-3  # probe step, as a fraction of the chart interval, of the local-minimum test
GN_PROBE_GAIN = 1.0e-6  # a probe must shorten D*² by this fraction to reject the point
NORMAL_EPS = 1.0e-6  # below this × L the normal is taken from ∇Γ(Q*)
TANGENT_EPS = 1.0e-6  # below this × L the tangent f_u counts as zero
CUSP_GUARD = 1.0e-4  # |w| floor on a cone's sheet: the cusp itself has no tangent
SAMPLES_U = 4  # azimuths u0 + jπ/2 of the starting sample
SAMPLES_S = 13  # values of w in chart S of the starting sample (odd: w = 0 included)
SAMPLES_P = 7  # values of v in chart P of the starting sample
HALF_PI = 1.5707963267948966
PI = 3.141592653589793

CHART_P = wp.constant(0)  # polar chart: r = cos v, ζ = spow(sin v, 1/f)
CHART_S = wp.constant(1)  # side chart: ζ = w, r = sqrt(1 - |w|^(2f))

STATUS_CONVERGED = wp.constant(0)
STATUS_NOT_CONVERGED = wp.constant(1)


@wp.struct
class Superquadric:
    """One obstacle: centre (m), semi-axes (m), exponents, taper."""

    center: wp.vec3
    axes: wp.vec3
    exps: wp.vec3
    taper: float
    size: float  # largest semi-axis (m), the length scale of tolerances
    bound: float  # radius (m) of a sphere about the centre that holds the obstacle


@wp.func
def load_obstacle(rows: wp.array2d(dtype=float), k: int) -> Superquadric:
    """Read obstacle row k of a (K, 10) array."""
    o = Superquadric()
    o.center = wp.vec3(rows[k, 0], rows[k, 1], rows[k, 2])
    o.axes = wp.vec3(rows[k, 3], rows[k, 4], rows[k, 5])
    o.exps = wp.vec3(rows[k, 6], rows[k, 7], rows[k, 8])
    o.taper = rows[k, 9]
    o.size = wp.max(o.axes[0], wp.max(o.axes[1], o.axes[2]))
    sm = wp.max(1.0, 1.0 + o.taper)
    o.bound = wp.sqrt((o.axes[0] * sm) * (o.axes[0] * sm) + (o.axes[1] * sm) * (o.axes[1] * sm) + o.axes[2] * o.axes[2])
    return o


@wp.func
def spow(x: float, p: float) -> float:
    """sign(x)|x|^p, 0 at x = 0; exact for p = 1."""
    if p == 1.0:
        return x
    ax = wp.abs(x)
    if ax == 0.0:
        return 0.0
    r = wp.pow(ax, p)
    if x < 0.0:
        return -r
    return r


@wp.func
def apow(x: float, p: float) -> float:
    """|x|^p with 0^p = 0 for p > 0; exact for p = 1 and 2."""
    ax = wp.abs(x)
    if p == 1.0:
        return ax
    if p == 2.0:
        return ax * ax
    if ax == 0.0:
        return 0.0
    return wp.pow(ax, p)


@wp.func
def dspow(x: float, p: float) -> float:
    """d/dx spow(x, p) = p|x|^(p-1), |x| floored where p < 1."""
    if p == 1.0:
        return 1.0
    ax = wp.abs(x)
    if p < 1.0:
        ax = wp.max(ax, POW_FLOOR)
    return p * wp.pow(ax, p - 1.0)


@wp.func
def taper_scale(o: Superquadric, zeta: float) -> float:
    """s(ζ) = 1 + k min(|ζ|, 1): the cross-section scale; constant beyond the caps."""
    return 1.0 + o.taper * wp.min(wp.abs(zeta), 1.0)


@wp.func
def ipow(ax: float, p: float) -> float:
    """ax^p for ax >= 0, p > 0: products for integer p up to 64 (no transcendentals)."""
    if p == 2.0:
        return ax * ax
    pi = int(p)
    if float(pi) == p and pi <= 64:
        r = float(1.0)
        b = ax
        e = pi
        while e > 0:
            if (e & 1) == 1:
                r = r * b
            b = b * b
            e = e >> 1
        return r
    if ax == 0.0:
        return 0.0
    return wp.pow(ax, p)


@wp.func
def term_and_slope(x: float, p2: float):
    """|x|^p2 and its derivative (docs/method.md §5 (3)), sharing one power."""
    ax = wp.abs(x)
    t = ipow(ax, p2)
    d = float(0.0)
    if x != 0.0:
        if p2 >= 1.0:
            d = p2 * t / x
        else:
            d = p2 * wp.pow(wp.max(ax, ZETA_FLOOR), p2 - 1.0)
            if x < 0.0:
                d = -d
    return t, d


@wp.func
def gamma_grad(o: Superquadric, p: wp.vec3):
    """Γ and ∇Γ (1/m) at world point p in one pass (the "ifds" hot path)."""
    q = p - o.center
    c = o.axes[2]
    zeta = q[2] / c
    s = taper_scale(o, zeta)
    ax = o.axes[0] * s
    ay = o.axes[1] * s
    xi = q[0] / ax
    yi = q[1] / ay
    tx, dx = term_and_slope(xi, 2.0 * o.exps[0])
    ty, dy = term_and_slope(yi, 2.0 * o.exps[1])
    tz, dz = term_and_slope(zeta, 2.0 * o.exps[2])
    sz = 0.0
    if zeta > 0.0 and zeta < 1.0:
        sz = o.taper / c
    elif zeta < 0.0 and zeta > -1.0:
        sz = -o.taper / c
    gz = dz / c
    if sz != 0.0:
        gz = gz - (dx * xi + dy * yi) * sz / s
    return tx + ty + tz, wp.vec3(dx / ax, dy / ay, gz)


@wp.func
def gamma(o: Superquadric, p: wp.vec3) -> float:
    """Γ at world point p (docs/method.md §1): < 1 inside, 1 on the surface."""
    q = p - o.center
    zeta = q[2] / o.axes[2]
    s = taper_scale(o, zeta)
    return (
        ipow(wp.abs(q[0] / (o.axes[0] * s)), 2.0 * o.exps[0])
        + ipow(wp.abs(q[1] / (o.axes[1] * s)), 2.0 * o.exps[1])
        + ipow(wp.abs(zeta), 2.0 * o.exps[2])
    )


@wp.func
def grad_gamma(o: Superquadric, p: wp.vec3) -> wp.vec3:
    """∇Γ at world point p (1/m)."""
    g, n = gamma_grad(o, p)
    return n


@wp.func
def profile(o: Superquadric, t: float, chart: int):
    """Meridian point (r, ζ) and its derivatives (dr/dt, dζ/dt) in a chart."""
    f = o.exps[2]
    if chart == CHART_P:
        sv = wp.sin(t)
        r = wp.cos(t)
        return r, spow(sv, 1.0 / f), -sv, dspow(sv, 1.0 / f) * r
    g = apow(t, 2.0 * f)
    r = wp.sqrt(wp.max(1.0 - g, 0.0))
    dr = 0.0
    if t != 0.0:
        dr = -f * g / (t * wp.max(r, R_FLOOR))  # -f |w|^(2f-1) sign(w) / r
    return r, t, dr, 1.0


@wp.func
def surface(o: Superquadric, u: float, t: float, chart: int):
    """Local surface point Q(u, t) and its tangents ∂Q/∂u, ∂Q/∂t (m, m/rad)."""
    r, zeta, dr, dzeta = profile(o, t, chart)
    s = taper_scale(o, zeta)
    ds = 0.0
    if zeta > 0.0:
        ds = o.taper * dzeta
    elif zeta < 0.0:
        ds = -o.taper * dzeta
    cu = wp.cos(u)
    su = wp.sin(u)
    ex = 1.0 / o.exps[0]
    ey = 1.0 / o.exps[1]
    px = r * cu
    py = r * su
    gx = spow(px, ex)
    gy = spow(py, ey)
    dgx = dspow(px, ex)
    dgy = dspow(py, ey)
    a = o.axes[0]
    b = o.axes[1]
    c = o.axes[2]
    q = wp.vec3(a * s * gx, b * s * gy, c * zeta)
    qu = wp.vec3(-a * s * dgx * r * su, b * s * dgy * r * cu, 0.0)
    qt = wp.vec3(a * (ds * gx + s * dgx * cu * dr), b * (ds * gy + s * dgy * su * dr), c * dzeta)
    return q, qu, qt


@wp.func
def surface_point(o: Superquadric, u: float, t: float, chart: int) -> wp.vec3:
    """Local surface point only (cheaper: no derivatives beyond the profile's)."""
    r, zeta, dr, dzeta = profile(o, t, chart)
    s = taper_scale(o, zeta)
    return wp.vec3(
        o.axes[0] * s * spow(r * wp.cos(u), 1.0 / o.exps[0]),
        o.axes[1] * s * spow(r * wp.sin(u), 1.0 / o.exps[1]),
        o.axes[2] * zeta,
    )


@wp.func
def chart_bounds(chart: int):
    """Interval of the meridian parameter t in a chart."""
    if chart == CHART_P:
        return -HALF_PI, HALF_PI
    return -1.0, 1.0


@wp.func
def chart_sample(chart: int, i: int) -> float:
    """The i-th meridian value of the starting sample of a chart.

    Chart S is sampled more finely near w = 0, where cones with f < 1/2 have a cusp.
    """
    if chart == CHART_P:
        return -HALF_PI + 2.0 * HALF_PI * float(i) / float(SAMPLES_P - 1)
    j = i - (SAMPLES_S - 1) / 2
    a = float(wp.abs(j)) / float((SAMPLES_S - 1) / 2)
    w = a * a * (3.0 - 2.0 * a) * 0.5 + 0.5 * a * a * a  # denser near 0, reaches 1
    if j < 0:
        return -w
    return w


@wp.func
def newton_step(o: Superquadric, u: float, t: float, chart: int, hi: float, qu: wp.vec3, qt: wp.vec3, res: wp.vec3):
    """The damped Newton step (du, dt) for |Q(u, t) - x|², x = Q - res (local, m)."""
    a11 = wp.dot(qu, qu)
    a12 = wp.dot(qu, qt)
    a22 = wp.dot(qt, qt)
    g1 = wp.dot(qu, res)
    g2 = wp.dot(qt, res)
    damp = GN_DAMPING * (a11 + a22) + GN_DAMPING_ABS
    # curvature term Σ r_i ∇²Q_i by forward differences of the tangents: far points
    # (large residuals) make plain Gauss-Newton overshoot by (radius + D*)/radius
    hs = GN_FD_STEP
    if t + hs > hi:
        hs = -hs
    q1, qu1, qt1 = surface(o, u + GN_FD_STEP, t, chart)
    q2, qu2, qt2 = surface(o, u, t + hs, chart)
    c11 = wp.dot(res, qu1 - qu) / GN_FD_STEP
    c12 = wp.dot(res, qt1 - qt) / GN_FD_STEP
    c22 = wp.dot(res, qt2 - qt) / hs
    b11 = a11 + c11 + damp
    b22 = a22 + c22 + damp
    b12 = a12 + c12
    det = b11 * b22 - b12 * b12
    if b11 > 0.0 and det > 0.0:
        a12 = b12
    else:
        b11 = a11 + damp  # not convex here: plain Gauss-Newton
        b22 = a22 + damp
    det = b11 * b22 - a12 * a12
    du = -(b22 * g1 - a12 * g2) / det
    dt = -(b11 * g2 - a12 * g1) / det
    return du, dt


@wp.func
def gauss_newton(o: Superquadric, x: wp.vec3, u0: float, t0: float, chart: int):
    """Minimise |Q(u, t) - x|² from (u0, t0) in a chart; x local (m).

    Returns u, t, the squared distance (m²) and a converged flag (1/0).
    """
    lo, hi = chart_bounds(chart)
    if chart == CHART_S and o.exps[2] < 0.5:
        # the two sheets of a cone meet in a cusp at w = 0: stay on the starting sheet
        if t0 > 0.0:
            lo = CUSP_GUARD
        elif t0 < 0.0:
            hi = -CUSP_GUARD
    u = u0
    t = t0
    q, qu, qt = surface(o, u, t, chart)
    res = q - x
    d2 = wp.dot(res, res)
    tol = GN_STEP_TOL * o.size
    for it in range(GN_ITERATIONS):
        du, dt = newton_step(o, u, t, chart, hi, qu, qt, res)
        du = wp.clamp(du, -GN_MAX_TURN, GN_MAX_TURN)
        # line search: the best of the steps 1, 1/2, ..., 1/2^(GN_BACKTRACK-1); large residuals
        # make the Gauss-Newton step overshoot by up to (curvature radius + D*)/radius
        alpha = float(1.0)
        accepted = int(0)
        best_d2 = d2
        best_u = u
        best_t = t
        best_q = q
        for j in range(GN_BACKTRACK):
            un = u + alpha * du
            tn = t + alpha * dt
            if chart == CHART_P:
                # the polar chart continues through a pole with the azimuth turned by π
                if tn > hi:
                    tn = 2.0 * hi - tn
                    un = un + PI
                elif tn < lo:
                    tn = 2.0 * lo - tn
                    un = un + PI
            tn = wp.clamp(tn, lo, hi)
            qn = surface_point(o, un, tn, chart)
            rn = qn - x
            d2n = wp.dot(rn, rn)
            if d2n < best_d2:
                accepted = 1
                best_d2 = d2n
                best_u = un
                best_t = tn
                best_q = qn
            elif accepted == 1:
                break  # past the best step
            alpha = alpha * 0.5
        move = wp.length(best_q - q)
        u = best_u
        t = best_t
        if accepted == 0:
            break
        q, qu, qt = surface(o, u, t, chart)
        res = q - x
        d2 = wp.dot(res, res)
        if move < tol:
            break
    # polish: float32 resolves d2 only to ~1e-7 relative, which leaves Q* ~1e-3 m loose at
    # metre distances; plain Newton steps driven by the gradient Jᵀr (accurate to ~1e-7)
    # tighten it, kept only where they move Q* a little and do not lengthen the residual
    for it in range(GN_POLISH):
        du, dt = newton_step(o, u, t, chart, hi, qu, qt, res)
        un = u + wp.clamp(du, -GN_MAX_TURN, GN_MAX_TURN)
        tn = wp.clamp(t + dt, lo, hi)
        qn, qun, qtn = surface(o, un, tn, chart)
        rn = qn - x
        d2n = wp.dot(rn, rn)
        if d2n <= d2 * (1.0 + GN_POLISH_SLACK) and wp.length(qn - q) <= GN_POLISH_MOVE * o.size:
            u = un
            t = tn
            q = qn
            qu = qun
            qt = qtn
            res = rn
            d2 = wp.min(d2, d2n)
    # convergence: residual normal to both tangents, or tiny
    dist = wp.sqrt(d2)
    ok = int(0)
    if dist <= GN_RESIDUAL_TOL * o.size:
        ok = 1
    else:
        cu = wp.abs(wp.dot(qu, res)) <= GN_COS_TOL * wp.length(qu) * dist
        ct = wp.abs(wp.dot(qt, res)) <= GN_COS_TOL * wp.length(qt) * dist
        if cu and ct:
            ok = 1
        else:
            # edges and cusps (cylinder rims, cone bases) have no smooth stationary point:
            # accept a point that no probe step in u or t improves
            lo_t, hi_t = chart_bounds(chart)
            h = GN_PROBE * (hi_t - lo_t)
            ok = 1
            for j in range(4):
                du = 0.0
                dt = 0.0
                if j == 0:
                    du = h
                elif j == 1:
                    du = -h
                elif j == 2:
                    dt = h
                else:
                    dt = -h
                rp = surface_point(o, u + du, wp.clamp(t + dt, lo_t, hi_t), chart) - x
                if wp.dot(rp, rp) < d2 * (1.0 - GN_PROBE_GAIN):
                    ok = 0
    return u, t, d2, ok


@wp.func
def start_azimuth(o: Superquadric, x: wp.vec3) -> float:
    """Azimuth u0 of the point x (local) on its horizontal superellipse."""
    zeta = x[2] / o.axes[2]
    s = taper_scale(o, zeta)
    return wp.atan2(spow(x[1] / (o.axes[1] * s), o.exps[1]), spow(x[0] / (o.axes[0] * s), o.exps[0]))


@wp.func
def best_sample(o: Superquadric, x: wp.vec3, u0: float, chart: int):
    """Best (u, t) of the starting sample of a chart for local point x."""
    n = SAMPLES_S
    if chart == CHART_P:
        n = SAMPLES_P
    best = float(1.0e30)
    bu = u0
    bt = float(0.0)
    for j in range(SAMPLES_U):
        u = u0 + float(j) * HALF_PI
        for i in range(n):
            t = chart_sample(chart, i)
            if j > 0 and chart == CHART_P and (i == 0 or i == n - 1):
                continue  # a pole is one point: keep the azimuth u0 there
            if chart == CHART_S and 2 * i == n - 1 and o.exps[2] < 0.5:
                continue  # a cone's cusp w = 0: chart P covers it; start chart S on a sheet
            d = surface_point(o, u, t, chart) - x
            d2 = wp.dot(d, d)
            if d2 < best:
                best = d2
                bu = u
                bt = t
    return bu, bt


@wp.struct
class Closest:
    """Closest surface point of one (point, obstacle) pair (world frame, m)."""

    q: wp.vec3  # closest surface point Q*
    dist: float  # D* = |x - Q*| (m)
    sdist: float  # +D* outside, -D* inside
    normal: wp.vec3  # unit outward normal
    fu: wp.vec3  # tangent ∂Q/∂u at Q* (m/rad), horizontal
    u: float  # azimuth of Q*
    t: float  # meridian parameter of Q* in its chart
    chart: int  # chart of Q*
    status: int  # STATUS_CONVERGED or STATUS_NOT_CONVERGED


@wp.func
def finish_closest(o: Superquadric, xw: wp.vec3, u: float, t: float, chart: int, d2: float, ok: int) -> Closest:
    """Fill a Closest record from a chart solution."""
    x = xw - o.center
    q, qu, qt = surface(o, u, t, chart)
    c = Closest()
    c.q = q + o.center
    c.dist = wp.sqrt(d2)
    c.u = u
    c.t = t
    c.chart = chart
    c.fu = qu
    inside = gamma(o, xw) < 1.0
    c.sdist = c.dist
    if inside:
        c.sdist = -c.dist
    if c.dist > NORMAL_EPS * o.size:
        c.normal = (x - q) / c.dist
        if inside:
            c.normal = -c.normal
    else:
        g = grad_gamma(o, c.q)
        gl = wp.length(g)
        if gl > 0.0:
            c.normal = g / gl
        else:
            c.normal = wp.vec3(0.0, 0.0, 1.0)
    c.status = STATUS_NOT_CONVERGED
    if ok == 1:
        c.status = STATUS_CONVERGED
    return c


@wp.func
def closest_point(o: Superquadric, xw: wp.vec3) -> Closest:
    """Closest surface point to world point xw: Gauss-Newton in both charts from a sample."""
    x = xw - o.center
    u0 = start_azimuth(o, x)
    us, ts = best_sample(o, x, u0, CHART_S)
    up, tp = best_sample(o, x, u0, CHART_P)
    u1, t1, d1, ok1 = gauss_newton(o, x, us, ts, CHART_S)
    u2, t2, d2, ok2 = gauss_newton(o, x, up, tp, CHART_P)
    if d1 <= d2:
        return finish_closest(o, xw, u1, t1, CHART_S, d1, ok1)
    return finish_closest(o, xw, u2, t2, CHART_P, d2, ok2)


@wp.func
def closest_point_warm(o: Superquadric, xw: wp.vec3, u0: float, t0: float, chart: int) -> Closest:
    """Closest point from a previous answer (u0, t0, chart): one chart, no sample."""
    x = xw - o.center
    u, t, d2, ok = gauss_newton(o, x, u0, t0, chart)
    return finish_closest(o, xw, u, t, chart, d2, ok)


@wp.kernel
def find_closest(
    points: wp.array(dtype=wp.vec3),
    rows: wp.array2d(dtype=float),
    q_out: wp.array2d(dtype=wp.vec3),
    dist_out: wp.array2d(dtype=float),
    signed_out: wp.array2d(dtype=float),
    normal_out: wp.array2d(dtype=wp.vec3),
    fu_out: wp.array2d(dtype=wp.vec3),
    status_out: wp.array2d(dtype=wp.int32),
):
    """Closest point, distance, normal, tangent and status for every (point, obstacle)."""
    i, k = wp.tid()
    o = load_obstacle(rows, k)
    c = closest_point(o, points[i])
    q_out[i, k] = c.q
    dist_out[i, k] = c.dist
    signed_out[i, k] = c.sdist
    normal_out[i, k] = c.normal
    fu_out[i, k] = c.fu
    status_out[i, k] = c.status
