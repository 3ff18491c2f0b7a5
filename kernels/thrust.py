"""Batched constant-thrust fitting by impulse compensation (paper Section 4).

One thread per (path, axis), sequential in time inside the thread. Everything is in
float64 and in *level units*: a demand impulse J (N·s) becomes u = J·scale with
scale = N / (F̂·ΔT), so one level held for one interval is exactly 1. The only inexact
operations are that product, the additions of the error update and those of m₂; floating-point
contraction (FMA) is switched off for this module so that the cpu and cuda builds and
the NumPy reference (``afm.thrust.fit_reference``) round identically and choose the
same levels. Device code never raises: each interval gets a bit set of FLAG_* values
and each thread the OR of them; the host turns them into statuses and messages.
"""

import warp as wp

from .options import PLAIN

wp.set_module_options({**PLAIN, "fuse_fp": False})

MODE_ROUND = wp.constant(0)  # "none": eq. 24 level per interval, the error is only recorded
MODE_COMPENSATE = wp.constant(1)  # "threshold"/"every": γ-triggered error feedback (eqs. 27-48)
FLAG_SATURATED = wp.constant(1)  # the interval's demand |u| exceeds N levels (|J| > F̂·ΔT)
FLAG_CAPPED = wp.constant(2)  # the compensated level was cut at ±N; the rest stays in the error
FLAG_COMPENSATED = wp.constant(4)  # the level differs from the eq.-24 level of the interval
ZERO_LEVEL = wp.constant(wp.float64(1.0e-9))  # |u| below this is no demand (rounding noise)
TIE_LEVEL = wp.constant(wp.float64(1.0e-9))  # m₂ = floor(|r| + half + this): an error a whole level (floor) or a half (nearest) in exact arithmetic counts whole
NO_ARC = wp.constant(-1)  # arc index written for an interval with no demand


@wp.func
def sign_level(x: wp.float64) -> wp.float64:
    """Sign of a demand in level units: -1, 0 or +1 (0 within ZERO_LEVEL)."""
    s = wp.float64(0.0)
    if x > ZERO_LEVEL:
        s = wp.float64(1.0)
    if x < -ZERO_LEVEL:
        s = wp.float64(-1.0)
    return s


@wp.func
def base_level(u: wp.float64, s: wp.float64, n: wp.float64) -> wp.float64:
    """Signed eq.-24 level of a demand u (level units): s·min(floor|u|, N)."""
    return s * wp.min(wp.floor(wp.abs(u)), n)


@wp.kernel
def fit_thrust(
    impulse: wp.array3d(dtype=wp.float64),
    interval_count: wp.array(dtype=wp.int32),
    scale: wp.float64,
    levels: wp.int32,
    threshold: wp.float64,
    half: wp.float64,
    least: wp.float64,
    mode: wp.int32,
    reset_at_arc: wp.int32,
    level: wp.array3d(dtype=wp.int32),
    error: wp.array3d(dtype=wp.float64),
    flags: wp.array3d(dtype=wp.int32),
    arc: wp.array3d(dtype=wp.int32),
    status: wp.array2d(dtype=wp.int32),
):
    """Fit signed levels to the interval impulses of one (path, axis).

    impulse (P, M, 3) N·s demand per interval; interval_count (P,) intervals used per
    path; scale = N/(F̂ΔT) in 1/(N·s); levels N; threshold γ in level units; half 0.5
    (nearest) or 0.0 (integer part) for the compensation count m₂, and least its least value
    (1 for "floor" with γ > 0: an error past γ is paid at least one level, eqs. 29-30; else 0).
    Writes, per interval,
    the signed level, the accumulated impulse error after it (level units), FLAG_* bits
    and the thrust-arc index; per thread, the OR of the flags.
    """
    p, a = wp.tid()
    n = wp.float64(levels)
    e = wp.float64(0.0)  # accumulated error Σ(u - l) before the interval
    prev = wp.float64(0.0)  # sign of the previous interval
    arc_id = int(-1)
    seen = int(0)
    for j in range(interval_count[p]):
        u = impulse[p, j, a] * scale
        s = sign_level(u)
        if s != prev:
            if s != wp.float64(0.0):
                arc_id = arc_id + 1
            if reset_at_arc != 0:
                e = wp.float64(0.0)
            prev = s
        f = int(0)
        if wp.abs(u) > n:
            f = f | FLAG_SATURATED
        l = base_level(u, s, n)
        if mode == MODE_COMPENSATE:
            r = e + u - l
            if wp.abs(r) > threshold:
                m2 = wp.max(wp.floor(wp.abs(r) + half + TIE_LEVEL), least)
                lc = l
                if r > wp.float64(0.0):
                    lc = l + m2
                else:
                    lc = l - m2
                if lc > n:
                    lc = n
                    f = f | FLAG_CAPPED
                if lc < -n:
                    lc = -n
                    f = f | FLAG_CAPPED
                if lc != l:
                    f = f | FLAG_COMPENSATED
                l = lc
        e = e + u - l
        level[p, j, a] = int(l)
        error[p, j, a] = e
        flags[p, j, a] = f
        if s != wp.float64(0.0):
            arc[p, j, a] = arc_id
        else:
            arc[p, j, a] = NO_ARC
        seen = seen | f
    status[p, a] = seen
