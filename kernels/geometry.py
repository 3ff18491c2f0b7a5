"""Superquadric geometry on the device: Γ, ∇Γ, the parametric surface and the closest point.

All lengths in metres, in the obstacle's local frame (origin at its centre) unless said.
The specification is docs/method.md §1–2; the float64 reference is afm/reference.py.
An obstacle is one obstacle_row (10 floats: centre, semi-axes, exponents, taper); the
kernels take an array of them.
"""

import math

import warp as wp

from .options import PLAIN

wp.set_module_options(PLAIN)

COL_CX = 0  # centre x (m); y, z follow
COL_A = 3  # semi-axis a (m); b, c follow
COL_D = 6  # exponent d; e, f follow
COL_K = 9  # taper k (dimensionless), 0 but for truncated cones
OBSTACLE_COLUMNS = 10  # floats per obstacle row
# one obstacle row on the device: a contiguous array of these is read at fixed offsets from one
# address per obstacle (a 2-D float array's run-time strides cost address arithmetic per column)
obstacle_row = wp.types.vector(length=OBSTACLE_COLUMNS, dtype=float)

POW_FLOOR = 1.0e-20  # |x| floor under a negative power (derivative of spow at 0)
ZETA_FLOOR = 1.0e-6  # |ζ| floor in ∂Γ/∂ζ for exponents 2p < 1 (docs/method.md §5)
R_FLOOR = 1.0e-12  # floor of the profile radius in chart S's derivative
GN_ITERATIONS = 40  # Gauss-Newton iterations per chart
GN_BACKTRACK = 12  # step halvings tried per iteration (stops past the best)
GN_DAMPING = 1.0e-4  # Levenberg damping: the azimuth by trace(JᵀJ) (tames its zero column at poles), the meridian by its own
GN_DAMPING_WIDE = 1.0e-2  # the held polish step is solved afresh where GN_DAMPING·|∂Q/∂t|² exceeds this × |∂Q/∂u|²
GN_DAMPING_ABS = 1.0e-20  # absolute damping (m²), against 0/0 at a degenerate point
GN_POLISH = 2  # gradient-driven Newton steps after the line-searched ones
GN_POLISH_SLACK = 1.0e-6  # a polish step may lengthen D*² by this fraction (float32 noise)
GN_POLISH_MOVE = 1.0e-2  # and move Q* by at most this × L
GN_POLISH_NEAR = 1.0e-1  # a converged iteration is polished once where D* < this × L
GN_FD_STEP = 1.0e-3  # step (rad or 1) of the finite-difference curvature
GN_MAX_TURN = 0.5  # largest azimuth step per iteration (rad); a longer step is shortened whole
GN_STEP_TOL = 1.0e-6  # stop when Q moves less than this × L (L = largest semi-axis)
GN_COS_TOL = 1.0e-3  # converged when |cos(residual, tangent)| ≤ this for both tangents
GN_RESIDUAL_TOL = 1.0e-4  # or when the distance is below this × L
GN_PROBE = 1.0e-3  # probe step, as a fraction of the chart interval, of the local-minimum test
GN_PROBE_GAIN = 1.0e-6  # a probe must shorten D*² by this fraction to reject the point
GN_QUICK_STEP = 1.0e-2  # warm solves: a full step shorter than this × L is taken at once
GN_QUICK_DONE = 1.0e-3  # warm solves: an accepted step shorter than this × L ends the iteration
GN_UNRESOLVED = 1.0e-6  # a step predicted to shorten D*² by less than this fraction (8 float32 ulps) is a polish step
POLE_ZONE = 1.0e-3  # a Gauss-Newton answer within this (of the chart's interval) of its end: at a pole
POLE_PROBE = 2.0e-2  # the pole's probes lie this far (of the chart's interval) from it
POLE_PROBE_R = math.sin(POLE_PROBE * math.pi)  # chart P's probe radius r; chart S probes there too
TIP_ZONE = 1.0e-2  # an answer nearer a lobe's tip than this × the section's half-width: at the tip
TIP_PROBE = 0.2  # the tip's probes lie this far (× D*) from it on both flanks
TIP_PROBE_W = 2.0e-2  # and this far (× the half-width across the tip)
NORMAL_EPS = 1.0e-6  # below this × L the normal is taken from ∇Γ(Q*)
TANGENT_EPS = 1.0e-6  # below this × L the tangent f_u counts as zero
CUSP_GUARD = 1.0e-4  # |w| floor on a cone's sheet: the cusp itself has no tangent
CUSP_RIM = 1.0e-2  # |ζ| of a cusped cone's answer on its rim (the crease ζ = 0)
CUSP_APEX = 0.98  # |ζ| of an answer at its apex
CUSP_RETRY_W = 0.5  # a rim answer is solved again from w = ±this on the point's side
CUSP_RETRY_APEX_W = 0.9  # an apex answer from ζ = ±this (chart P)
SAMPLES_U = 4  # azimuths u0 + jπ/2 of the starting sample (elliptic sections)
SAMPLES_U_WIDE = 16  # azimuths u0 + 2πj/16 of other sections' starting sample
COS_U_WIDE = math.cos(2.0 * math.pi / SAMPLES_U_WIDE)  # cos, sin of its azimuth step
SIN_U_WIDE = math.sin(2.0 * math.pi / SAMPLES_U_WIDE)
SAMPLES_S = 13  # values of w in chart S of the starting sample (odd: w = 0 included)
SAMPLES_P = 7  # values of v in chart P of the starting sample
HALF_PI = 1.5707963267948966
PI = 3.141592653589793

MERIDIAN_ITERATIONS = 30  # safeguarded 1-D Newton iterations per chart (surfaces of revolution)
MERIDIAN_T_TOL = 1.0e-6  # stop when the step or the bracket is below this (rad or 1)
MERIDIAN_R_FLOOR = 1.0e-6  # floor of r in the chart-S profile derivatives (poles)
REV_V = 0.35  # rad: for f > 1 chart P covers the caps |v| ≥ REV_V, chart S the side
REV_SIN_V = 0.34289780745545134
REV_COS_V = 0.9393727128473789
REV_SAMPLES_P = SAMPLES_S  # f ≤ 1: samples of the height w = ζ (chart S's starting sample)
REV_SAMPLES_S = 9  # f > 1: samples of w over the side (odd: w = 0 included)
REV_SAMPLES_CAP = 3  # f > 1: samples of v per cap, REV_V excluded, the pole included
REV_STEP_CAP = 0.4069321089316322  # their spacing (rad)
REV_SIN_STEP_CAP = 0.3957938297719308
REV_COS_STEP_CAP = 0.9183393949485494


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
    inv_axes: wp.vec3  # 1 / semi-axes (1/m)


@wp.func
def load_obstacle(rows: wp.array(dtype=obstacle_row), k: int) -> Superquadric:
    """Read obstacle k of an array of rows."""
    r = rows[k]
    o = Superquadric()
    o.center = wp.vec3(r[0], r[1], r[2])
    o.axes = wp.vec3(r[3], r[4], r[5])
    o.exps = wp.vec3(r[6], r[7], r[8])
    o.taper = r[9]
    o.inv_axes = wp.vec3(1.0 / o.axes[0], 1.0 / o.axes[1], 1.0 / o.axes[2])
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
    """|x|^p2 and its derivative (docs/method.md §5 (3)), sharing one power; integer p2 ≤ 64
    by products, no division."""
    ax = wp.abs(x)
    if p2 == 2.0:
        return ax * ax, 2.0 * x
    t = float(0.0)
    d = float(0.0)
    pi = int(p2)
    if float(pi) == p2 and pi >= 1 and pi <= 64:
        s1 = ipow(ax, p2 - 1.0)  # |x|^(p2-1), 1 for p2 = 1
        t = s1 * ax
        if x > 0.0:
            d = p2 * s1
        elif x < 0.0:
            d = -p2 * s1
        return t, d
    t = ipow(ax, p2)
    if x != 0.0:
        if p2 >= 1.0 or ax >= ZETA_FLOOR:
            d = p2 * t / x
        else:
            d = p2 * wp.pow(ZETA_FLOOR, p2 - 1.0)
            if x < 0.0:
                d = -d
    return t, d


@wp.func
def is_ellipsoid(o: Superquadric) -> bool:
    """d = e = f = 1, no taper."""
    return o.exps[0] == 1.0 and o.exps[1] == 1.0 and o.exps[2] == 1.0 and o.taper == 0.0


@wp.func
def ellipsoid_gamma_grad(o: Superquadric, p: wp.vec3):
    """gamma_grad of an ellipsoid (is_ellipsoid): Γ = |x|², ∇Γ = 2 x / axes, x = (p - c) / axes."""
    x = wp.cw_mul(p - o.center, o.inv_axes)
    return wp.dot(x, x), wp.cw_mul(x, o.inv_axes) * 2.0


@wp.func
def gamma_grad(o: Superquadric, p: wp.vec3):
    """Γ and ∇Γ (1/m) at world point p in one pass (the "ifds" hot path; ellipsoids without
    the exponent code, the same arithmetic as the unrolled kernels' ellipsoid terms)."""
    if is_ellipsoid(o):
        ge, ne = ellipsoid_gamma_grad(o, p)
        return ge, ne
    q = p - o.center
    ic = o.inv_axes[2]
    zeta = q[2] * ic
    iax = o.inv_axes[0]
    iay = o.inv_axes[1]
    inv_s = float(1.0)
    if o.taper != 0.0:
        inv_s = 1.0 / taper_scale(o, zeta)
        iax = iax * inv_s
        iay = iay * inv_s
    xi = q[0] * iax
    yi = q[1] * iay
    tx, dx = term_and_slope(xi, 2.0 * o.exps[0])
    ty, dy = term_and_slope(yi, 2.0 * o.exps[1])
    tz, dz = term_and_slope(zeta, 2.0 * o.exps[2])
    gz = dz * ic
    if o.taper != 0.0 and zeta > -1.0 and zeta < 1.0 and zeta != 0.0:
        sz = o.taper * ic
        if zeta < 0.0:
            sz = -sz
        gz = gz - (dx * xi + dy * yi) * sz * inv_s
    return tx + ty + tz, wp.vec3(dx * iax, dy * iay, gz)


@wp.func
def gamma(o: Superquadric, p: wp.vec3) -> float:
    """Γ at world point p (docs/method.md §1): < 1 inside, 1 on the surface."""
    if is_ellipsoid(o):
        ge, ne = ellipsoid_gamma_grad(o, p)  # no exponent code
        return ge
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
def newton_step(o: Superquadric, u: float, t: float, chart: int, hi: float, qu: wp.vec3, qt: wp.vec3, res: wp.vec3,
                wide: float):
    """The damped Newton step (du, dt) for |Q(u, t) - x|², x = Q - res (local, m); the azimuth
    damped by 10⁻⁴ of its own entry and of wide × the meridian's (wide = 1: the trace)."""
    a11 = wp.dot(qu, qu)
    a12 = wp.dot(qu, qt)
    a22 = wp.dot(qt, qt)
    g1 = wp.dot(qu, res)
    g2 = wp.dot(qt, res)
    # the azimuth's column vanishes at poles (damped by the trace); the meridian's does not, and
    # is damped by its own size: beside a lobe's tip (u within float32 of it) ∂Q/∂u is ~1e4
    # times ∂Q/∂t, and a trace-sized damping there froze the meridian step
    damp = GN_DAMPING * (a11 + wide * a22) + GN_DAMPING_ABS
    damp_t = GN_DAMPING * a22 + GN_DAMPING_ABS
    # curvature term Σ r_i ∇²Q_i by forward differences of the tangents: far points
    # (large residuals) make plain Gauss-Newton overshoot by (radius + D*)/radius
    hs = GN_FD_STEP
    if t + hs > hi:
        hs = -hs
    c11 = float(0.0)
    c12 = float(0.0)
    if o.exps[0] == 1.0 and o.exps[1] == 1.0:
        # elliptic sections (d = e = 1): the u-derivatives of the tangents in closed form,
        # Q_uu = (-(a/b) Q_u,y, (b/a) Q_u,x, 0) and Q_ut = (-(a/b) Q_t,y, (b/a) Q_t,x, 0)
        ab = o.axes[0] * o.inv_axes[1]
        ba = o.axes[1] * o.inv_axes[0]
        c11 = res[0] * (-ab * qu[1]) + res[1] * (ba * qu[0])
        c12 = res[0] * (-ab * qt[1]) + res[1] * (ba * qt[0])
    else:
        q1, qu1, qt1 = surface(o, u + GN_FD_STEP, t, chart)
        c11 = wp.dot(res, qu1 - qu) / GN_FD_STEP
        c12 = wp.dot(res, qt1 - qt) / GN_FD_STEP
    q2, qu2, qt2 = surface(o, u, t + hs, chart)
    c22 = wp.dot(res, qt2 - qt) / hs
    b11 = a11 + c11 + damp
    b22 = a22 + c22 + damp_t
    b12 = a12 + c12
    det = b11 * b22 - b12 * b12
    if b11 > 0.0 and det > 0.0:
        a12 = b12
    else:
        b11 = a11 + damp  # not convex here: plain Gauss-Newton
        b22 = a22 + damp_t
    det = b11 * b22 - a12 * a12
    du = -(b22 * g1 - a12 * g2) / det
    dt = -(b11 * g2 - a12 * g1) / det
    return du, dt


@wp.func
def limit_turn(du: float, dt: float):
    """The step (du, dt) shortened whole to |du| ≤ GN_MAX_TURN: clipping du alone can turn a
    descent step uphill (a nearly singular Newton matrix far from a boxy surface gave du =
    16.5, dt = -6.8), and then no step of the line search shortens D*."""
    if wp.abs(du) > GN_MAX_TURN:
        k = GN_MAX_TURN / wp.abs(du)
        return du * k, dt * k
    return du, dt


@wp.func
def gauss_newton_run(o: Superquadric, x: wp.vec3, u0: float, t0: float, chart: int, quick: int):
    """One Gauss-Newton run of gauss_newton from (u0, t0); also Q and ∂Q/∂u at the answer."""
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
    polish = int(GN_POLISH)
    prev_move = float(1.0e30)
    held = int(0)  # 1: the first polish step is (hu, ht), already solved
    hu = float(0.0)
    ht = float(0.0)
    for it in range(GN_ITERATIONS):
        du, dt = newton_step(o, u, t, chart, hi, qu, qt, res, 1.0)
        du, dt = limit_turn(du, dt)
        step = wp.length(qu * du + qt * dt)
        if step < tol:
            # the Newton step would move Q less than the tolerance: converged; one polish
            # step where the point is near (Q*'s error over D* is the normal's)
            polish = wp.where(d2 < (GN_POLISH_NEAR * o.size) * (GN_POLISH_NEAR * o.size), 1, 0)
            break
        if step < GN_POLISH_MOVE * o.size and -(wp.dot(qu, res) * du + wp.dot(qt, res) * dt) <= GN_UNRESOLVED * d2:
            # a short step whose quadratic model's decrease of D*² is below what float32
            # resolves (a start at the answer, as from a start table): no line search can
            # judge it (it would halve it GN_BACKTRACK times, then polish twice); it is the
            # one polish step, solved afresh where the trace's damping of the azimuth outweighs
            # its own entry (near a pole or a cusped apex it shortened du several-fold where
            # D*² is too flat in u for float32 to judge: tangents up to 40° off)
            polish = 1
            held = wp.where(GN_DAMPING * wp.dot(qt, qt) > GN_DAMPING_WIDE * wp.dot(qu, qu), 0, 1)
            hu = du
            ht = dt
            break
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
                if quick == 1:
                    if j == 0 and wp.length(qn - q) < GN_QUICK_STEP * o.size:
                        break  # a short full step from a start near the answer: no overshoot to fear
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
        if quick == 1:
            # only where the iteration converges fast (the step shrank 100-fold): at
            # degenerate points (a zero tangent on a rim) it crawls
            fast = move < 1.0e-2 * prev_move
            prev_move = move
            if fast and move < GN_QUICK_DONE * o.size:
                # the next step would be below the tolerance (the finite-difference curvature
                # leaves an error of ~1e-3 of the step): converged, one polish step where near
                polish = wp.where(d2 < (GN_POLISH_NEAR * o.size) * (GN_POLISH_NEAR * o.size), 1, 0)
                break
    # polish: float32 resolves d2 only to ~1e-7 relative, which leaves Q* ~1e-3 m loose at
    # metre distances; plain Newton steps driven by the gradient Jᵀr (accurate to ~1e-7), the
    # azimuth damped by its own entry alone, tighten it, kept only where they move Q* a little
    # and do not lengthen the residual (none where the iteration stopped on such a step
    # already below the tolerance)
    for it in range(polish):
        du = hu
        dt = ht
        if held == 0:
            du, dt = newton_step(o, u, t, chart, hi, qu, qt, res, 0.0)
        held = 0
        du, dt = limit_turn(du, dt)
        un = u + du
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
    return u, t, d2, ok, q, qu

@wp.func
def tip_start(o: Superquadric, x: wp.vec3, u: float, t: float, chart: int, d2: float, best: float):
    """Probes off a lobe's tip for retry_start: (1, u') where a probe is nearer than best (m²),
    (2, u') for the probe on the point's side where none is, (0, u) where (u, t) is no tip.

    The section's exponent 1/e > 1 (1/d > 1) flattens y (x) to zero slope at sin u = 0
    (cos u = 0), where a run from one flank stalls (within float32 of the tip on the surface,
    not in u) although the other flank may be nearer, and beside a sharp tip the flanks lie
    closer together than the start samples. An answer within TIP_ZONE of the section's
    half-width of a tip is probed on both flanks TIP_PROBE·D* off it (across or along its
    axis, whichever the flank reaches first) and TIP_PROBE_W of the half-width across.
    """
    ut = u
    across = int(-1)  # the coordinate across the tip: 1 (y) for e < 1, 0 (x) for d < 1
    if o.exps[1] < 1.0 and wp.pow(wp.abs(wp.sin(u)), 1.0 / o.exps[1]) <= TIP_ZONE:
        ut = wp.round(u / PI) * PI
        across = 1
    elif o.exps[0] < 1.0 and wp.pow(wp.abs(wp.cos(u)), 1.0 / o.exps[0]) <= TIP_ZONE:
        ut = wp.round(u / PI - 0.5) * PI + HALF_PI
        across = 0
    if across < 0:
        return 0, u
    along = 1 - across
    p_al = o.exps[along]
    p_ac = o.exps[across]
    r, zeta, dr, dzeta = profile(o, t, chart)
    ps = taper_scale(o, zeta)
    h = TIP_PROBE * wp.sqrt(wp.min(d2, best))
    # half-widths along and across: a probe δ off the tip moves the surface across by
    # h_ac sin^(1/p_ac) δ and back along by ~h_al δ²/(2 p_al)
    h_al = wp.max(o.axes[along] * ps * wp.pow(r, 1.0 / p_al), R_FLOOR)
    h_ac = wp.max(o.axes[across] * ps * wp.pow(r, 1.0 / p_ac), R_FLOOR)
    dp = wp.min(wp.asin(wp.min(wp.pow(h / h_ac, p_ac), 1.0)), wp.sqrt(2.0 * p_al * h / h_al))
    dp = wp.min(dp, 0.25 * PI)
    dw = wp.asin(wp.pow(TIP_PROBE_W, p_ac))
    found = int(0)
    bu = u
    b = best
    for j in range(4):
        uj = ut + float(2 * (j % 2) - 1) * wp.where(j < 2, dp, dw)
        rj = surface_point(o, uj, t, chart) - x
        dj = wp.dot(rj, rj)
        if dj < b:
            b = dj
            bu = uj
            found = 1
    if found == 0:
        # none is nearer, yet the flank on the point's side may bend nearer at another t (the
        # tip a local minimum): a tentative run from its probe
        side = x[1] * wp.sin(ut + dp)
        if across == 0:
            side = x[0] * wp.cos(ut + dp)
        if side != 0.0:
            bu = ut + wp.where(side > 0.0, dp, -dp)
            found = 2
    return found, bu


@wp.func
def start_azimuth(o: Superquadric, x: wp.vec3) -> float:
    """Azimuth u0 of the point x (local) on its horizontal superellipse."""
    zeta = x[2] / o.axes[2]
    s = taper_scale(o, zeta)
    return wp.atan2(spow(x[1] / (o.axes[1] * s), o.exps[1]), spow(x[0] / (o.axes[0] * s), o.exps[0]))


def _retry_start(full: bool):
    """retry_start, or with full = False its probes off poles alone (warm solves)."""

    @wp.func
    def retry_start(o: Superquadric, x: wp.vec3, u: float, t: float, chart: int, d2: float, q: wp.vec3, quick: int):
        """A start for one more Gauss-Newton run where the answer (u, t) (D*² = d2, Q = q; x local,
        m) is not the nearest point or may not be (gauss_newton): the best probe off a pole and,
        in cold runs (quick = 0), its mirror image across a plane of symmetry or a probe off a
        lobe's tip (tip_start). Returns (1, u', t') for a start nearer than the answer, (2, u',
        t') for a tentative one (its run kept only where it ends nearer), else (0, u, t). Warm
        runs (quick = 1) retry as the warm solver does (off poles alone), so that the passes
        over pairs, which run the warm solver, give the one-pass kernels' answers."""
        lo, hi = chart_bounds(chart)
        span = hi - lo
        gain = GN_PROBE_GAIN * d2
        best = d2 - gain
        bu = u
        bt = t
        found = int(0)
        if wp.static(full):
            if quick == 0:
                # the surface is symmetric in x, y and z: the mirror image of an answer across a
                # plane from the point is nearer by 4|x_i q_i| (the nearest point lies in the
                # point's octant)
                gx = 4.0 * wp.abs(x[0] * q[0])
                gy = 4.0 * wp.abs(x[1] * q[1])
                gz = 4.0 * wp.abs(x[2] * q[2])
                flip_x = x[0] * q[0] < 0.0 and gx > gain
                flip_y = x[1] * q[1] < 0.0 and gy > gain
                flip_z = x[2] * q[2] < 0.0 and gz > gain
                if flip_x or flip_y or flip_z:
                    if flip_x:
                        bu = PI - bu
                    if flip_y:
                        bu = -bu
                    if flip_z:
                        bt = -bt
                    # D*² of the answer less that of its mirror image
                    saved = wp.where(flip_x, gx, 0.0) + wp.where(flip_y, gy, 0.0) + wp.where(flip_z, gz, 0.0)
                    found = 1
                    best = (d2 - saved) * (1.0 - GN_PROBE_GAIN)
        if hi - wp.abs(bt) <= POLE_ZONE * span:
            tp = hi - POLE_PROBE * span
            if chart == CHART_S:
                # chart S's w = 0.96 lies at r = 0.28, far off the pole: probe where chart P's
                # probe lies, r = sin(POLE_PROBE·π), w = (1 - r²)^(1/2f)
                tp = wp.pow(1.0 - POLE_PROBE_R * POLE_PROBE_R, 0.5 / o.exps[2])
            if bt < 0.0:
                tp = -tp
            # four azimuths from the answer's and the point's own (at a pole the answer's
            # azimuth is arbitrary: a warm run that slid onto chart S's pole kept one 90° off)
            for j in range(5):
                uj = bu + float(j) * HALF_PI
                if j == 4:
                    uj = start_azimuth(o, x)
                rj = surface_point(o, uj, tp, chart) - x
                dj = wp.dot(rj, rj)
                if dj < best:
                    best = dj
                    bu = uj
                    bt = tp
                    found = 1
        else:
            if wp.static(full):
                if quick == 0 and (o.exps[0] < 1.0 or o.exps[1] < 1.0):
                    ft, ut = tip_start(o, x, bu, bt, chart, d2, best)
                    if ft == 1 or (ft == 2 and found == 0):
                        found = ft
                        bu = ut
        return found, bu, bt

    return retry_start


def _gauss_newton(full: bool):
    """gauss_newton, or with full = False its runs retried only off poles (warm solves from a
    start near the answer: the fewest registers on a GPU)."""

    @wp.func
    def gauss_newton(o: Superquadric, x: wp.vec3, u0: float, t0: float, chart: int, quick: int):
        """Minimise |Q(u, t) - x|² from (u0, t0) in a chart; x local (m).

        One run may be followed by a second from a start retry_start gives: in cold runs the
        mirror image of an answer across a plane of symmetry from the point; probes POLE_PROBE
        (of the chart's interval) off a pole at four azimuths where the run ended within
        POLE_ZONE of one (a stationary point that is no minimum, as above the pole of an
        ellipsoid whose curvature radius there is below the distance); in cold runs, probes off
        a lobe's tip (tip_start). Returns u, t,
        the squared distance (m²), a converged flag (1/0), and Q(u, t), ∂Q/∂u there (local, m,
        m/rad). quick = 1 for warm starts near the answer: a full step that improves and moves Q
        less than GN_QUICK_STEP·L is taken without trying shorter ones, and an accepted step
        below GN_QUICK_DONE·L after a 100-fold shrink ends the iteration.
        """
        u = float(u0)
        t = float(t0)
        d2 = float(0.0)
        ok = int(0)
        q = wp.vec3(0.0)
        qu = wp.vec3(0.0)
        # the first run's answer, kept where the second (from a tentative start) ends farther
        u1 = float(0.0)
        t1 = float(0.0)
        d21 = float(1.0e30)
        ok1 = int(0)
        for attempt in range(2):
            u, t, d2, ok, q, qu = gauss_newton_run(o, x, u, t, chart, quick)  # one call site
            if attempt == 1:
                if wp.static(full):
                    if d21 < d2:
                        u = u1
                        t = t1
                        d2 = d21
                        ok = ok1
                        q, qu, qt = surface(o, u, t, chart)
                break
            found, bu, bt = wp.static(_retry_start(full))(o, x, u, t, chart, d2, q, quick)
            if found == 0:
                break
            if wp.static(full):
                if found == 2:
                    u1 = u
                    t1 = t
                    d21 = d2
                    ok1 = ok
            u = bu
            t = bt
        return u, t, d2, ok, q, qu

    return gauss_newton


gauss_newton = _gauss_newton(True)
gauss_newton_warm = _gauss_newton(False)


@wp.func
def best_sample(o: Superquadric, x: wp.vec3, u0: float, chart: int):
    """Best (u, t) of the starting sample of a chart for local point x (the meridian
    profile once per t, the azimuths by rotation: no per-sample arrays). Elliptic sections
    (d = e = 1) take the azimuths u0 + jπ/2; other sections SAMPLES_U_WIDE evenly from u0
    (their lobes and flat sides put nearest points off those four)."""
    n = SAMPLES_S
    if chart == CHART_P:
        n = SAMPLES_P
    nu = int(SAMPLES_U)
    cd = float(0.0)  # cos, sin of the azimuth step
    sd = float(1.0)
    if o.exps[0] != 1.0 or o.exps[1] != 1.0:
        nu = SAMPLES_U_WIDE
        cd = COS_U_WIDE
        sd = SIN_U_WIDE
    c0 = wp.cos(u0)
    s0 = wp.sin(u0)
    ex = 1.0 / o.exps[0]
    ey = 1.0 / o.exps[1]
    best = float(1.0e30)
    bu = u0
    bt = float(0.0)
    if chart == CHART_S and nu == SAMPLES_U_WIDE:
        # and the point's own (u0, ζ): beside a lobe's tip the flanks lie closer together than
        # the samples, which may put the best on the far flank
        zx = wp.clamp(x[2] * o.inv_axes[2], -1.0, 1.0)
        if not (o.exps[2] < 0.5 and wp.abs(zx) < CUSP_GUARD):
            d = surface_point(o, u0, zx, chart) - x
            best = wp.dot(d, d)
            bt = zx
    if chart == CHART_P and nu == SAMPLES_U_WIDE and wp.abs(x[2]) >= o.axes[2]:
        # and, for a point beyond a cap, the cap's point over it (u0, its r there): on a boxy
        # cap x ∝ (r cos u)^(1/d) puts most of the cap within r ≲ 0.1 of the pole, between the
        # pole sample and the next, and a side point's basin won (D* 2.49 m for 0.36 m)
        sc = taper_scale(o, 1.0)
        rx = spow(x[0] * o.inv_axes[0] / sc, o.exps[0])
        ry = spow(x[1] * o.inv_axes[1] / sc, o.exps[1])
        r0 = wp.sqrt(rx * rx + ry * ry)
        if r0 < 1.0:
            v0 = wp.acos(r0)
            if x[2] < 0.0:
                v0 = -v0
            d = surface_point(o, u0, v0, chart) - x
            best = wp.dot(d, d)
            bt = v0
    for i in range(n):
        # a cone's cusp w = 0: chart P covers it; start chart S on a sheet
        if not (chart == CHART_S and 2 * i == n - 1 and o.exps[2] < 0.5):
            t = chart_sample(chart, i)
            r, zeta, dr, dzeta = profile(o, t, chart)
            ps = taper_scale(o, zeta)
            pole = chart == CHART_P and (i == 0 or i == n - 1)  # one point: keep the azimuth u0
            cj = c0
            sj = s0
            for j in range(nu):
                if j == 0 or not pole:
                    q = wp.vec3(o.axes[0] * ps * spow(r * cj, ex), o.axes[1] * ps * spow(r * sj, ey), o.axes[2] * zeta)
                    d = q - x
                    d2 = wp.dot(d, d)
                    if d2 < best:
                        best = d2
                        bu = u0 + float(j) * (2.0 * PI / float(nu))
                        bt = t
                cn = cj * cd - sj * sd
                sj = sj * cd + cj * sd
                cj = cn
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


# ----------------------------------------------------------------------------- fast paths
# Spheres have a closed form. A surface of revolution (a = b, d = e = 1; any f and taper)
# has its closest point in the meridian half-plane of the point (azimuth u = atan2(y, x)):
# there the distance is a function of the meridian parameter t alone, minimised by a
# safeguarded 1-D Newton iteration in each chart (docs/method.md §2).


@wp.func
def is_sphere(o: Superquadric) -> bool:
    """a = b = c, d = e = f = 1, no taper."""
    return o.axes[0] == o.axes[1] and o.axes[1] == o.axes[2] and is_ellipsoid(o)


@wp.func
def is_revolution(o: Superquadric) -> bool:
    """a = b and d = e = 1: a surface of revolution about the local z axis."""
    return o.axes[0] == o.axes[1] and o.exps[0] == 1.0 and o.exps[1] == 1.0


@wp.func
def fill_closest(o: Superquadric, xw: wp.vec3, q: wp.vec3, fu: wp.vec3, u: float, t: float, chart: int, d2: float, ok: int) -> Closest:
    """A Closest record from the local closest point q (m), its tangent fu (m/rad), D*² (m²)."""
    x = xw - o.center
    c = Closest()
    c.q = q + o.center
    c.dist = wp.sqrt(d2)
    c.u = u
    c.t = t
    c.chart = chart
    c.fu = fu
    inside = False
    if wp.dot(x, x) < o.bound * o.bound:
        inside = gamma(o, xw) < 1.0  # (Γ's powers only within the bounding sphere)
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
def closest_sphere(o: Superquadric, xw: wp.vec3) -> Closest:
    """Closed form for a sphere: Q* = R x/|x|; at the centre Q* = (R, 0, 0) (u = t = 0)."""
    x = xw - o.center
    rad = o.axes[0]
    r2 = wp.dot(x, x)
    c = Closest()
    c.chart = CHART_P
    c.status = STATUS_CONVERGED
    if r2 > 0.0:
        r = wp.sqrt(r2)
        k = rad / r
        q = x * k
        c.q = q + o.center
        c.fu = wp.vec3(-x[1] * k, x[0] * k, 0.0)  # R cos v (-sin u, cos u, 0)
        c.normal = x / r
        c.dist = wp.abs(r - rad)
        c.sdist = r - rad
        c.u = wp.atan2(x[1], x[0])
        c.t = wp.atan2(x[2], wp.sqrt(x[0] * x[0] + x[1] * x[1]))
    else:
        c.q = o.center + wp.vec3(rad, 0.0, 0.0)
        c.fu = wp.vec3(0.0, rad, 0.0)
        c.normal = wp.vec3(1.0, 0.0, 0.0)
        c.dist = rad
        c.sdist = -rad
        c.u = 0.0
        c.t = 0.0
    return c


@wp.func
def meridian_point(o: Superquadric, t: float, chart: int):
    """Profile point (R, Z) (m) of a surface of revolution at t in a chart (as profile())."""
    f = o.exps[2]
    r = float(0.0)
    zeta = float(0.0)
    if chart == CHART_P:
        r = wp.cos(t)
        zeta = spow(wp.sin(t), 1.0 / f)
    else:
        zeta = t
        r = wp.sqrt(wp.max(1.0 - ipow(wp.abs(t), 2.0 * f), 0.0))
    return o.axes[0] * taper_scale(o, zeta) * r, o.axes[2] * zeta


@wp.func
def meridian(o: Superquadric, t: float, chart: int, side: float):
    """(R, Z) (m) at t and their first and second t-derivatives (m per unit t).

    side (±1) picks the one-sided taper slope at ζ = 0. Negative powers are floored
    (|sin v|, |w| ≥ ZETA_FLOOR, r ≥ MERIDIAN_R_FLOOR) to stay finite at poles and cusps.
    """
    f = o.exps[2]
    r = float(0.0)
    dr = float(0.0)
    d2r = float(0.0)
    zeta = float(0.0)
    dz = float(1.0)
    d2z = float(0.0)
    if chart == CHART_P:
        sv = wp.sin(t)
        cv = wp.cos(t)
        r = cv
        dr = -sv
        d2r = -cv
        if f == 1.0:
            zeta = sv
            dz = cv
            d2z = -sv
        else:
            p = 1.0 / f
            asv = wp.abs(sv)
            pw = float(0.0)
            if asv > 0.0:
                pw = wp.pow(asv, p)
            m = float(0.0)  # |sin v|^(p-1), floored
            if asv >= ZETA_FLOOR:
                m = pw / asv
            else:
                m = wp.pow(ZETA_FLOOR, p - 1.0)
            m2 = m / wp.max(asv, ZETA_FLOOR)  # |sin v|^(p-2)
            sg = float(0.0)
            if sv > 0.0:
                sg = 1.0
                zeta = pw
            elif sv < 0.0:
                sg = -1.0
                zeta = -pw
            dz = p * m * cv
            d2z = p * (p - 1.0) * m2 * cv * cv * sg - p * zeta
    else:
        zeta = t
        aw = wp.abs(t)
        g = ipow(aw, 2.0 * f)
        r = wp.sqrt(wp.max(1.0 - g, 0.0))
        rf = wp.max(r, MERIDIAN_R_FLOOR)
        wf = t
        gf = g
        if aw < ZETA_FLOOR:
            wf = ZETA_FLOOR * side
            if t > 0.0:
                wf = ZETA_FLOOR
            elif t < 0.0:
                wf = -ZETA_FLOOR
            gf = ipow(ZETA_FLOOR, 2.0 * f)
        h = gf / wf  # sign(w)|w|^(2f-1)
        dr = -f * h / rf
        d2r = (2.0 * f - 1.0) * dr / wf - dr * dr / rf
    az = wp.abs(zeta)
    s = 1.0 + o.taper * wp.min(az, 1.0)
    sg = side
    if zeta > 0.0:
        sg = 1.0
    elif zeta < 0.0:
        sg = -1.0
    ks = o.taper * sg
    a = o.axes[0]
    c = o.axes[2]
    rr = a * s * r
    d1 = a * (ks * dz * r + s * dr)
    d2 = a * (ks * d2z * r + 2.0 * ks * dz * dr + s * d2r)
    return rr, c * zeta, d1, c * dz, d2, c * d2z


@wp.func
def meridian_newton(o: Superquadric, rho: float, z: float, chart: int, t0: float, lo: float, hi: float, lo_p: float, hi_p: float, side: float, lean: float):
    """Safeguarded Newton for min |(R, Z)(t) - (ρ, z)|² from t0 on the bracket [lo, hi]
    inside the piece [lo_p, hi_p] of a chart.

    The bracket shrinks by the sign of the slope; a step that leaves it bisects it, or lands
    on the piece end where the bracket reaches it. lean (±1): the side to leave a stationary
    non-minimum at t0 toward. Returns t, R, Z (m), the half slope g = (R - ρ)R' + (Z - z)Z'
    (m²), J = R'² + Z'² (m²) at t, and the piece end it stopped on (-1, +1; 0 inside).
    """
    t = float(t0)
    lo_b = float(lo)
    hi_b = float(hi)
    rr = float(0.0)
    zz = float(0.0)
    g = float(0.0)
    jj = float(0.0)
    edge = int(0)
    tol = GN_STEP_TOL * o.size
    for it in range(MERIDIAN_ITERATIONS):
        rr, zz, dr, dz, d2r, d2z = meridian(o, t, chart, side)
        er = rr - rho
        ez = zz - z
        g = er * dr + ez * dz
        jj = dr * dr + dz * dz
        hh = jj + er * d2r + ez * d2z
        if g < 0.0 and t >= hi_p:
            edge = 1  # the distance falls beyond the piece's upper end
            break
        if g > 0.0 and t <= lo_p:
            edge = -1
            break
        if it == MERIDIAN_ITERATIONS - 1:
            break
        if g > 0.0:
            hi_b = t
        elif g < 0.0:
            lo_b = t
        elif (hh > 0.0 and jj > 0.0) or it > 0:
            break  # stationary (at a cone's cusp, J = 0, look beside it first)
        tn = float(0.0)
        if g == 0.0:
            tn = 0.5 * (t + hi_b)  # a maximum or saddle at the start: leave it
            if lean < 0.0:
                tn = 0.5 * (t + lo_b)
        elif hh > 0.0:
            tn = t - g / hh
        else:
            tn = t - g / (jj + GN_DAMPING_ABS)  # not convex here: Gauss-Newton
        dt = wp.abs(tn - t)
        if dt < MERIDIAN_T_TOL and dt * wp.sqrt(jj) < tol:
            break  # the step moves Q less than GN_STEP_TOL L (or is below float resolution)
        if tn >= hi_b and hi_b == hi_p and t < hi_p:
            tn = hi_p
        elif tn <= lo_b and lo_b == lo_p and t > lo_p:
            tn = lo_p
        elif not (tn > lo_b and tn < hi_b):
            tn = 0.5 * (lo_b + hi_b)
        if hi_b - lo_b <= MERIDIAN_T_TOL:
            break
        t = tn
    return t, rr, zz, g, jj, edge


@wp.func
def meridian_d2(r: float, zeta: float, rho: float, z: float) -> float:
    """Squared distance in the meridian plane from (r, ζ) to the point (ρ, z) (m²)."""
    return (r - rho) * (r - rho) + (zeta - z) * (zeta - z)


@wp.func
def meridian_converged(o: Superquadric, rho: float, z: float, t: float, chart: int, rr: float, zz: float, g: float,
                       jj: float, lo_c: float, hi_c: float) -> int:
    """1 if the meridian solution (rr, zz) at t is stationary (slope g, |dQ/dt|² jj) or tiny,
    or an edge, cusp or chart end where no probe step in [lo_c, hi_c] improves; else 0."""
    d2 = meridian_d2(rr, zz, rho, z)
    dist = wp.sqrt(d2)
    if dist <= GN_RESIDUAL_TOL * o.size or wp.abs(g) <= GN_COS_TOL * wp.sqrt(jj) * dist:
        return 1
    h = GN_PROBE * (hi_c - lo_c)
    for j in range(2):
        tp = wp.clamp(t + h * float(2 * j - 1), lo_c, hi_c)
        rp, zp = meridian_point(o, tp, chart)
        if (rp - rho) * (rp - rho) + (zp - z) * (zp - z) < d2 * (1.0 - GN_PROBE_GAIN):
            return 0
    return 1


@wp.func
def meridian_chart(o: Superquadric, rho: float, z: float, chart: int):
    """Closest profile point of a cone (f < 1) in one chart: best sample, Newton on its
    bracket on one sheet, crossing the taper crease ζ = 0 where the iteration stops on it.
    Returns t, R, Z (m), the half slope g (m²) and J (m²) at t (as meridian_newton)."""
    n = SAMPLES_S
    if chart == CHART_P:
        n = SAMPLES_P
    f = o.exps[2]
    cusp = chart == CHART_S and f < 0.5
    split = cusp or o.taper != 0.0
    best = float(1.0e30)
    bi = int(0)
    dprev = float(1.0e30)
    dnext = float(1.0e30)
    dlast = float(1.0e30)
    for i in range(n):
        if cusp and 2 * i == n - 1:
            dlast = 1.0e30
            continue  # a cone's cusp w = 0: chart P covers it
        rr, zz = meridian_point(o, chart_sample(chart, i), chart)
        d2 = meridian_d2(rr, zz, rho, z)
        if i == bi + 1:
            dnext = d2
        if d2 < best:
            best = d2
            bi = i
            dprev = dlast
            dnext = 1.0e30
        dlast = d2
    lo_c, hi_c = chart_bounds(chart)
    ti = chart_sample(chart, bi)
    lo = lo_c
    hi = hi_c
    if bi > 0:
        lo = chart_sample(chart, bi - 1)
    if bi < n - 1:
        hi = chart_sample(chart, bi + 1)
    lean = float(1.0)
    if dprev < dnext:
        lean = -1.0
    side = float(1.0)
    guard = float(0.0)
    if cusp:
        guard = CUSP_GUARD
    lo_p = lo_c
    hi_p = hi_c
    if split:
        # stay on one side of the crease (or cusp): the side of the sample, or at the
        # crease itself the side of the closer neighbour
        if ti < 0.0 or (ti == 0.0 and lean < 0.0):
            side = -1.0
            hi_p = -guard
            hi = wp.min(hi, -guard)
            ti = wp.min(ti, -guard)
        else:
            lo_p = guard
            lo = wp.max(lo, guard)
            ti = wp.max(ti, guard)
    # Newton on the sample's bracket; where it stops on the crease with the distance falling
    # beyond, once more on the other side (one call site: a loop of at most two)
    t = float(ti)
    rr = float(0.0)
    zz = float(0.0)
    g = float(0.0)
    jj = float(0.0)
    t0 = float(ti)
    attempt = int(0)
    while attempt < 2:
        t, rr, zz, g, jj, edge = meridian_newton(o, rho, z, chart, t0, lo, hi, lo_p, hi_p, side, lean)
        attempt = attempt + 1
        if attempt == 2 or not (split and not cusp and t == 0.0 and edge != 0):
            break
        r0, z0, dr, dz, d2r, d2z = meridian(o, 0.0, chart, -side)
        if not ((r0 - rho) * dr + (z0 - z) * dz) * side > 0.0:
            break
        side = -side
        lo = 0.0
        hi = chart_sample(chart, (n - 1) / 2 + 1)
        if side < 0.0:
            lo = -hi
            hi = 0.0
        lo_p = lo
        hi_p = hi
        t0 = 0.0
        lean = side
    return t, rr, zz, g, jj


@wp.func
def rotate_sc(s: float, c: float, sd: float, cd: float):
    """(sin, cos) of v + d from those of v and d."""
    return s * cd + c * sd, c * cd - s * sd


@wp.func
def meridian_sc(o: Superquadric, sv: float, cv: float):
    """Chart-P profile point (R, Z) (m) from sin v and cos v."""
    zeta = spow(sv, 1.0 / o.exps[2])
    return o.axes[0] * taper_scale(o, zeta) * wp.max(cv, 0.0), o.axes[2] * zeta


@wp.func
def rev_sample(b: int, f: float, w_edge: float):
    """Chart and parameter of sample b along the meridian, from the lower pole up.

    f ≤ 1: the heights w = ζ of chart S's starting sample (denser near a cone's cusp ζ = 0),
    solved in chart P (v = asin(spow(w, f))).
    f > 1: REV_SAMPLES_CAP values of v on each cap (|v| ≥ REV_V) and REV_SAMPLES_S values
    of w in [-w_edge, w_edge] on the side.
    """
    if f <= 1.0:
        return CHART_P, wp.asin(wp.clamp(spow(chart_sample(CHART_S, b), f), -1.0, 1.0))
    if b < REV_SAMPLES_CAP:
        return CHART_P, -HALF_PI + float(b) * REV_STEP_CAP
    if b >= REV_SAMPLES_CAP + REV_SAMPLES_S:
        return CHART_P, REV_V + float(b - REV_SAMPLES_CAP - REV_SAMPLES_S + 1) * REV_STEP_CAP
    return CHART_S, w_edge * (-1.0 + 2.0 * float(b - REV_SAMPLES_CAP) / float(REV_SAMPLES_S - 1))


@wp.func
def rev_piece(chart: int, t: float, side: float, f: float, w_edge: float, split: int):
    """The interval [lo, hi] of the piece holding t (on the side of the crease ζ = 0 given by
    side where split = 1): chart S is the side |w| ≤ w_edge, chart P the caps |v| ≥ REV_V
    (f > 1) or the whole profile (f ≤ 1)."""
    lo = float(-HALF_PI)
    hi = float(HALF_PI)
    if chart == CHART_S:
        lo = -w_edge
        hi = w_edge
    elif f > 1.0:
        if t > 0.0 or (t == 0.0 and side > 0.0):
            lo = REV_V
        else:
            hi = -REV_V
    if split == 1 and (chart == CHART_S or f <= 1.0):
        if side > 0.0:
            lo = 0.0
        else:
            hi = 0.0
    return lo, hi


@wp.func
def rev_solve(o: Superquadric, rho: float, z: float, bi: int, lean0: float, n: int, w_edge: float, split: int):
    """Newton from sample bi of closest_revolution on its piece, going on into the next piece
    where it stops on a piece end with the distance still falling. Returns t, chart, R, Z (m),
    the half slope g (m²) and J (m²) at the end."""
    f = o.exps[2]
    lean = float(lean0)
    chart, t0 = rev_sample(bi, f, w_edge)
    # at the junction of the charts: the piece of the closer neighbour
    if f > 1.0 and bi == REV_SAMPLES_CAP and lean < 0.0:
        chart = CHART_P
        t0 = -REV_V
    elif f > 1.0 and bi == REV_SAMPLES_CAP + REV_SAMPLES_S - 1 and lean > 0.0:
        chart = CHART_P
        t0 = REV_V
    side = float(1.0)
    if t0 < 0.0 or (t0 == 0.0 and lean < 0.0):
        side = -1.0
    lo_p, hi_p = rev_piece(chart, t0, side, f, w_edge, split)
    lo = lo_p
    hi = hi_p
    if bi > 0:
        ch, tl = rev_sample(bi - 1, f, w_edge)
        if ch == chart:
            lo = wp.max(tl, lo_p)
    if bi < n - 1:
        ch, th = rev_sample(bi + 1, f, w_edge)
        if ch == chart:
            hi = wp.min(th, hi_p)
    t = float(t0)
    rr = float(0.0)
    zz = float(0.0)
    g = float(0.0)
    jj = float(0.0)
    for run in range(3):
        t, rr, zz, g, jj, edge = meridian_newton(o, rho, z, chart, t0, lo, hi, lo_p, hi_p, side, lean)
        if edge == 0:
            break
        # stopped on a piece end with the distance still falling: the next piece
        nchart = chart
        nt = t
        nside = side
        if split == 1 and t == 0.0 and (chart == CHART_S or f <= 1.0):
            nside = -side  # across the crease
        elif chart == CHART_S:
            nchart = CHART_P  # side to cap
            nt = REV_V
            if t < 0.0:
                nt = -REV_V
        elif f > 1.0 and wp.abs(t) == REV_V:
            nchart = CHART_S  # cap to side
            nt = w_edge
            if t < 0.0:
                nt = -w_edge
        else:
            break
        r0, z0, dr0, dz0, d2r0, d2z0 = meridian(o, nt, nchart, nside)
        g0 = (r0 - rho) * dr0 + (z0 - z) * dz0
        if g0 * float(edge) >= 0.0:
            break  # rising beyond: a corner
        chart = nchart
        t0 = nt
        side = nside
        lo_p, hi_p = rev_piece(chart, t0 + 0.5 * float(edge) * MERIDIAN_T_TOL, side, f, w_edge, split)
        lo = lo_p  # bracket: the whole piece
        hi = hi_p
        lean = float(edge)
    return t, chart, rr, zz, g, jj


@wp.func
def rev_warm(o: Superquadric, rho: float, z: float, t_w: float, chart_w: int, w_edge: float, split: int):
    """Newton in the meridian plane from a previous answer (t_w, chart_w) on its piece (the
    whole piece as bracket). Returns t, R, Z (m), g, J (as meridian_newton) and 1 where it
    ended inside the piece and converged (meridian_converged), else 0."""
    f = o.exps[2]
    side = float(1.0)
    if t_w < 0.0:
        side = -1.0
    cusp = chart_w == CHART_S and f < 0.5
    sp = split
    if cusp:
        sp = 1
    lo_p, hi_p = rev_piece(chart_w, t_w, side, f, w_edge, sp)
    if cusp:
        if side > 0.0:
            lo_p = wp.max(lo_p, CUSP_GUARD)
        else:
            hi_p = wp.min(hi_p, -CUSP_GUARD)
    t = wp.clamp(t_w, lo_p, hi_p)
    rr = float(0.0)
    zz = float(0.0)
    g = float(0.0)
    jj = float(0.0)
    ok = int(0)
    for attempt in range(2):
        # a run that stopped inside the piece unconverged (its bracket shrunk onto a stall:
        # Table 1's cone of revolution, from a sheet start toward its rim) goes on once from
        # where it stopped, with the whole piece as bracket again
        t, rr, zz, g, jj, edge = meridian_newton(o, rho, z, chart_w, t, lo_p, hi_p, lo_p, hi_p, side, 1.0)
        if edge != 0:
            break
        lo_c, hi_c = chart_bounds(chart_w)
        ok = meridian_converged(o, rho, z, t, chart_w, rr, zz, g, jj, lo_c, hi_c)
        if ok == 1:
            break
    return t, rr, zz, g, jj, ok


def _closest_revolution(warm_only: bool):
    """closest_revolution, or with warm_only = True its warm solve alone (no cold code compiled in:
    status not converged where the warm solve does not converge)."""

    @wp.func
    def closest_revolution(o: Superquadric, xw: wp.vec3, t_w: float, chart_w: int) -> Closest:
        """Closest point on a surface of revolution: a 1-D solve in the point's meridian plane.

        Where chart_w >= 0, first Newton from the previous answer (t_w, chart_w) on its piece
        (rev_warm), kept where it converges; else, or where it does not, solved cold:

        f > 1: the best sample of the side (chart S) and the best of the caps (chart P) each start
        a safeguarded Newton iteration on their piece, going on into the next piece where it stops
        on a piece end (the junction of the charts, the taper crease ζ = 0) with the distance still
        falling; the closer result is kept. f = 1: one solve in chart P. f < 1 (cones): both
        charts on the whole profile (meridian_chart), as the general solver.
        """
        x = xw - o.center
        rho = wp.sqrt(x[0] * x[0] + x[1] * x[1])
        z = x[2]
        u = float(0.0)
        cu = float(1.0)
        su = float(0.0)
        if rho > 0.0:
            u = wp.atan2(x[1], x[0])
            cu = x[0] / rho
            su = x[1] / rho
        f = o.exps[2]
        t = float(0.0)
        chart = int(CHART_S)
        rr = float(0.0)
        zz = float(0.0)
        g = float(0.0)
        jj = float(0.0)
        split = int(0)
        if o.taper != 0.0:
            split = 1
        w_edge = float(1.0)
        if f > 1.0:
            w_edge = wp.pow(REV_SIN_V, 1.0 / f)  # ζ at v = REV_V
        solved = int(0)
        if chart_w >= 0:
            t, rr, zz, g, jj, solved = rev_warm(o, rho, z, t_w, chart_w, w_edge, split)
            chart = chart_w
        if wp.static(warm_only):
            # the warm solve alone (the cold code below is unreachable and compiled out)
            qw = wp.vec3(rr * cu, rr * su, zz)
            fw = wp.vec3(-rr * su, rr * cu, 0.0)
            return fill_closest(o, xw, qw, fw, u, t, chart, meridian_d2(rr, zz, rho, z), solved)
        if solved == 0 and f < 1.0:
            # cones: two local minima close to the cusp; both charts, as the general solver (chart
            # S unless P is strictly closer; one call site)
            r = int(0)
            while r < 2:
                ch = int(CHART_S)
                if r == 1:
                    ch = CHART_P
                t1, r1, z1, g1, j1 = meridian_chart(o, rho, z, ch)
                if r == 0 or meridian_d2(r1, z1, rho, z) < meridian_d2(rr, zz, rho, z):
                    t = t1
                    chart = ch
                    rr = r1
                    zz = z1
                    g = g1
                    jj = j1
                r = r + 1
        elif solved == 0:
            n = REV_SAMPLES_P
            sd = float(0.0)
            cd = float(1.0)
            if f > 1.0:
                n = REV_SAMPLES_S + 2 * REV_SAMPLES_CAP
                sd = REV_SIN_STEP_CAP
                cd = REV_COS_STEP_CAP
            # samples from the lower pole up (sin v, cos v of chart P's by rotation); the best of
            # the side (chart S, or all for f = 1) and the best of the caps each start a solve
            sv = float(-1.0)
            cv = float(0.0)
            best_s = float(1.0e30)
            bi_s = int(-2)
            lean_s = float(1.0)
            best_c = float(1.0e30)
            bi_c = int(-2)
            lean_c = float(1.0)
            dprev_s = float(1.0e30)
            dprev_c = float(1.0e30)
            dlast = float(1.0e30)
            for b in range(n):
                rb = float(0.0)
                zb = float(0.0)
                cap = int(0)
                if f <= 1.0:
                    rb, zb = meridian_point(o, chart_sample(CHART_S, b), CHART_S)
                elif b < REV_SAMPLES_CAP or b >= REV_SAMPLES_CAP + REV_SAMPLES_S:
                    cap = 1
                    rb, zb = meridian_sc(o, sv, cv)
                    sv, cv = rotate_sc(sv, cv, sd, cd)
                else:
                    chb, w = rev_sample(b, f, w_edge)
                    rb, zb = meridian_point(o, w, CHART_S)
                    if b == REV_SAMPLES_CAP + REV_SAMPLES_S - 1:
                        sv, cv = rotate_sc(REV_SIN_V, REV_COS_V, sd, cd)
                d2 = (rb - rho) * (rb - rho) + (zb - z) * (zb - z)
                # lean: toward the closer neighbour (the next one is known one step later)
                if b == bi_s + 1 and d2 < dprev_s:
                    lean_s = 1.0
                if b == bi_c + 1 and d2 < dprev_c:
                    lean_c = 1.0
                if cap == 0 and d2 < best_s:
                    best_s = d2
                    bi_s = b
                    dprev_s = dlast
                    lean_s = -1.0
                if cap == 1 and d2 < best_c:
                    best_c = d2
                    bi_c = b
                    dprev_c = dlast
                    lean_c = -1.0
                dlast = d2
            # the side's solve, the caps', then one from the side sample's closer neighbour (two
            # local minima can share a sample interval: a taper's bulge beside the point's own
            # foot); each kept where strictly closer; one call site
            s_lo = int(0)
            s_hi = n - 1
            if f > 1.0:
                s_lo = REV_SAMPLES_CAP
                s_hi = REV_SAMPLES_CAP + REV_SAMPLES_S - 1
            r = int(0)
            while r < 3:
                bi = bi_s
                lean = lean_s
                if r == 1:
                    bi = bi_c
                    lean = lean_c
                    if bi < 0:
                        r = r + 1
                        continue
                if r == 2:
                    bi = bi_s + int(lean_s)
                    if bi < s_lo or bi > s_hi or meridian_d2(rr, zz, rho, z) <= (GN_RESIDUAL_TOL * o.size) * (GN_RESIDUAL_TOL * o.size):
                        break
                    lean = -lean_s  # toward the first start
                t1, c1, r1, z1, g1, j1 = rev_solve(o, rho, z, bi, lean, n, w_edge, split)
                if r == 0 or meridian_d2(r1, z1, rho, z) < meridian_d2(rr, zz, rho, z):
                    t = t1
                    chart = c1
                    rr = r1
                    zz = z1
                    g = g1
                    jj = j1
                r = r + 1
        d2 = meridian_d2(rr, zz, rho, z)
        lo_c, hi_c = chart_bounds(chart)
        ok = solved  # a warm answer was tested by rev_warm
        if solved == 0:
            ok = meridian_converged(o, rho, z, t, chart, rr, zz, g, jj, lo_c, hi_c)
        q = wp.vec3(rr * cu, rr * su, zz)
        fu = wp.vec3(-rr * su, rr * cu, 0.0)
        return fill_closest(o, xw, q, fu, u, t, chart, d2, ok)

    return closest_revolution


closest_revolution = _closest_revolution(False)
closest_revolution_warm = _closest_revolution(True)


@wp.func
def finish_closest(o: Superquadric, xw: wp.vec3, u: float, t: float, chart: int, d2: float, ok: int) -> Closest:
    """Fill a Closest record from a chart solution."""
    q, qu, qt = surface(o, u, t, chart)
    return fill_closest(o, xw, q, qu, u, t, chart, d2, ok)


def _closest_general(warm_only: bool):
    """closest_general, or with warm_only = True its warm solve alone (status not converged where
    it does not converge; no cold code compiled in: the same answer as closest_general where
    that converges)."""

    @wp.func
    def closest_general(o: Superquadric, xw: wp.vec3, u_w: float, t_w: float, chart_w: int) -> Closest:
        """Closest point by Gauss-Newton: from the previous answer (u_w, t_w) in its chart where
        chart_w >= 0 and that solve converges (a quick run: a start near the answer), else in
        both charts from their starting samples (the nearer answer; chart S on a tie). A cone with a cusp (f < 1/2) has edge minima on its
        rim ζ = 0 and at its apex beside the smooth ones on its sheets, and Gauss-Newton started
        near one kind can end on the other: it is solved once more from the other kind (an
        answer on the rim from w = ±CUSP_RETRY_W on the point's side, one at the apex from chart
        P at ζ = ±CUSP_RETRY_APEX_W, one on a sheet from the rim, chart P at v = 0), and a rim
        answer that did not converge once more on the rim itself; the nearer answer is kept.
        One call site of each stage: on a GPU every inlined copy of a solver keeps its own
        registers and local memory per thread."""
        x = xw - o.center
        if wp.static(warm_only):
            # the warm solve alone (the cold code below is unreachable and compiled out)
            cw = wp.max(chart_w, 0)
            uw, tw, dw, okw, qw, quw = gauss_newton_warm(o, x, u_w, t_w, cw, 1)
            if chart_w < 0:
                okw = 0
            return fill_closest(o, xw, qw, quw, uw, tw, cw, dw, okw)
        u0 = start_azimuth(o, x)
        bu = float(0.0)
        bt = float(0.0)
        bc = int(CHART_S)
        bd = float(0.0)
        bok = int(0)
        r = int(1)
        if chart_w >= 0:
            r = 0
        while r < 5:
            if r == 3 and not o.exps[2] < 0.5:
                break
            zeta = float(0.0)  # ζ of the answer so far (cusped cones' retries)
            if r >= 3:
                zeta = bt
                if bc == CHART_P:
                    zeta = spow(wp.sin(bt), 1.0 / o.exps[2])
            if r == 4 and not (bok == 0 and wp.abs(zeta) <= CUSP_RIM):
                break
            if r == 3 and wp.abs(zeta) > CUSP_RIM and wp.abs(zeta) < CUSP_APEX:
                # a sheet answer: the rim lies in the plane ζ = 0, between the radii min(a, b) and
                # max(a, b) for an ellipse (0 and |(a, b)| for other superellipses); skip its
                # solve where even that annulus is farther than the answer
                r_in = float(0.0)
                r_out = wp.sqrt(o.axes[0] * o.axes[0] + o.axes[1] * o.axes[1])
                if o.exps[0] == 1.0 and o.exps[1] == 1.0:
                    r_in = wp.min(o.axes[0], o.axes[1])
                    r_out = wp.max(o.axes[0], o.axes[1])
                rho = wp.sqrt(x[0] * x[0] + x[1] * x[1])
                gap = wp.max(0.0, wp.max(rho - r_out, r_in - rho))
                if x[2] * x[2] + gap * gap >= bd:
                    break
            chart = int(CHART_P)
            us = u_w
            ts = t_w
            if r == 0:
                chart = chart_w
            elif r == 3:
                # the other kind of minimum, at the answer's azimuth: from the rim or the apex up
                # or down the sheet on the point's side; from the sheet the rim (chart P, v = 0)
                us = bu
                ts = float(0.0)
                if wp.abs(zeta) <= CUSP_RIM or wp.abs(zeta) >= CUSP_APEX:
                    chart = CHART_S
                    ts = CUSP_RETRY_W
                    if wp.abs(zeta) >= CUSP_APEX:
                        # chart P near the apex (chart S's profile has a square-root slope there)
                        chart = CHART_P
                        ts = wp.asin(wp.pow(CUSP_RETRY_APEX_W, o.exps[2]))
                        us = u0  # the apex has no azimuth of its own
                    if x[2] < 0.0:
                        ts = -ts
            elif r == 4:
                # a rim answer that did not converge (chart S stops a guard short of the crease):
                # the rim itself, chart P at v = 0
                us = bu
                ts = 0.0
            else:
                if r == 1:
                    chart = CHART_S
                us, ts = best_sample(o, x, u0, chart)
            u, t, d2, ok, qr, qur = gauss_newton(o, x, us, ts, chart, wp.where(r == 0, 1, 0))  # the warm run quick
            if r == 0:
                if ok == 1:
                    bu = u
                    bt = t
                    bc = chart
                    bd = d2
                    bok = ok
                    break
            elif r == 1 or (r == 2 and not (bd <= d2)) or (r >= 3 and d2 < bd):
                bu = u
                bt = t
                bc = chart
                bd = d2
                bok = ok
            r = r + 1
        return finish_closest(o, xw, bu, bt, bc, bd, bok)

    return closest_general


closest_general = _closest_general(False)
closest_general_warm = _closest_general(True)


def _closest_from(warm_only: bool):
    """closest_from, or with warm_only = True closest_warm: the warm solve alone (spheres closed
    form; status not converged where the warm solve does not converge)."""

    @wp.func
    def closest_from(o: Superquadric, xw: wp.vec3, u_w: float, t_w: float, chart_w: int) -> Closest:
        """Closest surface point to world point xw: closed form for spheres, 1-D solves in the
        meridian plane for surfaces of revolution (closest_revolution), else closest_general; both
        warm from (u_w, t_w, chart_w) where chart_w >= 0."""
        if is_sphere(o):
            return closest_sphere(o, xw)
        if is_revolution(o):
            return wp.static(closest_revolution_warm if warm_only else closest_revolution)(o, xw, t_w, chart_w)
        return wp.static(closest_general_warm if warm_only else closest_general)(o, xw, u_w, t_w, chart_w)

    return closest_from


closest_from = _closest_from(False)
closest_warm = _closest_from(True)


@wp.func
def start_params(o: Superquadric, q: wp.vec3):
    """(u, t, chart) of a start near the answer, from a local point q (m) near the surface,
    in the chart closest_from solves it in: the meridian plane's for surfaces of revolution
    (f ≤ 1: chart P; f > 1: the side in chart S, the caps in chart P), else chart S on a
    cone's sheets (f < 1) and on the middle of other sides, chart P at rims, poles and apexes."""
    f = o.exps[2]
    zeta = wp.clamp(q[2] * o.inv_axes[2], -1.0, 1.0)
    az = wp.abs(zeta)
    if is_revolution(o):
        if f > 1.0:
            w_edge = wp.pow(REV_SIN_V, 1.0 / f)
            if az <= w_edge:
                return 0.0, zeta, CHART_S
        tp = wp.asin(wp.clamp(spow(zeta, f), -1.0, 1.0))
        if f > 1.0:
            if tp >= 0.0:
                return 0.0, wp.max(tp, REV_V), CHART_P
            return 0.0, wp.min(tp, -REV_V), CHART_P
        return 0.0, tp, CHART_P
    u = start_azimuth(o, q)
    side = False
    if f < 1.0:
        # cones: chart P at the rim (a crease for f < 1, a cusp below 1/2) and the apex
        side = az > CUSP_RIM and az < CUSP_APEX
    else:
        side = ipow(az, 2.0 * f) <= 0.5
    if side:
        return u, zeta, CHART_S
    return u, wp.asin(wp.clamp(spow(zeta, f), -1.0, 1.0)), CHART_P


@wp.func
def closest_point(o: Superquadric, xw: wp.vec3) -> Closest:
    """Closest surface point to world point xw, solved cold (closest_from)."""
    return closest_from(o, xw, 0.0, 0.0, -1)
