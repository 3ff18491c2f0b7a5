"""Plain NumPy float64 reference of the method specified in ``docs/method.md``.

This module is the slow, independent float64 implementation of ``docs/method.md`` that the
Warp kernels (``kernels/``) are checked against.  It follows the specification section by
section:

- §1  superquadric obstacles with taper: :func:`gamma`, :func:`grad_gamma`, the two
      parametric charts :func:`surface_point`, :func:`surface_tangent_u`
      (and :func:`surface_tangent_t`);
- §2  the shortest distance, closest point, signed distance, outward normal and tangent
      ``f_u``: :func:`closest_points`.  Unlike the kernels (a short Gauss-Newton from a
      coarse start), the reference uses a BRUTE-FORCE dense sampling of both charts
      followed by a damped Newton refinement (exact gradient, finite-difference Hessian,
      backtracking/Levenberg-Marquardt acceptance, bounds handled by an active set), and
      keeps the closest result; it aims at ~1e-12 relative accuracy of ``D*``;
- §3  the target flow: :func:`target_velocity`;
- §4/§5 the per-obstacle terms of the formulations "afm" and "ifds":
      :func:`obstacle_terms`;
- §6  the weights of several obstacles: :func:`weights`, and the field :func:`velocity`.

Obstacles are float arrays of shape (K, 10), one row per obstacle, with the columns
``[x0, y0, z0, a, b, c, d, e, f, k]`` (centre, semi-axes, exponents, taper) of §1.

Everything is float64 and vectorised over points; Python loops run only over obstacles,
chart candidates or a fixed number of iterations.

Choices made here where docs/method.md is silent or ambiguous (each is repeated at the
place in the code where it applies):

1. The floor ``|x| >= 1e-6`` of §5 choice (3) is applied to every negative power
   ``|x|^q`` (q < 0) met in Γ's gradient (all three terms, not only the ζ term); for
   q >= 0 no floor is applied.  The chart derivatives (∂Q/∂u, ∂Q/∂t) are not covered by
   §5: there the bases of negative powers (``spow(x, p)``' = p|x|^(p-1) with p < 1, i.e.
   d, e > 1, or f > 1 in chart P; chart S's r in dr/dw) are floored at 1e-30 only, so that
   the Newton refinement sees (nearly) exact derivatives, and ``spow``'s derivative is NOT
   zeroed at x = 0 (it is even; zeroing it would turn f_u the wrong way at cos u = 0 for
   d > 1).  Only f_u's magnitude (not f̂) depends on this, and only for d, e > 1.
2. The taper's ``d|ζ|/dζ`` is ``sign(ζ)``, 0 at exactly ζ = 0 (in Γ's gradient); on the
   surface charts the side of the crease being refined is used instead.
3. ``s(ζ) = 1 + k min(|ζ|, 1)`` (docs/method.md §1): constant beyond the caps, so
   ``s >= 1 + k > 0`` everywhere and its slope is 0 for |ζ| > 1.
4. ``L`` (the scale of the 1e-6·L tolerances) is the largest semi-axis max(a, b, c),
   ignoring the taper.
5. ``v̂_T = v_T / C`` is taken as 0 where C = 0; C < 0 and D0 < 0 are rejected.
6. Where several obstacles share the least η <= 0 (or every ω underflows), the first of
   them (lowest index) takes the whole weight.
7. "ifds": ``Γ^(1/ρ)`` may still underflow to 0 (Γ < 1, ρ -> 0: inside an obstacle within
   ~mm of its centre or of the goal) even after the 1e-30 floor of §5 (5); the formula's
   value (±inf) is returned there, as the specification prescribes nothing else.  At the
   exact centre (n = 0) and at the goal (d_c d_g = 0) the field is finite (§5 (2), (4)).
8. "ifds", §5 (6): the obstacle is absent (M = I, η = 1e30) where Γ > 1e30 or where Γ or
   |∇Γ|² exceed the float32 maximum (the float32 test is emulated so that the float64
   reference drops the obstacle exactly where the float32 kernels do).
9. Ties in the closest point (points on a medial axis, e.g. the centre of a sphere or the
   axis of a cylinder) are broken arbitrarily: D* is unique there, Q*, n and f_u are not.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "FORMULATIONS",
    "gamma",
    "grad_gamma",
    "surface_point",
    "surface_tangent_u",
    "surface_tangent_t",
    "closest_points",
    "target_velocity",
    "obstacle_terms",
    "weights",
    "velocity",
]

FORMULATIONS = ("afm", "ifds")

_POW_FLOOR = 1e-6      # §5 (3): |x| >= 1e-6 in |x|^q for q < 0
_REL_TOL = 1e-6        # §2 / §4: D* <= 1e-6 L -> n from ∇Γ; |f_u| <= 1e-6 L -> f̂ = 0
_GOAL_TOL = 1e-6       # §3: v_T = 0 within 1e-6 m of the goal
_GAMMA_FLOOR = 1e-30   # §5 (5)
_GAMMA_ABSENT = 1e30   # §5 (6): Γ above this -> the obstacle is absent (M = I, η = 1e30)
_F32_MAX = float(np.finfo(np.float32).max)  # §5 (6): Γ or |∇Γ|² overflowing float32 -> absent
_CHART_FLOOR = 1e-30   # charts: |x| (and chart S's r) floored at 1e-30 in the derivatives' negative
                       # powers, so that the Newton refinement sees exact derivatives


# ----------------------------------------------------------------------------- helpers


def _as_points(points) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim == 1:
        p = p.reshape(1, 3) if p.shape == (3,) else p
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {np.shape(points)}")
    return p


def _as_obstacle(obstacle) -> np.ndarray:
    ob = np.asarray(obstacle, dtype=np.float64).reshape(-1)
    if ob.shape != (10,):
        raise ValueError(
            "an obstacle is a row [x0, y0, z0, a, b, c, d, e, f, k] of 10 numbers, "
            f"got shape {np.shape(obstacle)}"
        )
    a, b, c, d, e, f, k = ob[3:]
    if not (a > 0 and b > 0 and c > 0):
        raise ValueError(f"semi-axes a, b, c must be > 0, got {a}, {b}, {c}")
    if not (d > 0 and e > 0 and f > 0):
        raise ValueError(f"exponents d, e, f must be > 0, got {d}, {e}, {f}")
    if not k > -1:
        raise ValueError(f"taper k must be > -1, got {k}")
    return ob


def _as_obstacles(obstacles) -> np.ndarray:
    obs = np.asarray(obstacles, dtype=np.float64)
    if obs.size == 0:
        return np.zeros((0, 10))
    if obs.ndim == 1:
        obs = obs.reshape(1, -1)
    if obs.ndim != 2 or obs.shape[1] != 10:
        raise ValueError(f"obstacles must have shape (K, 10), got {np.shape(obstacles)}")
    for row in obs:
        _as_obstacle(row)
    return obs


def _scale(ob: np.ndarray) -> float:
    # Choice 4: L = the largest semi-axis, max(a, b, c) (the taper is not counted).
    return float(max(ob[3], ob[4], ob[5]))


def _spow(x, p):
    """spow(x, p) = sign(x) |x|^p."""
    return np.sign(x) * np.abs(x) ** p


def _fpow(ax, q, floor=_POW_FLOOR):
    """|x|^q for |x| = ax >= 0, with |x| floored (at 1e-6, §5 choice 3) when q < 0."""
    if q < 0:
        return np.maximum(ax, floor) ** q
    return ax ** q


def _dspow(x, p):
    """d/dx spow(x, p) = p |x|^(p-1), |x| floored at 1e-30 when p < 1 (choice 1; not zeroed)."""
    return p * _fpow(np.abs(x), p - 1.0, _CHART_FLOOR)


def _dterm(x, p2):
    """d/dx |x|^p2 = p2 |x|^(p2-1) sign(x); floored when p2 < 1, 0 at exactly x = 0."""
    return p2 * _fpow(np.abs(x), p2 - 1.0) * np.sign(x)


def _dot(a, b):
    return np.einsum("...i,...i->...", a, b)


def _norm(a):
    return np.sqrt(_dot(a, a))


# ----------------------------------------------------------------------------- §1 Γ, ∇Γ


def _local(points, ob):
    x0, y0, z0, a, b, c, d, e, f, k = ob
    X = points[:, 0] - x0
    Y = points[:, 1] - y0
    Z = points[:, 2] - z0
    zeta = Z / c
    # docs/method.md §1: s(ζ) = 1 + k min(|ζ|, 1), constant beyond the caps (k > -1, so s > 0)
    s = 1.0 + k * np.minimum(np.abs(zeta), 1.0)
    xa = X / (a * s)
    yb = Y / (b * s)
    return xa, yb, zeta, s, np.abs(zeta) < 1.0


def gamma(points, obstacle) -> np.ndarray:
    """Γ(x) of §1 at points (N, 3) for one obstacle row (10,): < 1 inside, 1 on, > 1 outside."""
    P = _as_points(points)
    ob = _as_obstacle(obstacle)
    d, e, f = ob[6], ob[7], ob[8]
    xa, yb, zeta, _, _ = _local(P, ob)
    return np.abs(xa) ** (2 * d) + np.abs(yb) ** (2 * e) + np.abs(zeta) ** (2 * f)


def grad_gamma(points, obstacle) -> np.ndarray:
    """∇Γ (N, 3), taper included, with the conventions of §5 choice (3) for exponents < 1/2.

    ``d/dx |x|^(2p)`` is ``2p |x|^(2p-1) sign(x)``; where ``2p < 1`` the base of the
    negative power is floored at 1e-6 and the derivative is 0 at exactly x = 0.  The
    taper's ``d|ζ|/dζ`` is ``sign(ζ)`` (0 at exactly ζ = 0).
    """
    P = _as_points(points)
    ob = _as_obstacle(obstacle)
    a, b, c, d, e, f, k = ob[3:]
    xa, yb, zeta, s, s_active = _local(P, ob)
    dtx = _dterm(xa, 2 * d)  # d/d(xa) of |xa|^(2d)
    dty = _dterm(yb, 2 * e)
    dtz = _dterm(zeta, 2 * f)
    gx = dtx / (a * s)
    gy = dty / (b * s)
    # xa = X / (a s(ζ)):  ∂xa/∂Z = -xa k sign(ζ) / (c s); same for yb.
    taper = np.where(s_active, -k * np.sign(zeta) / (c * s), 0.0)
    gz = dtz / c + (dtx * xa + dty * yb) * taper
    return np.stack([gx, gy, gz], axis=-1)


# ----------------------------------------------------------------------------- §1 charts


def _chart_eval(ob, u, t, chart, side=0.0):
    """Q, ∂Q/∂u, ∂Q/∂t of chart "P" (t = v) or "S" (t = w), broadcast over u, t.

    ``side`` (+1, -1 or 0) is the sign used for d|ζ|/dζ at exactly ζ = 0 (the crease of a
    truncated cone): the side of the half-chart being refined.
    """
    x0, y0, z0, a, b, c, d, e, f, k = ob
    u, t = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(t, dtype=np.float64))
    if chart == "P":
        st, ct = np.sin(t), np.cos(t)
        r = ct
        zeta = _spow(st, 1.0 / f)
        dr = -st
        dz = _dspow(st, 1.0 / f) * ct
    elif chart == "S":
        w = np.clip(t, -1.0, 1.0)
        aw = np.abs(w)
        zeta = w
        r = np.sqrt(np.maximum(1.0 - aw ** (2 * f), 0.0))
        dr = -f * _fpow(aw, 2 * f - 1.0, _CHART_FLOOR) * np.sign(w) / np.maximum(r, _CHART_FLOOR)
        dz = np.ones_like(w)
    else:
        raise ValueError(f"chart must be 'P' or 'S', got {chart!r}")
    cu, su = np.cos(u), np.sin(u)
    gx, gy = r * cu, r * su
    sx, sy = _spow(gx, 1.0 / d), _spow(gy, 1.0 / e)
    dsx, dsy = _dspow(gx, 1.0 / d), _dspow(gy, 1.0 / e)
    s = 1.0 + k * np.abs(zeta)
    A, B = a * s, b * s
    sgn = np.sign(zeta)
    if side:
        sgn = np.where(zeta == 0.0, float(side), sgn)
    dA = a * k * sgn * dz
    dB = b * k * sgn * dz
    zero = np.zeros_like(u)
    Q = np.stack([x0 + A * sx, y0 + B * sy, z0 + c * zeta], axis=-1)
    Qu = np.stack([A * dsx * (-r * su), B * dsy * (r * cu), zero], axis=-1)
    Qt = np.stack([dA * sx + A * dsx * cu * dr, dB * sy + B * dsy * su * dr, c * dz], axis=-1)
    return Q, Qu, Qt


def surface_point(obstacle, u, t, chart) -> np.ndarray:
    """Q(u, t) (..., 3) on the surface Γ = 1; chart "P": t = v, chart "S": t = w.

    Chart P is valid for any real v (|v| > π/2 gives r = cos v < 0, the point of azimuth
    u + π); chart S clips w to [-1, 1].
    """
    return _chart_eval(_as_obstacle(obstacle), u, t, chart)[0]


def surface_tangent_u(obstacle, u, t, chart) -> np.ndarray:
    """f_u = ∂Q/∂u (..., 3): horizontal, 0 at the poles (r = 0)."""
    return _chart_eval(_as_obstacle(obstacle), u, t, chart)[1]


def surface_tangent_t(obstacle, u, t, chart) -> np.ndarray:
    """∂Q/∂t (..., 3) of the chart (t = v for "P", t = w for "S")."""
    return _chart_eval(_as_obstacle(obstacle), u, t, chart)[2]


# ----------------------------------------------------------------------------- §2 distance


def _refine(R, ob, chart, u, t, lo, hi, side, iters):
    """Damped Newton on F(u, t) = ½‖Q(u, t) − R‖² with t ∈ [lo, hi], vectorised over points.

    Exact gradient g = Jᵀ(Q − R); Hessian by central differences of g; the 2×2 system is
    Marquardt-scaled by D = diag(JᵀJ) and shifted by (μ + s) D, s making it positive
    definite; a step is accepted only if F decreases, and at an active bound the
    t-component is frozen (projected Newton).  Where the coupled step fails, the better of
    the u-only and t-only steps is taken if it descends, and μ grows.  A point stops when
    its accepted coupled step is below 1e-13 or after 10 failed coupled steps in a row
    (converged to rounding); at most ``iters`` iterations.
    Returns u, t, F and the optimality measure (sine of the angle of the residual to the
    surface normal, per column).
    """
    u = np.array(u, dtype=np.float64)
    t = np.clip(np.array(t, dtype=np.float64), lo, hi)
    hu = ht = 1e-5
    L2 = _scale(ob) ** 2

    def grad(uu, tt, RR):
        Q, Qu, Qt = _chart_eval(ob, uu, tt, chart, side)
        res = Q - RR
        return np.stack([_dot(Qu, res), _dot(Qt, res)], axis=-1), res, Qu, Qt, Q

    g, res, Qu, Qt, Qc = grad(u, t, R)
    F = 0.5 * _dot(res, res)
    mu = np.full(u.shape, 1e-4)
    rejects = np.zeros(u.shape, dtype=int)
    act = np.arange(u.size)
    for _ in range(iters):
        if act.size == 0:
            break
        ua, ta, Ra, ga = u[act], t[act], R[act], g[act]
        gup = grad(ua + hu, ta, Ra)[0]
        gum = grad(ua - hu, ta, Ra)[0]
        tp = np.minimum(ta + ht, hi)
        tm = np.maximum(ta - ht, lo)
        gtp = grad(ua, tp, Ra)[0]
        gtm = grad(ua, tm, Ra)[0]
        hcu = (gup - gum) / (2 * hu)
        hct = (gtp - gtm) / (tp - tm)[:, None]
        h11 = hcu[:, 0]
        h22 = hct[:, 1]
        h12 = 0.5 * (hcu[:, 1] + hct[:, 0])
        # Marquardt scaling by D = diag(JᵀJ): the shift that makes D^-½ H D^-½ positive
        # definite, plus μ, times D (per-coordinate, so a huge column does not freeze the other)
        D1 = _dot(Qu[act], Qu[act]) + 1e-20 * L2
        D2 = _dot(Qt[act], Qt[act]) + 1e-20 * L2
        s1, s2 = 1.0 / np.sqrt(D1), 1.0 / np.sqrt(D2)
        a11, a22, a12 = h11 * s1 * s1, h22 * s2 * s2, h12 * s1 * s2
        lam_min = 0.5 * (a11 + a22) - np.sqrt(0.25 * (a11 - a22) ** 2 + a12 ** 2)
        shift = mu[act] + np.maximum(0.0, -lam_min) * 1.01
        m11, m22 = h11 + shift * D1, h22 + shift * D2
        det = m11 * m22 - h12 * h12
        det = np.where(det > 0, det, np.inf)
        du = -(m22 * ga[:, 0] - h12 * ga[:, 1]) / det
        dt = -(m11 * ga[:, 1] - h12 * ga[:, 0]) / det
        # projected Newton: at a bound with the descent direction pointing out, freeze t
        frozen = ((ta <= lo) & (ga[:, 1] > 0)) | ((ta >= hi) & (ga[:, 1] < 0))
        du = np.where(frozen, -ga[:, 0] / np.where(m11 > 0, m11, np.inf), du)
        dt = np.where(frozen, 0.0, dt)
        # trial steps: the full Newton step, then (where rejected) the t-only and the u-only
        # step (a kink or a singular derivative in one parameter, e.g. spow(cos u, 1/d) at
        # cos u = 0 for d > 1, spoils the coupled step but not the other coordinate's)
        mt = np.abs(h22) + mu[act] * D2
        mu1 = np.abs(h11) + mu[act] * D1
        du_t = np.zeros_like(du)
        dt_t = np.where(frozen, 0.0, -ga[:, 1] / np.where(mt > 0, mt, np.inf))
        du_u = -ga[:, 0] / np.where(mu1 > 0, mu1, np.inf)
        dt_u = np.zeros_like(dt)
        un, tn = ua.copy(), ta.copy()
        gn, resn, Qun, Qtn, Qn = (np.zeros_like(ga), np.zeros_like(Ra), np.zeros_like(Ra),
                                  np.zeros_like(Ra), np.zeros_like(Ra))
        Fn = np.full(ua.shape, np.inf)
        dFn = np.full(ua.shape, np.inf)
        ok = np.zeros(ua.shape, dtype=bool)
        full_ok = None
        for sdu, sdt in ((du, dt), (du_u, dt_u), (du_t, dt_t)):
            # the full step for all; the 1-D steps where the full step failed (the better one)
            m = np.arange(ua.size) if full_ok is None else np.flatnonzero(~full_ok)
            if m.size == 0:
                break
            tu = ua[m] + sdu[m]
            tt = np.clip(ta[m] + sdt[m], lo, hi)
            tg_, tres, tQu, tQt, tQ = grad(tu, tt, Ra[m])
            tF = 0.5 * _dot(tres, tres)
            # F's change, computed without cancellation: ½(‖r'‖² − ‖r‖²) = ½ (Q' − Q)·(r' + r);
            # a step within rounding of F is still taken when it reduces the gradient
            dF = 0.5 * _dot(tQ - Qc[act[m]], tres + res[act[m]])
            tolF = 1e-13 * (F[act[m]] + L2)
            tok = np.isfinite(tF) & ((dF < 0) | ((dF <= tolF) & (_dot(tg_, tg_) < _dot(ga[m], ga[m]))))
            tok &= dF < dFn[m]
            mm = m[tok]
            un[mm], tn[mm], Fn[mm], dFn[mm] = tu[tok], tt[tok], tF[tok], dF[tok]
            gn[mm], resn[mm], Qun[mm], Qtn[mm], Qn[mm] = tg_[tok], tres[tok], tQu[tok], tQt[tok], tQ[tok]
            ok[mm] = True
            if full_ok is None:
                full_ok = ok.copy()
        acc = act[ok]
        u[acc], t[acc], F[acc] = un[ok], tn[ok], Fn[ok]
        g[acc], res[acc], Qc[acc], Qu[acc], Qt[acc] = gn[ok], resn[ok], Qn[ok], Qun[ok], Qtn[ok]
        # μ and the stopping rule follow the full (coupled) step only
        mu[act] = np.where(full_ok, np.maximum(mu[act] * 0.2, 1e-12),
                           np.minimum(mu[act] * 10.0, 1e12))
        rejects[act] = np.where(full_ok, 0, rejects[act] + 1)
        step = np.where(full_ok, np.maximum(np.abs(un - ua), np.abs(tn - ta)), np.inf)
        done = (step <= 1e-13) | (rejects[act] >= 10)
        act = act[~done]
    # optimality measure of §2's convergence test: max over the columns of |J_iᵀ r| /
    # (‖J_i‖ ‖r‖), a zero column (pole) or a zero residual counting as normal
    nr = _norm(res)
    opt = np.zeros(u.shape)
    for col, gi in ((Qu, g[:, 0]), (Qt, g[:, 1])):
        den = _norm(col) * nr
        opt = np.maximum(opt, np.where(den > 0, np.abs(gi) / np.where(den > 0, den, 1.0), 0.0))
    return u, t, F, opt


def closest_points(points, obstacle, *, n_u: int = 256, n_t: int = 161, iters: int = 60,
                   chunk: int | None = None) -> dict:
    """Closest surface point of one obstacle to each point (§2), by brute force + Newton.

    Both charts are sampled densely (``n_u`` azimuths × ``n_t`` meridian values each); for
    every point the best sample of each chart (of each half ζ >= 0 / ζ <= 0 when k ≠ 0, so
    that the crease at ζ = 0 of a truncated cone is a bound) starts a damped Newton
    refinement in that chart, and the closest result is kept.

    Returns a dict with
      ``q`` (N, 3) closest point Q*, ``dist`` (N,) D* = ‖R − Q*‖, ``inside`` (N,) Γ(R) < 1,
      ``signed`` (N,) +D* outside / −D* inside, ``normal`` (N, 3) the unit outward normal of
      §2 ((R − Q*)/D* outside, (Q* − R)/D* inside, ∇Γ(Q*)/‖∇Γ(Q*)‖ when D* <= 1e-6 L),
      ``fu`` (N, 3) ∂Q/∂u at Q*, and, for diagnosis, ``u``, ``t`` (N,) and ``chart``
      (N,) of "P"/"S" giving Q* = surface_point(obstacle, u, t, chart), and ``opt`` (N,)
      the measure of §2's convergence test, max over the chart's columns of
      |J_iᵀ(Q* − R)| / (‖J_i‖ ‖Q* − R‖) (0 for a zero column or residual).  It is not
      small where Q* lies on the crease ζ = 0 of a truncated cone (a bound of the
      half-charts), although Q* is the closest point there.
    """
    R = _as_points(points)
    ob = _as_obstacle(obstacle)
    N = R.shape[0]
    k = ob[9]
    L = _scale(ob)
    centre = ob[:3]

    n_t = int(n_t) | 1  # odd, so that ζ = 0 (v = 0, w = 0) is sampled exactly
    ug = np.arange(int(n_u)) * (2.0 * np.pi / int(n_u))
    if max(ob[6], ob[7]) > 1.0:
        # d or e > 1 (flat-faced superquadrics): x ∝ spow(cos u, 1/d) squeezes most of a face
        # into a sliver of azimuths around cos u = 0 (resp. sin u = 0); sample it
        # geometrically there as well
        dl = np.geomspace(1e-10, 0.5 * np.pi / n_u * 4, 24)
        ax = np.arange(4) * (0.5 * np.pi)
        ug = np.unique(np.concatenate([ug, (ax[:, None] + dl).ravel(), (ax[:, None] - dl).ravel()])
                       % (2.0 * np.pi))
    n_u = ug.size
    tg = {"P": np.linspace(-0.5 * np.pi, 0.5 * np.pi, n_t), "S": np.linspace(-1.0, 1.0, n_t)}
    for c in tg.values():
        c[n_t // 2] = 0.0

    # candidate (chart, lo, hi, side, first and last t-grid index of its samples)
    mid = n_t // 2
    if k != 0.0:
        cands = [("P", 0.0, np.pi, 1.0, mid, n_t), ("P", -np.pi, 0.0, -1.0, 0, mid + 1),
                 ("S", 0.0, 1.0, 1.0, mid, n_t), ("S", -1.0, 0.0, -1.0, 0, mid + 1)]
    else:
        # chart P is valid for any v (r = cos v < 0 is the opposite azimuth): v is left free
        cands = [("P", -np.inf, np.inf, 0.0, 0, n_t), ("S", -1.0, 1.0, 0.0, 0, n_t)]

    # brute force: best sample of each candidate's sample set, in chunks of points.
    # Samples are stored t-major (index = i_t * n_u + i_u), so a half is a contiguous slice;
    # argmin ‖S − R‖² = argmin (‖S‖² − 2 S·R).
    samples = {}
    for ch in ("P", "S"):
        TT, UU = np.meshgrid(tg[ch], ug, indexing="ij")
        S = _chart_eval(ob, UU, TT, ch)[0].reshape(-1, 3) - centre
        samples[ch] = (-2.0 * S.T.copy(), UU.reshape(-1), TT.reshape(-1), np.sum(S * S, axis=1))
    n_s = n_u * n_t
    if chunk is None:
        chunk = max(1, (1 << 19) // n_s)
    Rc = R - centre
    starts = [(np.empty(N), np.empty(N)) for _ in cands]
    for i0 in range(0, N, chunk):
        Rb = Rc[i0:i0 + chunk]
        d2 = {}
        for ch in ("P", "S"):
            m = Rb @ samples[ch][0]
            m += samples[ch][3]
            d2[ch] = m
        for ci, (ch, lo, hi, side, j0, j1) in enumerate(cands):
            j = j0 * n_u + np.argmin(d2[ch][:, j0 * n_u:j1 * n_u], axis=1)
            starts[ci][0][i0:i0 + chunk] = samples[ch][1][j]
            starts[ci][1][i0:i0 + chunk] = samples[ch][2][j]

    # refinement in each candidate's chart; keep the closest, and among candidates equally
    # close (within 1e-12 (D* + L), e.g. the same point reached in both charts) the one that
    # meets the optimality condition best (an ill-conditioned chart converges less well)
    res = [_refine(R, ob, ch, starts[ci][0], starts[ci][1], lo, hi, side, iters)
           for ci, (ch, lo, hi, side, _, _) in enumerate(cands)]
    dc = np.stack([np.sqrt(2.0 * r_[2]) for r_ in res])          # (C, N)
    oc = np.stack([r_[3] for r_ in res])
    dmin = np.min(dc, axis=0)
    eligible = dc <= dmin + 1e-12 * (dmin + L)
    best_c = np.argmin(np.where(eligible, oc, np.inf), axis=0)
    best_u = np.stack([r_[0] for r_ in res])[best_c, np.arange(N)]
    best_t = np.stack([r_[1] for r_ in res])[best_c, np.arange(N)]
    best_o = oc[best_c, np.arange(N)]

    q = np.empty((N, 3))
    fu = np.empty((N, 3))
    chart = np.empty(N, dtype="<U1")
    for ci, (ch, lo, hi, side, _, _) in enumerate(cands):
        m = best_c == ci
        if np.any(m):
            Q, Qu, _ = _chart_eval(ob, best_u[m], best_t[m], ch, side)
            q[m], fu[m], chart[m] = Q, Qu, ch

    diff = R - q
    dist = _norm(diff)
    inside = gamma(R, ob) < 1.0
    signed = np.where(inside, -dist, dist)
    gq = grad_gamma(q, ob)
    gn = _norm(gq)
    with np.errstate(invalid="ignore", divide="ignore"):
        n_dir = np.where(inside[:, None], -diff, diff) / dist[:, None]
        n_grad = gq / gn[:, None]
    small = dist <= _REL_TOL * L
    normal = np.where(small[:, None], n_grad, n_dir)
    # guard (never met on a regular surface): ∇Γ(Q*) = 0 and D* tiny -> the direction RQ*
    bad = ~np.all(np.isfinite(normal), axis=1)
    if np.any(bad):
        alt = np.where(np.all(np.isfinite(n_dir), axis=1)[:, None], n_dir, [0.0, 0.0, 1.0])
        normal = np.where(bad[:, None], alt, normal)
    return {"q": q, "dist": dist, "inside": inside, "signed": signed, "normal": normal,
            "fu": fu, "u": best_u, "t": best_t, "chart": chart, "opt": best_o}


# ----------------------------------------------------------------------------- §3 target flow


def target_velocity(points, goal, speed) -> np.ndarray:
    """v_T = C (ξ_d − x)/‖ξ_d − x‖, 0 within 1e-6 m of the goal (§3)."""
    P = _as_points(points)
    g = np.asarray(goal, dtype=np.float64).reshape(3)
    C = float(speed)
    if C < 0:
        raise ValueError(f"speed must be >= 0, got {speed}")
    diff = g - P
    dn = _norm(diff)
    far = dn > _GOAL_TOL
    with np.errstate(invalid="ignore", divide="ignore"):
        v = C * diff / dn[:, None]
    return np.where(far[:, None], v, 0.0)


# ----------------------------------------------------------------------------- §4, §5 terms


def _afm_terms(P, ob, vT, C, d0, rho0, sigma0, lambda0):
    """η = δ − D0 and P v_T of §4 for one obstacle."""
    cp = closest_points(P, ob)
    L = _scale(ob)
    delta = cp["signed"]
    eta = delta - d0
    n = cp["normal"]
    pos = eta > 0
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        ex = np.where(pos, np.exp(-1.0 / np.where(pos, eta, 1.0)), 0.0)
        dpos = np.where(pos, delta, 1.0)
        Drho = np.where(pos, dpos ** (rho0 * ex), 1.0)
        Dsig = np.where(pos, dpos ** (sigma0 * ex), 1.0)
    fu = cp["fu"]
    fn = _norm(fu)
    fh = np.where((fn > _REL_TOL * L)[:, None], fu / np.where(fn > 0, fn, 1.0)[:, None], 0.0)
    # Choice 5: v̂_T = v_T / C, 0 where C = 0.
    vh = vT / C if C > 0 else np.zeros_like(vT)
    s = _dot(vh, fh) * _dot(n, vh)
    if lambda0 > 0:
        lam = np.clip(s / lambda0, -1.0, 1.0)
    else:
        lam = np.sign(s)
    nv = _dot(n, vT)
    mv = vT - n * (nv / Drho)[:, None] + fh * (lam * nv / Dsig)[:, None]
    return eta, mv


def _ifds_terms(P, ob, vT, goal, rho0, sigma0, theta):
    """η = Γ − 1 and M v_T of §5 for one obstacle."""
    G = gamma(P, ob)
    n = grad_gamma(P, ob)
    eta = G - 1.0
    dc = _norm(P - ob[:3])
    dg = _norm(P - goal)
    prod = dc * dg
    active = prod > 0  # §5 (2): M = I where d_c d_g = 0
    with np.errstate(divide="ignore", over="ignore", invalid="ignore", under="ignore"):
        ex = np.exp(1.0 - 1.0 / np.where(active, prod, 1.0))
        rho = rho0 * ex
        sig = sigma0 * ex
        Gf = np.maximum(G, _GAMMA_FLOOR)  # §5 (5)
        Grho = Gf ** (1.0 / rho)
        Gsig = Gf ** (1.0 / sig)
    nx, ny, nz = n[:, 0], n[:, 1], n[:, 2]
    t1 = np.stack([ny, -nx, np.zeros_like(nx)], axis=-1)
    t2 = np.stack([nx * nz, ny * nz, -nx * nx - ny * ny], axis=-1)

    def unit(v):
        vn = _norm(v)
        return np.where((vn > 0)[:, None], v / np.where(vn > 0, vn, 1.0)[:, None], 0.0)

    t = np.cos(theta) * unit(t1) + np.sin(theta) * unit(t2)
    tn = _norm(t)
    nn2 = _dot(n, n)
    nn = np.sqrt(nn2)
    nv = _dot(n, vT)
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        rep = nv / (Grho * nn2)
        tan = nv / (Gsig * tn * nn)
    # §5 (4): n = 0 -> no repulsive/tangential term; ‖t‖ = 0 -> no tangential term
    rep = np.where(active & (nn2 > 0), rep, 0.0)
    tan = np.where(active & (nn2 > 0) & (tn > 0), tan, 0.0)
    mv = vT - n * rep[:, None] + t * tan[:, None]
    # §5 (6): where Γ > 1e30, or Γ or |∇Γ|² would overflow float32 (the kernels' type), the
    # obstacle is absent: M = I and η = 1e30 (the float32 test is kept so that the reference
    # matches the kernels there; the repulsion it drops is below Γ^(-1/(e ρ0)))
    absent = ~(G <= _GAMMA_ABSENT) | ~(G <= _F32_MAX) | ~(nn2 <= _F32_MAX)
    eta = np.where(absent, _GAMMA_ABSENT, eta)
    mv = np.where(absent[:, None], vT, mv)
    return eta, mv


def _check_formulation(formulation):
    if formulation not in FORMULATIONS:
        raise ValueError(
            f"unknown formulation {formulation!r}; valid names: {', '.join(FORMULATIONS)}"
        )


def obstacle_terms(points, obstacles, goal, *, formulation="afm", speed=1.0, d0=0.5,
                   rho0=1.0, sigma0=1.0, lambda0=0.1, theta=0.0):
    """Per-obstacle η_k (N, K) and P_k v_T ("afm", §4) or M_k v_T ("ifds", §5) (N, K, 3)."""
    _check_formulation(formulation)
    P = _as_points(points)
    obs = _as_obstacles(obstacles)
    g = np.asarray(goal, dtype=np.float64).reshape(3)
    if d0 < 0:
        raise ValueError(f"d0 must be >= 0, got {d0}")
    if lambda0 < 0:
        raise ValueError(f"lambda0 must be >= 0, got {lambda0}")
    vT = target_velocity(P, g, speed)
    N, K = P.shape[0], obs.shape[0]
    eta = np.zeros((N, K))
    mv = np.zeros((N, K, 3))
    for j in range(K):
        if formulation == "afm":
            eta[:, j], mv[:, j] = _afm_terms(P, obs[j], vT, float(speed), float(d0),
                                            float(rho0), float(sigma0), float(lambda0))
        else:
            eta[:, j], mv[:, j] = _ifds_terms(P, obs[j], vT, g, float(rho0), float(sigma0),
                                             float(theta))
    return eta, mv


# ----------------------------------------------------------------------------- §6 weights


def weights(eta) -> np.ndarray:
    """Normalised weights ω̃ (N, K) of §6 from η (N, K).

    ω_k = Π_{i≠k} η_i/(η_i + η_k), ω̃ = ω/Σω.  Where some η <= 0, or where every ω
    underflows (Σω = 0), the obstacle of least η takes the whole weight (the first of them
    on a tie, choice 6).  K = 1: ω̃ = 1.
    """
    eta = np.asarray(eta, dtype=np.float64)
    if eta.ndim == 1:
        eta = eta.reshape(1, -1)
    N, K = eta.shape
    if K == 0:
        return np.zeros((N, 0))
    if K == 1:
        return np.ones((N, 1))
    w = np.ones((N, K))
    with np.errstate(divide="ignore", invalid="ignore", under="ignore"):
        for j in range(K):
            fac = eta / (eta + eta[:, j:j + 1])
            fac[:, j] = 1.0
            w[:, j] = np.prod(fac, axis=1)
        tot = np.sum(w, axis=1)
        wn = w / tot[:, None]
    onehot = np.zeros((N, K))
    onehot[np.arange(N), np.argmin(eta, axis=1)] = 1.0
    use_onehot = (np.min(eta, axis=1) <= 0) | ~(tot > 0) | ~np.isfinite(tot)
    return np.where(use_onehot[:, None], onehot, wn)


# ----------------------------------------------------------------------------- field


def velocity(points, obstacles, goal, *, formulation="afm", speed=1.0, d0=0.5, rho0=1.0,
             sigma0=1.0, lambda0=0.1, theta=0.0) -> np.ndarray:
    """The disturbed velocity v_d = Σ_k ω̃_k P_k v_T (N, 3) of §4-§6; K = 0 gives v_T."""
    _check_formulation(formulation)
    P = _as_points(points)
    obs = _as_obstacles(obstacles)
    if obs.shape[0] == 0:
        return target_velocity(P, goal, speed)
    eta, mv = obstacle_terms(P, obs, goal, formulation=formulation, speed=speed, d0=d0,
                             rho0=rho0, sigma0=sigma0, lambda0=lambda0, theta=theta)
    w = weights(eta)
    # terms of zero weight are left out (so that an unbounded term of weight 0 adds nothing)
    contrib = np.where(w[:, :, None] > 0, w[:, :, None] * mv, 0.0)
    return np.sum(contrib, axis=1)
