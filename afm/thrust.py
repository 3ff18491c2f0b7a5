"""Constant-thrust fitting by impulse compensation (paper Section 4), for many paths at once.

Pipeline (docs/thrust.md has the equations and every choice):

1. ``thrust_demand``: traced paths (P, T, 3) → a time parameterisation, a cubic spline
   through the samples, the theoretical thrust F*(t) = m·(a(t) + g·ẑ) and its exact
   impulse over each switching interval ΔT.
2. ``fit_thrust`` (Warp, one launch, one thread per (path, axis)) or ``fit_reference``
   (NumPy): signed levels L·F̂/N per interval (eqs. 23-24) with γ-threshold error
   feedback on the impulse (eqs. 26-48).
3. ``fly``: a point mass flown exactly under the fitted law, against the planned path.
4. ``compare_strategies``: "none" / "threshold" / "every" in one table.
5. ``switch_law`` / ``format_switch_law`` / ``write_switch_law_csv`` / ``..._json``: the
   switch control law S of eqs. 54 and 56.

Units: m, s, kg, N, N·s, g (fuel), g/s (mass flow).
"""

from __future__ import annotations

import csv
import dataclasses
import enum
import json
import math
import os
from dataclasses import dataclass

import numpy as np
import warp as wp

from afm import device as _device
from afm.kernels import thrust as _k
from afm.scene import is_integer, is_real, is_sequence

__all__ = [
    "ThrustParams",
    "PathStatus",
    "Demand",
    "ThrustFit",
    "Flight",
    "TIMINGS",
    "ENDS",
    "STRATEGIES",
    "ROUNDINGS",
    "ERROR_SCOPES",
    "thrust_demand",
    "fit_thrust",
    "fit_reference",
    "fly",
    "compare_strategies",
    "format_table",
    "switch_law",
    "format_switch_law",
    "switch_law_dict",
    "write_switch_law_csv",
    "write_switch_law_json",
]

AXES = "xyz"
FLAG_SATURATED = int(_k.FLAG_SATURATED)  # interval flags, as the kernel writes them
FLAG_CAPPED = int(_k.FLAG_CAPPED)
FLAG_COMPENSATED = int(_k.FLAG_COMPENSATED)
ZERO_LEVEL = float(_k.ZERO_LEVEL)  # |u| below this (level units) is no demand
TIE_LEVEL = float(_k.TIE_LEVEL)  # added in m₂ = floor(|r| + half + this): exact ties count whole


# --------------------------------------------------------------------------- parameters


def _number(owner: str, name: str, value, unit: str, *, low: float, strict: bool) -> float:
    if not is_real(value):
        raise TypeError(f"{owner}.{name} must be a number ({unit}), got {value!r}")
    x = float(value)
    bad = not math.isfinite(x) or (x <= low if strict else x < low)
    if bad:
        what = "positive" if strict and low == 0 else f">= {low:g}"
        raise ValueError(f"{owner}.{name} must be a {what} finite number ({unit}), got {value!r}")
    return x


@dataclass(frozen=True)
class ThrustParams:
    """Thruster and vehicle for the constant-thrust fit (all checked in ``__post_init__``).

    mass_kg        m, vehicle mass (kg), > 0
    thrust_max_N   F̂, maximum thrust per axis (N), > 0
    levels         N, number of non-zero levels: thrust is L·F̂/N, L = 0..N (eq. 23), >= 1
    interval_s     ΔT, shortest switching interval (s), > 0
    threshold_Ns   γ, impulse-compensation threshold (N·s), >= 0; with the default rounding
                   "nearest" a γ below half a level impulse F̂·ΔT/(2N) acts as that half
    mass_flow_gps  p0, propellant mass flow at full thrust F̂ (g/s), > 0; fuel flow is
                   proportional to the thrust magnitude (p0·|F|/F̂ per axis)
    gravity_mps2   g, gravity along -z (m/s²), >= 0; 0 (default) leaves gravity out
    """

    mass_kg: float
    thrust_max_N: float
    levels: int
    interval_s: float
    threshold_Ns: float
    mass_flow_gps: float
    gravity_mps2: float = 0.0

    def __post_init__(self):
        own = "ThrustParams"
        for name, unit, low, strict in (
            ("mass_kg", "kg", 0.0, True),
            ("thrust_max_N", "N", 0.0, True),
            ("interval_s", "s", 0.0, True),
            ("threshold_Ns", "N·s", 0.0, False),
            ("mass_flow_gps", "g/s", 0.0, True),
            ("gravity_mps2", "m/s²", 0.0, False),
        ):
            object.__setattr__(self, name, _number(own, name, getattr(self, name), unit, low=low, strict=strict))
        n = self.levels
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
            raise TypeError(f"{own}.levels must be an integer, got {n!r}")
        if not 1 <= int(n) <= 2**30:
            raise ValueError(f"{own}.levels must be an integer in [1, 2**30], got {n!r}")
        object.__setattr__(self, "levels", int(n))
        q = self.thrust_max_N * self.interval_s
        if not (q > 0.0 and math.isfinite(self.levels / q) and math.isfinite(q)):
            raise ValueError(f"{own}: thrust_max_N·interval_s = {q!r} N·s leaves no finite level impulse F̂·ΔT/N; "
                             "expected a product within float64's range")

    @property
    def level_thrust_N(self) -> float:
        """Thrust of one level, F̂/N (N)."""
        return self.thrust_max_N / self.levels

    @property
    def level_impulse_Ns(self) -> float:
        """Impulse of one level held for one interval, F̂·ΔT/N (N·s)."""
        return self.thrust_max_N * self.interval_s / self.levels

    @property
    def scale(self) -> float:
        """Level units per N·s, N/(F̂·ΔT) (1/(N·s)); u = J·scale is the demand in levels."""
        return float(self.levels) / (self.thrust_max_N * self.interval_s)


class PathStatus(enum.IntEnum):
    """Per-path outcome; ``success`` is OK or CAPPED."""

    OK = 0  # fitted, every interval's demand within F̂·ΔT
    SATURATED = 1  # some interval asks for more impulse than F̂·ΔT: its level is capped at N
    CAPPED = 2  # demand within F̂, but a compensation was cut at ±N and carried on
    TOO_SHORT = 3  # fewer than 2 samples, or no length to fly (cruise): nothing fitted


# --------------------------------------------------------------------------- demand

TIMINGS = ("integration", "cruise")
CELL_BYTES = 256  # host memory (B) per path and sample (or interval) while a demand is built: its (P, ·, 3) float64 arrays
ENDS = ("free", "rest")


@dataclass(frozen=True, eq=False)
class Demand:
    """Theoretical continuous thrust of P paths and its impulse per switching interval.

    Samples (K = samples per path after the time parameterisation, padded):
      positions_m (P, K, 3), sample_count (P,), step_s (P,): sample k is at k·step_s[p];
      accel_mps2 (P, K, 3): the spline's acceleration at the samples (linear between);
      force_N (P, K, 3): F* = m·(a + g·ẑ) at the samples (piecewise linear in time).
    Intervals (M = max intervals, padded with 0):
      interval_count (P,): ceil(duration/ΔT); interval j is [jΔT, (j+1)ΔT];
      impulse_Ns (P, M, 3): ∫F* dt over the interval, exact;
      abs_impulse_Ns (P, M, 3): ∫|F*| dt over the interval, exact; unresolved_intervals (P,):
        intervals where ∫|F*| - |∫F*| exceeds one level impulse F̂ΔT/N (F* reverses within
        the interval: no constant level follows it; the message says so);
      boundary_velocity_mps (P, M+1, 3): planned velocity at jΔT.
    After the last sample (t > duration) the plan holds its final velocity (F* = m·g·ẑ).
    """

    params: ThrustParams
    timing: str
    ends: str
    speed_mps: float | None
    dt_s: float
    positions_m: np.ndarray
    sample_count: np.ndarray
    step_s: np.ndarray
    accel_mps2: np.ndarray
    force_N: np.ndarray
    duration_s: np.ndarray
    interval_count: np.ndarray
    impulse_Ns: np.ndarray
    abs_impulse_Ns: np.ndarray
    unresolved_intervals: np.ndarray
    boundary_velocity_mps: np.ndarray
    velocity_start_mps: np.ndarray
    velocity_end_mps: np.ndarray
    peak_force_N: np.ndarray
    saturated: np.ndarray
    status: np.ndarray
    message: tuple

    @property
    def path_count(self) -> int:
        return self.positions_m.shape[0]

    @property
    def success(self) -> np.ndarray:
        """Per path: status OK, the demand can be fitted without saturation (False also for
        TOO_SHORT)."""
        return self.status == PathStatus.OK

    @property
    def times_s(self) -> np.ndarray:
        """Sample times (P, K) in s; NaN past each path's sample count."""
        k = np.arange(self.positions_m.shape[1])
        t = k[None, :] * self.step_s[:, None]
        return np.where(k[None, :] < self.sample_count[:, None], t, np.nan)


def _check_paths(positions, counts, dt):
    if np.iscomplexobj(positions):
        raise ValueError("positions must be real (m), got a complex array")
    try:
        x = np.asarray(positions, dtype=np.float64)
    except (TypeError, ValueError) as err:
        got = type(positions).__name__
        raise ValueError(f"positions must be a numeric array of shape (P, T, 3), got {got}") from err
    if x.ndim != 3 or x.shape[2] != 3 or x.shape[0] < 1 or x.shape[1] < 1:
        raise ValueError(f"positions must have shape (P, T, 3) with P, T >= 1, got shape {x.shape}")
    p, t, _ = x.shape
    if counts is None:
        n = np.full(p, t, dtype=np.int64)
    else:
        c = np.asarray(counts)
        if c.shape != (p,):
            raise ValueError(f"counts must have shape (P,) = ({p},), got shape {c.shape}")
        if c.dtype == bool or not np.issubdtype(c.dtype, np.integer):
            raise ValueError(f"counts must be integers, got dtype {c.dtype}")
        n = c.astype(np.int64)
        bad = np.flatnonzero((n < 0) | (n > t))
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"counts must lie in [0, T] = [0, {t}], got counts[{i}] = {int(n[i])}")
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.integer, np.floating)):
        raise ValueError(f"dt must be a positive finite number (s), got {dt!r}")
    if not (math.isfinite(float(dt)) and float(dt) > 0):
        raise ValueError(f"dt must be a positive finite number (s), got {dt!r}")
    valid = np.arange(t)[None, :] < n[:, None]
    finite = np.isfinite(x).all(axis=2) | ~valid
    if not finite.all():
        i, k = (int(v[0]) for v in np.nonzero(~finite))
        raise ValueError(
            f"positions must be finite in the first counts[p] samples, got {x[i, k].tolist()} at path {i}, sample {k}"
        )
    x = np.where(valid[..., None], x, 0.0)
    return x, n, float(dt)


def _max_cells(paths: int) -> float:
    """The most samples (or intervals) per path that ``paths`` paths fit in free host memory
    (infinite where that cannot be told)."""
    _device.init()
    free = _device.free_memory("cpu")
    return math.inf if free is None else free / (CELL_BYTES * max(paths, 1))


def _resample_cruise(x, n, dt, speed):
    """Resample each path at constant speed along its polyline: (x', n', step')."""
    p = x.shape[0]
    seg = np.linalg.norm(np.diff(x, axis=1), axis=2)
    seg = np.where(np.arange(x.shape[1] - 1)[None, :] < (n - 1)[:, None], seg, 0.0)
    length = seg.sum(axis=1)
    ok = (n >= 2) & (length > 0)
    want = np.where(ok, length / (speed * dt), 0.0)
    most = _max_cells(p)
    if float(want.max(initial=0.0)) > most:
        raise ValueError(f"timing='cruise' at speed={speed!r} m/s and dt={dt!r} s resamples the longest path "
                         f"({float(length.max()):.4g} m) into {float(want.max()):.3g} samples; expected at most "
                         f"{most:.3g} for {p} paths in this host's free memory (a higher speed or a longer dt)")
    n_new = np.where(ok, np.maximum(2, np.ceil(want - 1e-9).astype(np.int64) + 1), np.minimum(n, 1))
    step = np.where(ok, length / (speed * np.maximum(n_new - 1, 1)), dt)
    k_max = int(max(1, n_new.max()))
    out = np.zeros((p, k_max, 3))
    for i in range(p):
        if not ok[i]:
            out[i, : n_new[i]] = x[i, : n_new[i]]
            continue
        s = np.concatenate([[0.0], np.cumsum(seg[i, : n[i] - 1])])
        q = np.linspace(0.0, length[i], int(n_new[i]))
        for a in range(3):
            out[i, : n_new[i], a] = np.interp(q, s, x[i, : n[i], a])
    return out, n_new, step, length


def _spline_moments(x, n, h, ends):
    """Second derivatives M (P, K, 3) of the cubic spline through the samples.

    Interior rows: M[k-1] + 4 M[k] + M[k+1] = 6 (x[k+1] - 2 x[k] + x[k-1]) / h²
    (the spline's moment equations: a compact, tridiagonal, second-order difference).
    ends "free": M[0] = M[n-1] = 0 (natural spline); "rest": x'(0) = x'(T) = 0 (clamped).
    """
    p, k_max, _ = x.shape
    k = np.arange(k_max)[None, :]
    last = (n - 1)[:, None]
    valid = (n >= 2)[:, None]
    interior = valid & (k >= 1) & (k <= last - 1)
    first = valid & (k == 0)
    end = valid & (k == last)
    sub = np.where(interior, 1.0, 0.0)
    dia = np.where(interior, 4.0, 1.0)
    sup = np.where(interior, 1.0, 0.0)
    h2 = (h * h)[:, None, None]
    rhs = np.zeros_like(x)
    if k_max >= 3:
        rhs[:, 1:-1] = 6.0 * (x[:, 2:] - 2.0 * x[:, 1:-1] + x[:, :-2]) / h2
    rhs = np.where(interior[..., None], rhs, 0.0)
    if ends == "rest" and k_max >= 2:
        d0 = 6.0 * (x[:, 1] - x[:, 0]) / h2[:, 0]
        rows = np.arange(p)
        li = np.maximum(n - 1, 1)
        d1 = -6.0 * (x[rows, li] - x[rows, li - 1]) / h2[:, 0]
        dia = np.where(first | end, 2.0, dia)
        sup = np.where(first, 1.0, sup)
        sub = np.where(end, 1.0, sub)
        rhs = np.where(first[..., None], d0[:, None, :], rhs)
        rhs = np.where(end[..., None], d1[:, None, :], rhs)
    # Thomas algorithm, vectorised over paths and axes (diagonally dominant: no pivoting).
    cp = np.zeros((p, k_max))
    dp = np.zeros_like(x)
    cp[:, 0] = sup[:, 0] / dia[:, 0]
    dp[:, 0] = rhs[:, 0] / dia[:, 0, None]
    for i in range(1, k_max):
        w = dia[:, i] - sub[:, i] * cp[:, i - 1]
        cp[:, i] = sup[:, i] / w
        dp[:, i] = (rhs[:, i] - sub[:, i, None] * dp[:, i - 1]) / w[:, None]
    m = np.zeros_like(x)
    m[:, -1] = dp[:, -1]
    for i in range(k_max - 2, -1, -1):
        m[:, i] = dp[:, i] - cp[:, i, None] * m[:, i + 1]
    return m


def _locate(t, h, n):
    """Spline segment k and offset tau (s) of times t (P, Q), clamped to [0, duration]."""
    dur = (np.maximum(n, 1) - 1) * h
    tc = np.clip(t, 0.0, dur[:, None])
    k = np.floor(tc / h[:, None]).astype(np.int64)
    k = np.clip(k, 0, np.maximum(n - 2, 0)[:, None])
    return k, tc - k * h[:, None]


def _gather(a, k):
    """a[p, k[p, q]] for a (P, K, ...) and k (P, Q), with k clipped into range."""
    k = np.clip(k, 0, a.shape[1] - 1)
    return a[np.arange(a.shape[0])[:, None], k]


def _spline_velocity(x, m, h, n, t):
    """Velocity (P, Q, 3) of the spline at times t (P, Q); held constant after the end."""
    k, tau = _locate(t, h, n)
    x0, x1, m0, m1 = _gather(x, k), _gather(x, k + 1), _gather(m, k), _gather(m, k + 1)
    hh = h[:, None, None]
    tt = tau[..., None]
    return (x1 - x0) / hh - hh * (2.0 * m0 + m1) / 6.0 + m0 * tt + (m1 - m0) * tt * tt / (2.0 * hh)


def _abs_mean(a, b):
    """Mean of |f| over a unit interval where f is linear from a to b (exact)."""
    s = np.abs(a) + np.abs(b)
    same = a * b >= 0.0
    with np.errstate(invalid="ignore", divide="ignore"):
        cross = np.where(s > 0, (a * a + b * b) / (2.0 * np.where(s > 0, s, 1.0)), 0.0)
    return np.where(same, 0.5 * s, cross)


def _abs_antiderivative(f, h, n, t, hold):
    """∫_0^t |F*| dt (P, Q, 3) for F* piecewise linear between samples, F* = hold after the end."""
    p, k_max, _ = f.shape
    seg = np.zeros_like(f)
    if k_max >= 2:
        full = h[:, None, None] * _abs_mean(f[:, :-1], f[:, 1:])
        live = (np.arange(k_max - 1)[None, :] < (n - 1)[:, None])[..., None]
        seg[:, 1:] = np.where(live, full, 0.0)
    cum = np.cumsum(seg, axis=1)  # cum[:, k] = ∫ from 0 to sample k
    k, tau = _locate(t, h, n)
    f0, f1 = _gather(f, k), _gather(f, k + 1)
    tt = tau[..., None]
    ft = f0 + (f1 - f0) * tt / h[:, None, None]
    part = tt * _abs_mean(f0, ft)
    part = np.where((n >= 2)[:, None, None], part, 0.0)
    dur = (np.maximum(n, 1) - 1) * h
    after = np.maximum(t - dur[:, None], 0.0)[..., None] * np.abs(hold)[:, None, :]
    return _gather(cum, k) + part + after


@np.errstate(over="ignore", invalid="ignore")  # a demand beyond float64 is raised below, by name
def thrust_demand(
    positions,
    counts=None,
    dt: float = 1.0,
    params: ThrustParams | None = None,
    *,
    timing: str = "integration",
    speed: float | None = None,
    ends: str = "free",
) -> Demand:
    """Theoretical thrust F*(t) = m·(a(t) + g·ẑ) of traced paths, and its impulse per ΔT.

    positions (P, T, 3) m, padded; counts (P,) int samples per path (None: all T);
    dt (s): the tracer's step, sample k of a path is at time k·dt.

    timing (how the samples are placed in time):
      "integration" (default): t_k = k·dt, the tracer's own time. Default because it
        needs no extra parameter and no resampling: the path is flown as traced, at the
        field's speed (slower where the flow is slowed near obstacles).
      "cruise": each path resampled at constant speed ``speed`` (m/s) along its polyline
        arc length: n' = ceil(L/(V·dt)) + 1 points equally spaced in length, time step
        L/(V·(n'-1)) <= dt.
    ends (end conditions of the motion):
      "free" (default): the natural cubic spline (zero acceleration at both ends); the
        vehicle enters the path with the spline's initial velocity and leaves with its
        final one. Default because a traced path is flown at speed from its first sample.
      "rest": the clamped spline with zero velocity at both ends (starts and ends at
        rest); the speed-up and the stop then happen within the first and last samples.
    Acceleration: the cubic spline through the samples, i.e. the compact second-order
    difference M[k-1] + 4M[k] + M[k+1] = 6·δ²x[k]/h² with the end rows above. The spline
    passes through every sample, so F* is exactly the thrust that flies the samples; F*
    is piecewise linear in time and is integrated exactly over each ΔT (finer or coarser
    than the samples). After the last sample the plan holds its final velocity.
    """
    if not isinstance(params, ThrustParams):
        raise TypeError(f"params must be a ThrustParams, got {type(params).__name__}")
    if timing not in TIMINGS:
        raise ValueError(f"timing must be one of {', '.join(TIMINGS)}; got {timing!r}")
    if ends not in ENDS:
        raise ValueError(f"ends must be one of {', '.join(ENDS)}; got {ends!r}")
    x, n, dt = _check_paths(positions, counts, dt)
    n_in = n
    if timing == "cruise":
        if speed is None or isinstance(speed, bool) or not isinstance(speed, (int, float, np.integer, np.floating)):
            raise ValueError(f"speed must be a positive finite number (m/s) with timing='cruise', got {speed!r}")
        if not (math.isfinite(float(speed)) and float(speed) > 0):
            raise ValueError(f"speed must be a positive finite number (m/s) with timing='cruise', got {speed!r}")
        speed = float(speed)
        x, n, h, _ = _resample_cruise(x, n, dt, speed)
    else:
        if speed is not None:
            raise ValueError(f"speed is used only with timing='cruise'; got speed={speed!r} with timing={timing!r}")
        h = np.full(x.shape[0], dt)
    p = x.shape[0]
    prm = params
    g = np.array([0.0, 0.0, prm.gravity_mps2])
    m = _spline_moments(x, n, h, ends)
    live_k = (np.arange(x.shape[1])[None, :] < n[:, None])[..., None]
    accel = np.where(live_k, m, 0.0)
    force = np.where(live_k, prm.mass_kg * (m + g), 0.0)
    short = n < 2
    duration = np.where(short, 0.0, (n - 1) * h)
    longest = float(duration.max(initial=0.0))
    most = _max_cells(p)
    if longest / prm.interval_s > most:
        raise ValueError(f"interval_s={prm.interval_s!r} s splits the longest path ({longest:.4g} s) into "
                         f"{longest / prm.interval_s:.3g} intervals; expected at most {most:.3g} for {p} paths in "
                         "this host's free memory (a longer interval_s, or fewer paths per call)")
    count = np.where(short, 0, np.ceil(duration / prm.interval_s - 1e-9).astype(np.int64))
    count = np.maximum(count, np.where(short, 0, 1))
    m_max = int(count.max(initial=0))
    bounds = np.arange(m_max + 1)[None, :] * prm.interval_s * np.ones((p, 1))
    vel = _spline_velocity(x, m, h, n, bounds)
    vel = np.where((~short)[:, None, None], vel, 0.0)
    hold = np.tile(prm.mass_kg * g, (p, 1))
    if m_max:
        impulse = prm.mass_kg * np.diff(vel, axis=1) + prm.mass_kg * g * prm.interval_s
        a_int = np.diff(_abs_antiderivative(force, h, n, bounds, hold), axis=1)
    else:
        impulse = np.zeros((p, 0, 3))
        a_int = np.zeros((p, 0, 3))
    live_j = (np.arange(m_max)[None, :] < count[:, None])[..., None]
    impulse = np.where(live_j, impulse, 0.0)
    a_int = np.where(live_j, a_int, 0.0)
    bad = ~(np.isfinite(impulse) & np.isfinite(a_int)).all(axis=2)
    if bad.any():
        i, j = (int(v[0]) for v in np.nonzero(bad))
        raise ValueError(f"the thrust demand of path {i} is not finite at interval {j} (impulse "
                         f"{impulse[i, j].tolist()} N·s): positions and dt must give accelerations within float64's "
                         f"range (positions up to {np.abs(x[i, : n[i]]).max():.3g} m, step {h[i]:.3g} s)")
    # ∫|F*| - |∫F*|: what F* reversing within an interval cancels, which no constant level
    # can follow; over one level impulse the fit (and the flight) misses that motion
    cancelled = a_int - np.abs(impulse)
    unresolved = (cancelled > prm.level_impulse_Ns).any(axis=2)
    ends_t = np.stack([np.zeros(p), duration], axis=1)
    v_ends = np.where((~short)[:, None, None], _spline_velocity(x, m, h, n, ends_t), 0.0)
    peak = np.abs(force).max(axis=1) if x.shape[1] else np.zeros((p, 3))
    sat_axis = np.abs(impulse * prm.scale) > prm.levels  # as the kernel's FLAG_SATURATED
    sat = sat_axis.any(axis=2)
    status = np.full(p, int(PathStatus.OK), dtype=np.int64)
    msgs = []
    for i in range(p):
        if short[i]:
            status[i] = PathStatus.TOO_SHORT
            if n_in[i] >= 2:
                msgs.append("too short: the path has no length to fly at constant speed")
            else:
                msgs.append(f"too short: {int(n_in[i])} sample(s), at least 2 are needed")
            continue
        k = int(sat[i].sum())
        if k:
            status[i] = PathStatus.SATURATED
            on = "".join(AXES[a] for a in range(3) if sat_axis[i, :, a].any())
            msgs.append(
                f"saturated: {k} of {int(count[i])} intervals (axes {on}) ask for more than F̂·ΔT = "
                f"{prm.thrust_max_N * prm.interval_s:g} N·s "
                f"(peak |F*| {peak[i].max():.4g} N > F̂ = {prm.thrust_max_N:g} N)"
            )
        else:
            notes = []
            if peak[i].max() > prm.thrust_max_N:
                notes.append(f"though |F*| peaks at {peak[i].max():.4g} N > F̂ = {prm.thrust_max_N:g} N inside an interval")
            k = int(unresolved[i].sum())
            if k:
                notes.append(
                    f"though in {k} of {int(count[i])} intervals F* reverses and cancels more than one level impulse "
                    f"(up to {cancelled[i].max():.4g} N·s > F̂·ΔT/N = {prm.level_impulse_Ns:.4g} N·s), which no "
                    "constant level follows: a shorter interval_s resolves it"
                )
            msgs.append("ok: every interval within F̂·ΔT, " + "; ".join(notes) if notes else "ok")
    return Demand(
        params=prm,
        timing=timing,
        ends=ends,
        speed_mps=speed,
        dt_s=dt,
        positions_m=x,
        sample_count=n,
        step_s=h,
        accel_mps2=accel,
        force_N=force,
        duration_s=duration,
        interval_count=count,
        impulse_Ns=impulse,
        abs_impulse_Ns=a_int,
        unresolved_intervals=unresolved.sum(axis=1),
        boundary_velocity_mps=vel,
        velocity_start_mps=v_ends[:, 0],
        velocity_end_mps=v_ends[:, 1],
        peak_force_N=peak,
        saturated=sat,
        status=status,
        message=tuple(msgs),
    )


# --------------------------------------------------------------------------- fitting

STRATEGIES = ("none", "threshold", "every")
ROUNDINGS = {"nearest": 0.5, "floor": 0.0}  # m₂ = floor(|r| + half)
ERROR_SCOPES = ("path", "arc")


@dataclass(frozen=True, eq=False)
class ThrustFit:
    """Fitted constant-thrust law of P paths × 3 axes over M intervals (padded with 0).

    level (P, M, 3) int: signed level L, thrust L·F̂/N on [jΔT, (j+1)ΔT];
    error_Ns (P, M, 3): accumulated impulse error Σ(∫F* - F·ΔT) after interval j, since the
      path's start (error_scope "path") or its thrust arc's ("arc");
    flags (P, M, 3): bits 1 saturated, 2 capped, 4 compensated;
    arc (P, M, 3): thrust-arc index per axis (-1: no demand in the interval);
    axis_status (P, 3): OR of the flags of each (path, axis), as the kernel writes it;
    switch_count (P, 3), fuel_g (P,), fuel_continuous_g (P,), saturated_intervals (P,),
    capped_intervals (P,); total_impulse_error_Ns (P, 3) and peak_impulse_error_Ns (P, 3):
    the path's running sum Σ(∫F* - F·ΔT) at its end and its largest |·| (in either scope:
    m·(v_plan - v_fly) at the end is the total),
    status (P,) PathStatus values, message (P,) text.
    """

    demand: Demand
    strategy: str
    threshold_Ns: float
    rounding: str
    error_scope: str
    device: str
    level: np.ndarray
    error_Ns: np.ndarray
    flags: np.ndarray
    arc: np.ndarray
    axis_status: np.ndarray
    switch_count: np.ndarray
    fuel_g: np.ndarray
    fuel_continuous_g: np.ndarray
    total_impulse_error_Ns: np.ndarray
    peak_impulse_error_Ns: np.ndarray
    saturated_intervals: np.ndarray
    capped_intervals: np.ndarray
    status: np.ndarray
    message: tuple

    @property
    def params(self) -> ThrustParams:
        return self.demand.params

    @property
    def success(self) -> np.ndarray:
        return (self.status == PathStatus.OK) | (self.status == PathStatus.CAPPED)

    @property
    def base_level(self) -> np.ndarray:
        """The eq.-24 levels (P, M, 3) before compensation, s·min(floor(N|J|/(F̂ΔT)), N)."""
        return _base_level(self.demand)

    @property
    def thrust_N(self) -> np.ndarray:
        """Fitted thrust (P, M, 3) in N."""
        return self.level * self.params.level_thrust_N

    @property
    def fuel_saving_g(self) -> np.ndarray:
        """Fuel of the continuous thrust minus that of the fitted law (P,) in g (eq. 50)."""
        return self.fuel_continuous_g - self.fuel_g

    def switches(self, path: int, axis: int) -> list[tuple[float, int]]:
        """Switch events (time s, signed level) of one axis: eq. 54, plus the final cut-off."""
        return switch_law(self, path, axis)

    def arcs(self, path: int, axis: int) -> list[dict]:
        """Thrust arcs of one axis with their impulse errors (eqs. 31, 40, 49) in N·s."""
        path = _index("path", path, self.demand.path_count)
        axis = _index("axis", axis, 3)
        q = self.params.level_impulse_Ns
        m = int(self.demand.interval_count[path])
        ids = self.arc[path, :m, axis]
        base = _base_level(self.demand, (path, slice(0, m), axis))
        out = []
        for i in np.unique(ids[ids >= 0]):
            js = np.flatnonzero(ids == i)
            lo, hi = int(js[0]), int(js[-1])
            dem = self.demand.impulse_Ns[path, lo : hi + 1, axis]
            out.append(
                {
                    "arc": int(i),
                    "first": lo,
                    "last": hi,
                    "start_s": lo * self.params.interval_s,
                    "end_s": (hi + 1) * self.params.interval_s,
                    "sign": int(np.sign(dem.sum())),
                    "demand_Ns": float(dem.sum()),
                    "rounding_error_Ns": float(dem.sum() - q * base[lo : hi + 1].sum()),
                    "error_Ns": float(dem.sum() - q * self.level[path, lo : hi + 1, axis].sum()),
                    "compensations": int(((self.flags[path, lo : hi + 1, axis] & FLAG_COMPENSATED) > 0).sum()),
                }
            )
        return out


def _fit_options(demand, strategy, threshold, rounding, error_scope):
    if not isinstance(demand, Demand):
        raise TypeError(f"demand must be a Demand (from thrust_demand), got {type(demand).__name__}")
    if not isinstance(strategy, str) or strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {', '.join(STRATEGIES)}; got {strategy!r}")
    if not isinstance(rounding, str) or rounding not in ROUNDINGS:
        raise ValueError(f"rounding must be one of {', '.join(ROUNDINGS)}; got {rounding!r}")
    if not isinstance(error_scope, str) or error_scope not in ERROR_SCOPES:
        raise ValueError(f"error_scope must be one of {', '.join(ERROR_SCOPES)}; got {error_scope!r}")
    if strategy == "threshold":
        gamma = demand.params.threshold_Ns if threshold is None else _number(
            "fit_thrust", "threshold", threshold, "N·s", low=0.0, strict=False
        )
    else:
        if threshold is not None:
            raise ValueError(f"threshold is used only with strategy='threshold'; got threshold={threshold!r}")
        gamma = 0.0 if strategy == "every" else math.inf
    mode = 0 if strategy == "none" else 1
    thr = gamma * demand.params.scale if math.isfinite(gamma) else 0.0
    # "floor" is the literal reading: eqs. 29-30 pay an error past γ > 0 with one level, eqs.
    # 35/44 with its integer part; "nearest" rounds (an error under half a level pays none)
    least = 1.0 if thr > 0.0 and rounding == "floor" else 0.0
    return gamma, mode, thr, ROUNDINGS[rounding], least, int(error_scope == "arc")


def _base_level(demand, sl=slice(None)):
    """Signed eq.-24 levels s·min(floor|u|, N) of demand.impulse_Ns[sl] (int32)."""
    prm = demand.params
    u = demand.impulse_Ns[sl] * prm.scale
    s = np.where(u > ZERO_LEVEL, 1.0, np.where(u < -ZERO_LEVEL, -1.0, 0.0))
    return (s * np.minimum(np.floor(np.abs(u)), prm.levels)).astype(np.int32)


def _finish(demand, strategy, gamma, rounding, error_scope, device, level, error_lv, flags, arc, axis_status):
    prm = demand.params
    level = np.asarray(level, dtype=np.int32)
    flags = np.asarray(flags, dtype=np.int32)
    p, m, _ = level.shape
    if m:
        # events: first level, every change, and the cut-off after the last interval
        switches = (level[:, 0] != 0) + (level[:, 1:] != level[:, :-1]).sum(axis=1) + (level[:, -1] != 0)
    else:
        switches = np.zeros((p, 3), np.int64)
    fuel = prm.mass_flow_gps * prm.interval_s * np.abs(level).sum(axis=(1, 2), dtype=np.int64) / prm.levels
    fuel_cont = prm.mass_flow_gps / prm.thrust_max_N * demand.abs_impulse_Ns.sum(axis=(1, 2))
    error = error_lv / prm.scale
    cnt = demand.interval_count
    run = error
    if error_scope == "arc" and m:
        # the error restarts at each arc; the path's own running sum Σ(J - F·ΔT) is what flies
        live = (np.arange(m)[None, :] < cnt[:, None])[..., None]
        run = np.cumsum(np.where(live, demand.impulse_Ns * prm.scale - level, 0.0), axis=1) / prm.scale
    last = np.maximum(cnt - 1, 0)
    total = np.where((cnt > 0)[:, None], run[np.arange(p), last] if m else 0.0, 0.0)
    peak = np.abs(run).max(axis=1) if m else np.zeros((p, 3))
    any_flag = np.bitwise_or.reduce(flags, axis=2) if m else np.zeros((p, 0), np.int32)
    sat = ((any_flag & FLAG_SATURATED) > 0).sum(axis=1)
    cap = ((any_flag & FLAG_CAPPED) > 0).sum(axis=1)
    axis_status = np.asarray(axis_status, dtype=np.int32)
    path_flags = np.bitwise_or.reduce(axis_status, axis=1)
    status = np.full(p, int(PathStatus.OK), dtype=np.int64)
    msgs = []
    for i in range(p):
        if demand.status[i] == PathStatus.TOO_SHORT:
            status[i] = PathStatus.TOO_SHORT
            msgs.append(demand.message[i])
        elif path_flags[i] & FLAG_SATURATED:
            status[i] = PathStatus.SATURATED
            msgs.append(f"{demand.message[i]}; those levels are capped at N = {prm.levels}")
        elif path_flags[i] & FLAG_CAPPED:
            status[i] = PathStatus.CAPPED
            msgs.append(f"capped: {int(cap[i])} compensation(s) cut at ±N = {prm.levels}, the rest carried on")
        else:
            msgs.append(demand.message[i])
    return ThrustFit(
        demand=demand,
        strategy=strategy,
        threshold_Ns=gamma,
        rounding=rounding,
        error_scope=error_scope,
        device=device,
        level=level,
        error_Ns=error,
        flags=flags,
        arc=np.asarray(arc, dtype=np.int32),
        axis_status=axis_status,
        switch_count=switches,
        fuel_g=fuel,
        fuel_continuous_g=fuel_cont,
        total_impulse_error_Ns=total,
        peak_impulse_error_Ns=peak,
        saturated_intervals=sat,
        capped_intervals=cap,
        status=status,
        message=tuple(msgs),
    )


def fit_thrust(
    demand: Demand,
    *,
    strategy: str = "threshold",
    threshold: float | None = None,
    rounding: str = "nearest",
    error_scope: str = "path",
    device: str | None = None,
) -> ThrustFit:
    """Fit the constant-thrust law of every path and axis in one Warp launch.

    strategy: "threshold" (default: the paper's γ-threshold compensation, γ =
    ``threshold`` N·s or ``demand.params.threshold_Ns``), "every" (γ = 0: compensate at
    every interval) or "none" (eq.-24 level per interval, no compensation).
    rounding: m₂ = the nearest integer to |r| ("nearest", default; a threshold below half a
    level impulse then acts as half a level impulse) or its integer part and at least one
    ("floor", the paper's literal eqs. 29-30 and 35/44), r the accumulated error in level
    impulses. error_scope: the error is
    carried along the whole path ("path", default) or restarted at each thrust arc
    ("arc", the paper's per-arc reading). device: a Warp device name (None: "cpu").
    Per interval j, per (path, axis), in level units (u = J·N/(F̂ΔT), e the carried error):
      l = sgn(u)·min(floor|u|, N)                 (eq. 24, signed; saturated if |u| > N)
      r = e + u - l                               (error if no compensation)
      if compensating and |r| > γ·N/(F̂ΔT):       (eqs. 29, 38, 47)
          l = clip(l + sgn(r)·m₂, -N, N),  m₂ = floor(|r| + ½) ("nearest": a γ below half a
              level acts as half a level) or max(floor(|r|), 1) ("floor", γ > 0)  (eqs. 30, 35, 39, 44, 48)
      e = e + u - l
    """
    gamma, mode, thr, half, least, reset = _fit_options(demand, strategy, threshold, rounding, error_scope)
    name = _device.resolve_device(device)
    p, m = demand.path_count, demand.impulse_Ns.shape[1]
    shape = (p, m, 3)
    with wp.ScopedDevice(name):
        impulse = wp.array(np.ascontiguousarray(demand.impulse_Ns), dtype=wp.float64)
        count = wp.array(demand.interval_count.astype(np.int32), dtype=wp.int32)
        level = wp.zeros(shape, dtype=wp.int32)
        error = wp.zeros(shape, dtype=wp.float64)
        flags = wp.zeros(shape, dtype=wp.int32)
        arc = wp.full(shape, -1, dtype=wp.int32)
        status = wp.zeros((p, 3), dtype=wp.int32)
        wp.launch(
            _k.fit_thrust,
            dim=(p, 3),
            inputs=[
                impulse,
                count,
                wp.float64(demand.params.scale),
                int(demand.params.levels),
                wp.float64(thr),
                wp.float64(half),
                wp.float64(least),
                int(mode),
                int(reset),
            ],
            outputs=[level, error, flags, arc, status],
        )
        out = [a.numpy() for a in (level, error, flags, arc, status)]
    return _finish(demand, strategy, gamma, rounding, error_scope, name, *out)


def fit_reference(
    demand: Demand,
    *,
    strategy: str = "threshold",
    threshold: float | None = None,
    rounding: str = "nearest",
    error_scope: str = "path",
) -> ThrustFit:
    """The same fit as ``fit_thrust`` in plain NumPy float64 (vectorised over paths and
    axes, sequential over intervals), with the same operations in the same order, so
    that levels, flags and errors agree exactly with the kernel."""
    gamma, mode, thr, half, least, reset = _fit_options(demand, strategy, threshold, rounding, error_scope)
    p, m = demand.path_count, demand.impulse_Ns.shape[1]
    n = float(demand.params.levels)
    scale = demand.params.scale
    level = np.zeros((p, m, 3), np.int32)
    error = np.zeros((p, m, 3))
    flags = np.zeros((p, m, 3), np.int32)
    arc = np.full((p, m, 3), -1, np.int32)
    seen = np.zeros((p, 3), np.int32)
    e = np.zeros((p, 3))
    prev = np.zeros((p, 3))
    arc_id = np.full((p, 3), -1, np.int64)
    for j in range(m):
        live = (j < demand.interval_count)[:, None] & np.ones((1, 3), bool)
        u = demand.impulse_Ns[:, j, :] * scale
        s = np.where(u > ZERO_LEVEL, 1.0, np.where(u < -ZERO_LEVEL, -1.0, 0.0))
        change = live & (s != prev)
        arc_id = np.where(change & (s != 0.0), arc_id + 1, arc_id)
        if reset:
            e = np.where(change, 0.0, e)
        prev = np.where(change, s, prev)
        f = np.where(np.abs(u) > n, FLAG_SATURATED, 0)
        lv = s * np.minimum(np.floor(np.abs(u)), n)
        if mode == 1:
            r = e + u - lv
            trig = np.abs(r) > thr
            m2 = np.maximum(np.floor(np.abs(r) + half + TIE_LEVEL), least)
            lc = np.where(r > 0.0, lv + m2, lv - m2)
            hi, lo = lc > n, lc < -n
            lc = np.where(hi, n, np.where(lo, -n, lc))
            f = f | np.where(trig & (hi | lo), FLAG_CAPPED, 0)
            f = f | np.where(trig & (lc != lv), FLAG_COMPENSATED, 0)
            lv = np.where(trig, lc, lv)
        e_new = e + u - lv
        e = np.where(live, e_new, e)
        level[:, j] = np.where(live, lv, 0).astype(np.int32)
        error[:, j] = np.where(live, e_new, 0.0)
        flags[:, j] = np.where(live, f, 0)
        arc[:, j] = np.where(live & (s != 0.0), arc_id, -1)
        seen |= flags[:, j]
    return _finish(demand, strategy, gamma, rounding, error_scope, "numpy", level, error, flags, arc, seen)


# --------------------------------------------------------------------------- the proof of a fit


@dataclass(frozen=True, eq=False)
class Flight:
    """A point mass flown exactly under a fitted law, against the planned samples.

    positions_m (P, K, 3) at the sample times; boundary_velocity_mps (P, M+1, 3) at jΔT;
    deviation_m (P, K) distance to the planned sample (NaN past the sample count);
    max_deviation_m, rms_deviation_m, final_error_m (at the last sample) (P,) in m;
    final_velocity_error_mps (P,) at the last sample. Impulse errors, switches and fuel
    are those of ``fit``.
    """

    fit: ThrustFit
    positions_m: np.ndarray
    boundary_velocity_mps: np.ndarray
    deviation_m: np.ndarray
    max_deviation_m: np.ndarray
    rms_deviation_m: np.ndarray
    final_error_m: np.ndarray
    final_velocity_error_mps: np.ndarray

    @property
    def status(self) -> np.ndarray:
        """Per-path PathStatus values, those of the fit."""
        return self.fit.status

    @property
    def message(self) -> tuple:
        return self.fit.message

    def summary(self, path: int) -> dict:
        """The proof of a fit for one path: deviations (m), impulse errors (N·s), switches, fuel (g)."""
        f = self.fit
        path = _index("path", path, f.demand.path_count)
        return {
            "path": int(path),
            "status": PathStatus(int(f.status[path])).name.lower(),
            "max_deviation_m": float(self.max_deviation_m[path]),
            "rms_deviation_m": float(self.rms_deviation_m[path]),
            "final_error_m": float(self.final_error_m[path]),
            "total_impulse_error_Ns": float(np.abs(f.total_impulse_error_Ns[path]).max()),
            "peak_impulse_error_Ns": float(f.peak_impulse_error_Ns[path].max()),
            "switches": int(f.switch_count[path].sum()),
            "fuel_g": float(f.fuel_g[path]),
            "fuel_continuous_g": float(f.fuel_continuous_g[path]),
        }


def fly(fit: ThrustFit) -> Flight:
    """Fly a point mass under the fitted piecewise-constant thrust, exactly.

    Starts at the first planned sample with the planned initial velocity; per interval
    a = F/m - g·ẑ is constant, so v and x are integrated in closed form
    (x += v·τ + a·τ²/2). Deviations are measured at the planned sample times.
    """
    if not isinstance(fit, ThrustFit):
        raise TypeError(f"fit must be a ThrustFit, got {type(fit).__name__}")
    d = fit.demand
    prm = d.params
    p, k_max, _ = d.positions_m.shape
    m = fit.level.shape[1]
    dT = prm.interval_s
    g = np.array([0.0, 0.0, prm.gravity_mps2])
    acc = fit.level * (prm.level_thrust_N / prm.mass_kg) - g
    live = (np.arange(m)[None, :] < d.interval_count[:, None])[..., None]
    acc = np.where(live, acc, 0.0)
    v0 = d.velocity_start_mps
    x0 = d.positions_m[:, 0]
    vb = v0[:, None] + np.concatenate([np.zeros((p, 1, 3)), np.cumsum(acc * dT, axis=1)], axis=1)
    step = vb[:, :-1] * dT + 0.5 * acc * dT * dT
    xb = x0[:, None] + np.concatenate([np.zeros((p, 1, 3)), np.cumsum(step, axis=1)], axis=1)
    kk = np.arange(k_max)
    t = kk[None, :] * d.step_s[:, None]
    j = np.clip(np.floor(t / dT).astype(np.int64), 0, np.maximum(d.interval_count - 1, 0)[:, None])
    tau = (t - j * dT)[..., None]
    if m:
        aj = _gather(acc, j)
    else:
        aj = np.zeros((p, k_max, 3))
    pos = _gather(xb, j) + _gather(vb, j) * tau + 0.5 * aj * tau * tau
    vel = _gather(vb, j) + aj * tau
    valid = (kk[None, :] < d.sample_count[:, None]) & (d.interval_count > 0)[:, None]
    dev = np.where(valid, np.linalg.norm(pos - d.positions_m, axis=2), np.nan)
    rows = np.arange(p)
    lastk = np.maximum(d.sample_count - 1, 0)
    with np.errstate(invalid="ignore"):
        has = valid.any(axis=1)
        mx = np.where(has, np.nanmax(np.where(valid, dev, -np.inf), axis=1), np.nan)
        mean_sq = np.where(valid, dev * dev, 0.0).sum(axis=1) / np.maximum(valid.sum(axis=1), 1)
        rms = np.where(has, np.sqrt(mean_sq), np.nan)
    fin = np.where(has, dev[rows, lastk], np.nan)
    fv = np.where(has, np.linalg.norm(vel[rows, lastk] - d.velocity_end_mps, axis=1), np.nan)
    return Flight(
        fit=fit,
        positions_m=np.where(valid[..., None], pos, np.nan),
        boundary_velocity_mps=vb,
        deviation_m=dev,
        max_deviation_m=mx,
        rms_deviation_m=rms,
        final_error_m=fin,
        final_velocity_error_mps=fv,
    )


# --------------------------------------------------------------------------- comparison

TABLE_COLUMNS = (
    ("strategy", "strategy", "{}"),
    ("threshold_Ns", "γ (N·s)", "{:.4g}"),
    ("max_deviation_m", "max dev (m)", "{:.4g}"),
    ("rms_deviation_m", "rms dev (m)", "{:.4g}"),
    ("final_error_m", "final err (m)", "{:.4g}"),
    ("peak_impulse_error_Ns", "peak |ΔI| (N·s)", "{:.4g}"),
    ("switches", "switches", "{}"),
    ("fuel_g", "fuel (g)", "{:.4g}"),
    ("fuel_continuous_g", "fuel F* (g)", "{:.4g}"),
    ("saturated_intervals", "saturated", "{}"),
)


def compare_strategies(
    demand: Demand,
    thresholds=None,
    *,
    rounding: str = "nearest",
    error_scope: str = "path",
    device: str | None = None,
) -> list[dict]:
    """Rows comparing "none", "every" (γ = 0) and "threshold" for each γ in ``thresholds``
    (N·s; None: 1, 2 and 4 level impulses F̂ΔT/N). Each row aggregates the fitted paths
    (TOO_SHORT ones left out): max of the max deviations, RMS over all samples, max final
    error, max peak |accumulated impulse error|, and sums of switches, fuel (g),
    continuous-thrust fuel (g) and saturated intervals."""
    if not isinstance(demand, Demand):
        raise TypeError(f"demand must be a Demand (from thrust_demand), got {type(demand).__name__}")
    q = demand.params.level_impulse_Ns
    if thresholds is not None and not is_sequence(thresholds):
        raise TypeError(f"thresholds must be a list of numbers (N·s) or None, got {thresholds!r}")
    gammas = ([q, 2 * q, 4 * q] if thresholds is None
              else [_number("compare_strategies", "thresholds", g, "N·s", low=0.0, strict=False) for g in thresholds])
    runs = [("none", None), ("every", None)] + [("threshold", g) for g in gammas]
    rows = []
    for strategy, gamma in runs:
        fit = fit_thrust(
            demand, strategy=strategy, threshold=gamma, rounding=rounding, error_scope=error_scope, device=device
        )
        fl = fly(fit)
        ok = fit.status != PathStatus.TOO_SHORT
        dev = fl.deviation_m[ok]
        rows.append(
            {
                "strategy": strategy,
                "threshold_Ns": fit.threshold_Ns if strategy != "none" else float("nan"),
                "max_deviation_m": float(np.nanmax(fl.max_deviation_m[ok])) if ok.any() else float("nan"),
                "rms_deviation_m": float(np.sqrt(np.nanmean(dev * dev))) if ok.any() else float("nan"),
                "final_error_m": float(np.nanmax(fl.final_error_m[ok])) if ok.any() else float("nan"),
                "peak_impulse_error_Ns": float(fit.peak_impulse_error_Ns[ok].max()) if ok.any() else float("nan"),
                "switches": int(fit.switch_count[ok].sum()),
                "fuel_g": float(fit.fuel_g[ok].sum()),
                "fuel_continuous_g": float(fit.fuel_continuous_g[ok].sum()),
                "saturated_intervals": int(fit.saturated_intervals[ok].sum()),
                "paths": int(ok.sum()),
            }
        )
    return rows


def format_table(rows: list[dict]) -> str:
    """Text table of ``compare_strategies`` rows, one line per row."""
    cols = [c for c in TABLE_COLUMNS if rows and c[0] in rows[0]]
    cells = [[head for _, head, _ in cols]]
    for r in rows:
        line = []
        for key, _, fmt in cols:
            v = r[key]
            line.append("-" if isinstance(v, float) and math.isnan(v) else fmt.format(v))
        cells.append(line)
    width = [max(len(c[i]) for c in cells) for i in range(len(cols))]
    out = []
    for n, line in enumerate(cells):
        out.append("  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(line, width))))
        if n == 0:
            out.append("  ".join("-" * w for w in width))
    return "\n".join(out)


# --------------------------------------------------------------------------- the switch law


def _index(name: str, value, count: int) -> int:
    """``value`` as an index in [0, count), else ValueError naming ``name``."""
    if not is_integer(value, 0, count - 1):
        raise ValueError(f"{name} must be an integer in [0, {count - 1}], got {value!r}" if count else
                         f"{name} {value!r}: there are none")
    return int(value)


def switch_law(fit: ThrustFit, path: int, axis: int) -> list[tuple[float, int]]:
    """Switch events of one axis, (time s, signed level): the level changes at jΔT to the
    given level; the first event is the first non-zero level, the last the cut-off to 0."""
    path, axis = _index("path", path, fit.demand.path_count), _index("axis", axis, 3)
    m = int(fit.demand.interval_count[path])
    lv = fit.level[path, :m, axis].astype(np.int64)
    prev = np.concatenate([[0], lv])
    nxt = np.concatenate([lv, [0]])
    js = np.flatnonzero(nxt != prev)
    dT = fit.params.interval_s
    return [(float(j * dT), int(nxt[j])) for j in js]


def _fmt_num(v: float) -> str:
    return f"{v:.6g}"


def format_switch_law(fit: ThrustFit, path: int = 0) -> str:
    """The switch law of one path in the form of eq. 56, one line per axis:
    ``S_x = {[x0]; [x1]; (ΔT, 12N); (2ΔT, 13N); ...}`` with [x0], [x1] the start and end
    positions (m), jΔT the switching time and the thrust (N) held from then on."""
    d = fit.demand
    prm = fit.params
    path = _index("path", path, d.path_count)
    n = int(d.sample_count[path])
    start = d.positions_m[path, 0] if n else np.full(3, np.nan)
    end = d.positions_m[path, max(n - 1, 0)] if n else np.full(3, np.nan)
    pos = "[" + ", ".join(_fmt_num(v) for v in start) + "]; [" + ", ".join(_fmt_num(v) for v in end) + "]"
    lines = [
        f"# path {path}: ΔT = {prm.interval_s:g} s, F̂ = {prm.thrust_max_N:g} N, N = {prm.levels}, "
        f"strategy {fit.strategy}, status {PathStatus(int(fit.status[path])).name.lower()}"
    ]
    for a in range(3):
        ev = []
        for t, lv in switch_law(fit, path, a):
            j = int(round(t / prm.interval_s))
            when = "0" if j == 0 else ("ΔT" if j == 1 else f"{j}ΔT")
            ev.append(f"({when}, {_fmt_num(lv * prm.level_thrust_N)}N)")
        lines.append(f"S_{AXES[a]} = {{" + "; ".join([pos] + ev) + "}")
    return "\n".join(lines)


def switch_law_dict(fit: ThrustFit) -> dict:
    """The switch laws of all paths as plain data (what ``write_switch_law_json`` writes)."""
    prm = fit.params
    d = fit.demand
    paths = []
    for i in range(d.path_count):
        n = int(d.sample_count[i])
        paths.append(
            {
                "path": i,
                "status": PathStatus(int(fit.status[i])).name.lower(),
                "message": fit.message[i],
                "start_m": d.positions_m[i, 0].tolist() if n else None,
                "end_m": d.positions_m[i, n - 1].tolist() if n else None,
                "interval_count": int(d.interval_count[i]),
                "switches": {
                    AXES[a]: [
                        {
                            "time_s": t,
                            "interval": int(round(t / prm.interval_s)),
                            "level": lv,
                            "thrust_N": lv * prm.level_thrust_N,
                        }
                        for t, lv in switch_law(fit, i, a)
                    ]
                    for a in range(3)
                },
            }
        )
    return {
        "params": dataclasses.asdict(prm),
        "strategy": fit.strategy,
        "threshold_Ns": fit.threshold_Ns if math.isfinite(fit.threshold_Ns) else None,  # "none": no threshold
        "rounding": fit.rounding,
        "error_scope": fit.error_scope,
        "timing": d.timing,
        "ends": d.ends,
        "paths": paths,
    }


def write_switch_law_json(fit: ThrustFit, file: str | os.PathLike) -> None:
    """Write ``switch_law_dict(fit)`` as JSON."""
    with open(file, "w", encoding="utf-8") as fh:
        json.dump(switch_law_dict(fit), fh, indent=1, allow_nan=False)


def write_switch_law_csv(fit: ThrustFit, file: str | os.PathLike) -> None:
    """Write the switch events of all paths as CSV: path, axis, interval, time_s, level, thrust_N."""
    prm = fit.params
    with open(file, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["path", "axis", "interval", "time_s", "level", "thrust_N"])
        for i in range(fit.demand.path_count):
            for a in range(3):
                for t, lv in switch_law(fit, i, a):
                    w.writerow([i, AXES[a], int(round(t / prm.interval_s)), repr(t), lv, repr(lv * prm.level_thrust_N)])
