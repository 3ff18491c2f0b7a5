"""Tests of afm.thrust: demand, the Warp fit against the NumPy reference, the flight check,
the strategy comparison and the switch-law writers."""

import csv
import dataclasses
import json
import re
import secrets
import sys
from pathlib import Path

import numpy as np
import pytest

try:
    import afm  # noqa: F401
except ImportError:  # a plain source checkout run as `pytest` from anywhere
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from afm import device as afm_device
from afm import thrust as th

DEVICES = afm_device.available_devices()


def params(**kw):
    base = dict(mass_kg=1.5, thrust_max_N=2.0, levels=20, interval_s=0.5, threshold_Ns=0.1, mass_flow_gps=1.0)
    base.update(kw)
    return th.ThrustParams(**base)


def helix(duration=20.0, dt=0.05, radius=2.0, omega=0.5, climb=0.2):
    t = np.arange(0.0, duration + 1e-9, dt)
    x = np.stack([radius * np.cos(omega * t), radius * np.sin(omega * t), climb * t], axis=-1)
    return t, x[None]


def live_mask(fit):
    m = fit.level.shape[1]
    return np.arange(m)[None, :] < fit.demand.interval_count[:, None]


# --------------------------------------------------------------------------- parameters and input


@pytest.mark.parametrize(
    "field, value",
    [
        ("mass_kg", 0.0),
        ("mass_kg", -1.0),
        ("thrust_max_N", float("nan")),
        ("interval_s", 0.0),
        ("threshold_Ns", -0.1),
        ("mass_flow_gps", 0.0),
        ("gravity_mps2", -9.8),
        ("levels", 0),
    ],
)
def test_params_reject_bad_values(field, value):
    with pytest.raises(ValueError, match=rf"ThrustParams\.{field} .*got {re.escape(repr(value))}"):
        params(**{field: value})


def test_params_reject_wrong_types_and_normalise():
    with pytest.raises(TypeError, match="levels"):
        params(levels=2.5)
    with pytest.raises(TypeError, match="levels"):
        params(levels=True)
    with pytest.raises(TypeError, match="mass_kg"):
        params(mass_kg="1")
    p = params(mass_kg=np.int64(2), levels=np.int32(8), threshold_Ns=0)
    assert isinstance(p.mass_kg, float) and isinstance(p.levels, int) and p.threshold_Ns == 0.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.mass_kg = 3.0
    assert p.level_impulse_Ns == pytest.approx(p.thrust_max_N * p.interval_s / p.levels)


def test_bad_input_raises_naming_the_argument():
    x = np.zeros((2, 5, 3))
    prm = params()
    cases = [
        (dict(positions=np.zeros((5, 3))), r"positions must have shape \(P, T, 3\).*\(5, 3\)"),
        (dict(positions=np.zeros((2, 5, 2))), r"positions.*\(2, 5, 2\)"),
        (dict(counts=[5]), r"counts must have shape \(P,\) = \(2,\), got shape \(1,\)"),
        (dict(counts=[5, 6]), r"counts must lie in \[0, T\] = \[0, 5\], got counts\[1\] = 6"),
        (dict(counts=[-1, 2]), r"counts\[0\] = -1"),
        (dict(counts=[2.0, 3.0]), r"counts must be integers"),
        (dict(dt=0.0), r"dt must be a positive finite number \(s\), got 0.0"),
        (dict(dt=-1), r"dt .*got -1"),
        (dict(dt=float("nan")), r"dt .*got nan"),
        (dict(timing="euler"), r"timing must be one of integration, cruise; got 'euler'"),
        (dict(timing="cruise"), r"speed must be a positive finite number \(m/s\).*got None"),
        (dict(timing="cruise", speed=-2.0), r"speed .*got -2.0"),
        (dict(speed=1.0), r"speed is used only with timing='cruise'"),
        (dict(ends="hover"), r"ends must be one of free, rest; got 'hover'"),
    ]
    for over, pattern in cases:
        kw = dict(positions=x, counts=None, dt=0.1, params=prm)
        kw.update(over)
        with pytest.raises(ValueError, match=pattern):
            th.thrust_demand(kw.pop("positions"), kw.pop("counts"), kw.pop("dt"), kw.pop("params"), **kw)
    bad = x.copy()
    bad[1, 3, 2] = np.nan
    with pytest.raises(ValueError, match=r"positions must be finite.*path 1, sample 3"):
        th.thrust_demand(bad, None, 0.1, prm)
    # NaN padding beyond the count is fine
    th.thrust_demand(bad, [5, 3], 0.1, prm)
    with pytest.raises(TypeError, match="params must be a ThrustParams"):
        th.thrust_demand(x, None, 0.1, None)
    with pytest.raises(ValueError, match=r"positions must be real \(m\), got a complex array"):
        th.thrust_demand(x + 1j, None, 0.1, prm)
    # finite positions whose accelerations overflow float64: one clear error, not NaN levels
    huge = x.copy()
    huge[0, 2, 0] = 1e308
    huge[0, 3, 0] = -1e308
    with pytest.raises(ValueError, match=r"thrust demand of path 0 is not finite at interval 0"):
        th.thrust_demand(huge, None, 0.1, prm)
    with pytest.raises(ValueError, match=r"thrust_max_N·interval_s = .* no finite level impulse"):
        params(thrust_max_N=1e-200, interval_s=1e-200)


def test_bad_fit_options():
    _, x = helix(duration=2.0)
    d = th.thrust_demand(x, None, 0.05, params())
    with pytest.raises(ValueError, match=r"strategy must be one of none, threshold, every; got 'pwm'"):
        th.fit_thrust(d, strategy="pwm")
    with pytest.raises(ValueError, match=r"rounding must be one of nearest, floor; got 'ceil'"):
        th.fit_reference(d, rounding="ceil")
    with pytest.raises(ValueError, match=r"error_scope must be one of path, arc"):
        th.fit_thrust(d, error_scope="interval")
    with pytest.raises(ValueError, match=r"threshold is used only with strategy='threshold'"):
        th.fit_thrust(d, strategy="every", threshold=0.2)
    with pytest.raises(ValueError, match=r"threshold must be a >= 0 finite number.*got -1.0"):
        th.fit_thrust(d, threshold=-1.0)
    with pytest.raises(ValueError, match="device 'cuda:7' is not available"):
        th.fit_thrust(d, device="cuda:7")


# --------------------------------------------------------------------------- demand


def test_helix_acceleration_matches_analytic_inside():
    t, x = helix()
    prm = params(gravity_mps2=9.81)
    d = th.thrust_demand(x, None, 0.05, prm)
    k = np.arange(25, t.size - 25)  # the natural ends' boundary layer decays as 0.27^k
    exact = -2.0 * 0.25 * np.stack([np.cos(0.5 * t[k]), np.sin(0.5 * t[k]), 0 * t[k]], axis=-1)
    assert np.abs(d.accel_mps2[0, k] - exact).max() < 1e-4
    assert np.allclose(d.force_N[0, k, 2], prm.mass_kg * 9.81, atol=1e-4)
    assert d.interval_count[0] == 40 and d.duration_s[0] == pytest.approx(20.0)


@pytest.mark.parametrize("interval", [0.0125, 0.3, 0.5])
def test_interval_impulses_are_exact(interval):
    rng = np.random.default_rng(secrets.randbits(32))
    x = np.cumsum(rng.normal(0.0, 0.05, (3, 30, 3)), axis=1)
    prm = params(interval_s=interval, gravity_mps2=9.81)
    dt = 0.1
    d = th.thrust_demand(x, [30, 17, 2], dt, prm)
    for p in range(3):
        n = int(d.sample_count[p])
        big_t = d.interval_count[p] * interval
        knots = np.arange(n) * dt
        bounds = np.arange(d.interval_count[p] + 1) * interval
        # F* is piecewise linear between the samples and m·g·ẑ after the last one
        fine = np.unique(np.concatenate([knots, bounds, np.linspace(0.0, big_t, 4001)]))
        f = np.stack([np.interp(fine, knots, d.force_N[p, :n, a]) for a in range(3)], axis=-1)
        f[fine > knots[-1]] = prm.mass_kg * np.array([0.0, 0.0, 9.81])
        for j in range(d.interval_count[p]):
            sel = (fine >= bounds[j]) & (fine <= bounds[j + 1])
            tt, ff = fine[sel], f[sel]
            want = np.trapezoid(ff, tt, axis=0)  # exact for piecewise-linear f
            assert np.allclose(d.impulse_Ns[p, j], want, rtol=1e-9, atol=1e-10)
            # |F*| is not linear where F* crosses zero: refine there by brute force
            dense = np.linspace(bounds[j], bounds[j + 1], 20001)
            fd = np.stack([np.interp(dense, tt, ff[:, a]) for a in range(3)], axis=-1)
            assert np.allclose(d.abs_impulse_Ns[p, j], np.trapezoid(np.abs(fd), dense, axis=0), rtol=1e-5, atol=1e-7)


def test_spline_velocity_reproduces_the_samples():
    rng = np.random.default_rng(secrets.randbits(32))
    dt, sub = 0.2, 8
    x = np.cumsum(rng.normal(0.0, 0.3, (2, 12, 3)), axis=1)
    for ends in th.ENDS:
        d = th.thrust_demand(x, [12, 7], dt, params(interval_s=dt / sub), ends=ends)
        for p, n in enumerate((12, 7)):
            v = d.boundary_velocity_mps[p]
            for k in range(n - 1):
                seg = v[k * sub : (k + 1) * sub + 1]  # v is quadratic on a sample step: Simpson is exact
                disp = (dt / sub / 3) * (seg[0] + seg[-1] + 4 * seg[1:-1:2].sum(0) + 2 * seg[2:-1:2].sum(0))
                assert np.allclose(disp, x[p, k + 1] - x[p, k], atol=1e-11)
        if ends == "rest":
            assert np.abs(d.velocity_start_mps).max() < 1e-12 and np.abs(d.velocity_end_mps).max() < 1e-12
        else:
            assert np.abs(d.accel_mps2[0, [0, 11]]).max() < 1e-12


def test_cruise_resamples_at_constant_speed():
    s = np.array([0.0, 0.1, 0.15, 1.0, 1.7, 3.0, 3.05, 4.2])  # uneven spacing on a line
    direction = np.array([1.0, 2.0, -2.0]) / 3.0
    x = (s[:, None] * direction + np.array([1.0, 0.0, 5.0]))[None]
    d = th.thrust_demand(x, None, 0.25, params(), timing="cruise", speed=2.0)
    n = int(d.sample_count[0])
    assert n == int(np.ceil(4.2 / (2.0 * 0.25))) + 1
    assert d.duration_s[0] == pytest.approx(4.2 / 2.0)
    steps = np.linalg.norm(np.diff(d.positions_m[0, :n], axis=0), axis=1)
    assert np.allclose(steps, 2.0 * d.step_s[0]) and d.step_s[0] <= 0.25
    assert np.allclose(d.velocity_start_mps[0], 2.0 * direction)
    assert np.abs(d.impulse_Ns).max() < 1e-12
    fit = th.fit_reference(d)
    assert (fit.level == 0).all() and fit.switch_count.sum() == 0 and fit.status[0] == th.PathStatus.OK
    assert th.fly(fit).max_deviation_m[0] < 1e-9


def test_too_short_paths():
    x = np.zeros((4, 6, 3))
    x[3, :, 0] = np.arange(6.0)
    d = th.thrust_demand(x, [0, 1, 6, 6], 0.1, params(), timing="cruise", speed=1.0)
    assert list(d.status) == [th.PathStatus.TOO_SHORT] * 3 + [th.PathStatus.OK]
    assert "0 sample(s)" in d.message[0] and "1 sample(s)" in d.message[1] and "no length" in d.message[2]
    for dev in DEVICES:
        fit = th.fit_thrust(d, device=dev)
        assert list(fit.status[:3]) == [th.PathStatus.TOO_SHORT] * 3 and not fit.success[:3].any()
        assert (fit.level[:3] == 0).all() and fit.switch_count[:3].sum() == 0
        fl = th.fly(fit)
        assert np.isnan(fl.max_deviation_m[:3]).all() and fl.max_deviation_m[3] < 1e-9
    only_short = th.thrust_demand(x[:2], [0, 1], 0.1, params())
    assert only_short.impulse_Ns.shape == (2, 0, 3)
    for dev in DEVICES:
        fit = th.fit_thrust(only_short, device=dev)
        assert fit.level.shape == (2, 0, 3) and (fit.status == th.PathStatus.TOO_SHORT).all()
        assert np.isnan(th.fly(fit).max_deviation_m).all()


# --------------------------------------------------------------------------- Warp against NumPy


def random_demand(seed):
    rng = np.random.default_rng(seed)
    p, t = 9, 60
    amplitude = np.exp(rng.uniform(np.log(0.003), np.log(0.1), (p, 1, 1)))  # gentle to violent
    amplitude[0] = 0.2  # one violent path (all samples): saturation for sure
    x = np.cumsum(rng.normal(0.0, 1.0, (p, t, 3)) * amplitude, axis=1)
    x[:, :, 2] += np.cumsum(rng.normal(0.0, 0.002, (p, t)), axis=1)  # a weaker axis: small demands
    counts = rng.integers(0, t + 1, p)
    counts[:3] = [t, 1, 0]
    interval = float(rng.choice([0.03, 0.1, 0.25]))
    prm = th.ThrustParams(
        mass_kg=float(rng.uniform(0.5, 2.0)),
        thrust_max_N=float(rng.uniform(2.0, 6.0)),
        levels=int(rng.integers(3, 12)),
        interval_s=interval,
        threshold_Ns=float(rng.uniform(0.0, 0.3)),
        mass_flow_gps=1.0,
        gravity_mps2=float(rng.choice([0.0, 1.0])),
    )
    return th.thrust_demand(x, counts, 0.1, prm)


@pytest.mark.parametrize("dev", DEVICES)
def test_kernel_matches_reference_exactly(dev):
    seed = secrets.randbits(32)
    d = random_demand(seed)
    seen = 0
    for strategy in th.STRATEGIES:
        for rounding in th.ROUNDINGS:
            for scope in th.ERROR_SCOPES:
                kw = dict(strategy=strategy, rounding=rounding, error_scope=scope)
                got, ref = th.fit_thrust(d, device=dev, **kw), th.fit_reference(d, **kw)
                msg = f"seed {seed}, {kw}"
                assert np.array_equal(got.level, ref.level), msg
                assert np.array_equal(got.flags, ref.flags), msg
                assert np.array_equal(got.arc, ref.arc), msg
                assert np.array_equal(got.error_Ns, ref.error_Ns), msg
                assert np.array_equal(got.axis_status, ref.axis_status), msg
                assert np.array_equal(got.status, ref.status), msg
                assert np.abs(got.level).max() <= d.params.levels
                seen |= int(np.bitwise_or.reduce(got.flags, axis=None))
    # the random demands reach every branch: saturation, capped and plain compensation
    assert seen == th.FLAG_SATURATED | th.FLAG_CAPPED | th.FLAG_COMPENSATED, f"seed {seed}"


# --------------------------------------------------------------------------- invariants of the fit


@pytest.mark.parametrize("rounding, bound_q", [("nearest", 0.5), ("floor", 1.0)])
def test_accumulated_error_stays_within_threshold_plus_one_level(rounding, bound_q):
    _, x = helix()
    prm = params()
    q = prm.level_impulse_Ns
    d = th.thrust_demand(x, None, 0.05, prm)
    none = th.fit_thrust(d, strategy="none")
    for gamma in (0.0, 0.3 * q, q, 2.5 * q):
        fit = th.fit_thrust(d, strategy="threshold", threshold=gamma, rounding=rounding)
        assert fit.status[0] == th.PathStatus.OK and fit.capped_intervals[0] == 0
        err = np.abs(fit.error_Ns[live_mask(fit)])
        assert err.max() <= gamma + q + 1e-12  # the bound asked for
        assert err.max() <= max(gamma, bound_q * q) + 1e-12  # the tighter bound of this rule
        assert none.peak_impulse_error_Ns.max() > gamma + q  # without compensation it drifts


def test_floor_pays_an_error_past_the_threshold_with_at_least_one_level():
    # eqs. 29-30: once the error passes γ > 0 a level is paid, even below one level impulse;
    # "nearest" pays none under half a level (γ below q/2 acts as q/2)
    _, x = helix()
    prm = params()
    q = prm.level_impulse_Ns
    d = th.thrust_demand(x, None, 0.05, prm)
    low = th.fit_thrust(d, strategy="threshold", threshold=0.3 * q, rounding="floor")
    whole = th.fit_thrust(d, strategy="threshold", threshold=q, rounding="floor")
    live = live_mask(low)
    assert not np.array_equal(low.level, whole.level)
    err = np.abs(low.error_Ns[live])
    assert err.max() <= q + 1e-12 and np.abs(whole.error_Ns[live]).max() > 0.9 * q
    comp = ((low.flags & th.FLAG_COMPENSATED) > 0) & live[..., None]
    r = np.abs(low.error_Ns + (low.level - low.base_level) * q)[comp]  # the error each paid
    assert (r < q).any() and (r > 0.3 * q - 1e-12).all()
    near = [th.fit_thrust(d, strategy="threshold", threshold=g * q).level for g in (0.1, 0.3, 0.5)]
    assert np.array_equal(near[0], near[1]) and np.array_equal(near[1], near[2])


def test_floor_ties_do_not_depend_on_where_the_path_lies():
    # at rest at both ends the x, y demand sums to 0: the last interval's error is a whole
    # number of levels in exact arithmetic, and floor must not turn on 1e-15 noise
    prm = th.ThrustParams(mass_kg=1.0, thrust_max_N=2.0, levels=8, interval_s=0.3, threshold_Ns=0.0,
                          mass_flow_gps=1.0)
    rng = np.random.default_rng(secrets.randbits(32))
    t = np.arange(0, 12.0001, 0.1)
    base = np.zeros((120, len(t), 3))
    for i in range(120):
        for a in range(2):
            for _ in range(3):
                base[i, :, a] += rng.uniform(0.1, 1) * np.sin(rng.uniform(0.2, 1.5) * t + rng.uniform(0, 6))
    fits = [th.fit_thrust(th.thrust_demand(base + c, None, 0.1, prm, ends="rest"), strategy="every", rounding="floor")
            for c in (0.0, 37.0, -1234.5)]
    assert np.array_equal(fits[0].level, fits[1].level) and np.array_equal(fits[0].level, fits[2].level)


def test_intervals_too_coarse_for_the_demand_are_named():
    # a rest-to-rest 5 m manoeuvre in 2 s: with ΔT = 2 s its two lobes cancel in one interval
    t = np.linspace(0.0, 2.0, 41)
    x = np.zeros((1, 41, 3))
    x[0, :, 0] = 5.0 * (t / 2 - np.sin(np.pi * t) / (2 * np.pi))
    prm = th.ThrustParams(mass_kg=1.0, thrust_max_N=40.0, levels=40, interval_s=2.0, threshold_Ns=0.5,
                          mass_flow_gps=1.0)
    coarse = th.thrust_demand(x, None, 0.05, prm, ends="rest")
    fit = th.fit_thrust(coarse)
    assert coarse.unresolved_intervals[0] == 1 and fit.status[0] == th.PathStatus.OK
    assert "cancels more than one level impulse" in fit.message[0] and "shorter interval_s" in fit.message[0]
    assert th.fly(fit).max_deviation_m[0] > 4.0
    fine = th.thrust_demand(x, None, 0.05, dataclasses.replace(prm, interval_s=0.1), ends="rest")
    assert fine.unresolved_intervals[0] == 0 and fine.message[0] == "ok"
    assert th.fly(th.fit_thrust(fine)).max_deviation_m[0] < 0.2


def test_error_bound_holds_at_every_uncapped_interval_of_random_demands():
    seed = secrets.randbits(32)
    d = random_demand(seed)
    q = d.params.level_impulse_Ns
    fit = th.fit_reference(d)
    ok = live_mask(fit)[..., None] & ((fit.flags & th.FLAG_CAPPED) == 0)
    assert np.all(np.abs(fit.error_Ns[ok]) <= max(fit.threshold_Ns, 0.5 * q) + 1e-9), f"seed {seed}"


def test_saturation_is_reported_never_hidden():
    t, x = helix()
    # a hard turn in the middle of the helix: the demand there exceeds F̂
    x = x.copy()
    x[0, 200:, 1] += 2.0 * (t[200:] - t[200])
    prm = params(gravity_mps2=0.0)
    d = th.thrust_demand(x, None, 0.05, prm)
    fit = th.fit_thrust(d)
    want = (np.abs(d.impulse_Ns) > prm.thrust_max_N * prm.interval_s).any(axis=2)
    assert want.any() and not want.all()
    assert fit.saturated_intervals[0] == want.sum() == d.saturated.sum()
    assert fit.status[0] == th.PathStatus.SATURATED and not fit.success[0]
    assert "saturated" in fit.message[0] and "axes y" in d.message[0] and not d.success[0]
    assert th.fly(fit).status[0] == th.PathStatus.SATURATED
    assert np.abs(fit.level).max() == prm.levels
    # gravity above F̂: every interval of z is saturated and pinned at +N
    heavy = th.thrust_demand(helix()[1], None, 0.05, params(mass_kg=1.0, gravity_mps2=9.81))
    hfit = th.fit_thrust(heavy, strategy="every")
    assert hfit.saturated_intervals[0] == heavy.interval_count[0]
    assert (hfit.level[0, :, 2] == 20).all() and (hfit.flags[0, :, 2] & th.FLAG_SATURATED).all()


def test_arc_scope_restarts_the_error_at_each_arc():
    _, x = helix()
    d = th.thrust_demand(x, None, 0.05, params())
    fit = th.fit_reference(d, error_scope="arc")
    q = d.params.level_impulse_Ns
    for axis in range(2):
        arcs = fit.arcs(0, axis)
        assert len(arcs) >= 3 and [a["sign"] for a in arcs[:2]] in ([1, -1], [-1, 1])
        for a in arcs:
            lo, hi = a["first"], a["last"]
            own = d.impulse_Ns[0, lo : hi + 1, axis] - q * fit.level[0, lo : hi + 1, axis]
            assert fit.error_Ns[0, hi, axis] == pytest.approx(own.sum(), abs=1e-12)
            assert a["error_Ns"] == pytest.approx(own.sum(), abs=1e-12)
            assert np.all(np.sign(d.impulse_Ns[0, lo : hi + 1, axis]) == a["sign"])
    # the totals stay the path's running sum, m·(v_plan - v_fly) at its end, in either scope
    m = d.interval_count[0]
    drift = (d.impulse_Ns[0, :m] - q * fit.level[0, :m]).cumsum(axis=0)
    assert fit.total_impulse_error_Ns[0] == pytest.approx(drift[-1], abs=1e-9)
    assert fit.peak_impulse_error_Ns[0] == pytest.approx(np.abs(drift).max(axis=0), abs=1e-9)
    fl = th.fly(fit)
    dv = d.boundary_velocity_mps[0, m] - fl.boundary_velocity_mps[0, m]
    assert d.params.mass_kg * dv == pytest.approx(fit.total_impulse_error_Ns[0], abs=1e-9)


# --------------------------------------------------------------------------- the flight check


@pytest.mark.parametrize("strategy", th.STRATEGIES)
def test_flight_velocity_error_is_the_impulse_error(strategy):
    _, x = helix()
    prm = params(thrust_max_N=30.0, levels=200, gravity_mps2=9.81)
    d = th.thrust_demand(x, None, 0.05, prm, ends="rest")
    fit = th.fit_thrust(d, strategy=strategy)
    fl = th.fly(fit)
    m = d.interval_count[0]
    dv = d.boundary_velocity_mps[0, 1 : m + 1] - fl.boundary_velocity_mps[0, 1 : m + 1]
    assert np.allclose(prm.mass_kg * dv, fit.error_Ns[0, :m], rtol=1e-9, atol=1e-11)
    # the position error is the time integral of E/m: bounded by t·max|E(t)|/m per axis
    inside = d.abs_impulse_Ns[0, :m] + np.abs(fit.level[0, :m]) * prm.level_impulse_Ns
    bound = (np.abs(fit.error_Ns[0, :m]).max() + inside.max()) / prm.mass_kg
    n = d.sample_count[0]
    tk = np.arange(n) * d.step_s[0]
    assert np.all(fl.deviation_m[0, :n] <= np.sqrt(3) * tk * bound + 1e-12)
    assert fl.final_error_m[0] == pytest.approx(fl.deviation_m[0, n - 1])


def test_flight_is_exact_when_the_levels_are():
    x = np.zeros((1, 41, 3))
    x[0, :, 0] = 0.5 * np.arange(41) * 0.1  # 0.5 m/s along x, constant; z = 0 exactly
    prm = th.ThrustParams(mass_kg=1.0, thrust_max_N=16.0, levels=4, interval_s=0.25, threshold_Ns=0.0,
                          mass_flow_gps=2.0, gravity_mps2=8.0)  # m·g = 8 N = level 2, exactly
    d = th.thrust_demand(x, None, 0.1, prm)
    for strategy in th.STRATEGIES:
        fit = th.fit_thrust(d, strategy=strategy)
        assert (fit.level[0, :, 2] == 2).all() and (fit.level[0, :, :2] == 0).all()
        fl = th.fly(fit)
        assert fl.max_deviation_m[0] < 1e-12 and fl.final_velocity_error_mps[0] < 1e-12
        m = d.interval_count[0]
        assert m == 16 and fit.fuel_g[0] == pytest.approx(2.0 * 0.25 * m * 2 / 4)
        assert fit.fuel_continuous_g[0] == pytest.approx(2.0 / 16.0 * 8.0 * 0.25 * m)
        assert fit.switch_count[0].tolist() == [0, 0, 2]


def test_fuel_follows_the_stated_model():
    _, x = helix()
    prm = params()
    d = th.thrust_demand(x, None, 0.05, prm)
    fit = th.fit_thrust(d, strategy="every")
    want = prm.mass_flow_gps * prm.interval_s * np.abs(fit.level[0]).sum() / prm.levels
    assert fit.fuel_g[0] == pytest.approx(want)
    # compensating at every interval delivers the demanded impulse to within q/2 per axis;
    # on single-signed arcs that is also the fuel of the continuous thrust
    assert fit.fuel_g[0] == pytest.approx(fit.fuel_continuous_g[0], rel=0.05)
    assert fit.fuel_saving_g[0] == pytest.approx(fit.fuel_continuous_g[0] - fit.fuel_g[0])


# --------------------------------------------------------------------------- comparison and output


def test_compare_strategies_table():
    _, x = helix()
    prm = params()
    q = prm.level_impulse_Ns
    d = th.thrust_demand(x, None, 0.05, prm)
    rows = th.compare_strategies(d, thresholds=[q, 3 * q])
    assert [r["strategy"] for r in rows] == ["none", "every", "threshold", "threshold"]
    assert [r["threshold_Ns"] for r in rows[1:]] == [0.0, q, 3 * q]
    none, every = rows[0], rows[1]
    assert every["peak_impulse_error_Ns"] <= 0.5 * q + 1e-12
    assert rows[3]["peak_impulse_error_Ns"] <= 3 * q + 1e-12
    assert none["peak_impulse_error_Ns"] > 3 * q
    assert none["max_deviation_m"] > 5 * every["max_deviation_m"]
    for r in rows:
        assert r["paths"] == 1 and r["saturated_intervals"] == 0 and r["switches"] > 0
        assert r["fuel_continuous_g"] == pytest.approx(rows[0]["fuel_continuous_g"])
    text = th.format_table(rows)
    lines = text.splitlines()
    assert len(lines) == 2 + len(rows) and "max dev (m)" in lines[0] and lines[2].startswith("none")
    assert f"{every['max_deviation_m']:.4g}" in lines[3]


def test_switch_law_round_trips(tmp_path):
    _, x = helix(duration=8.0)
    d = th.thrust_demand(np.concatenate([x, x[:, ::-1]]), None, 0.05, params())
    fit = th.fit_thrust(d)
    prm = d.params
    for p in range(2):
        for a in range(3):
            ev = fit.switches(p, a)
            assert len(ev) == fit.switch_count[p, a]
            lv = np.zeros(d.interval_count[p] + 1, int)
            for t, level in ev:
                lv[int(round(t / prm.interval_s)) :] = level
            assert lv[-1] == 0 and np.array_equal(lv[:-1], fit.level[p, : d.interval_count[p], a])
    text = th.format_switch_law(fit, 0)
    lines = text.splitlines()
    assert lines[0].startswith("# path 0: ΔT = 0.5 s")
    assert re.fullmatch(r"S_x = \{\[2, 0, 0\]; \[[^\]]+\](; \((0|ΔT|\d+ΔT), -?[\d.]+N\))+\}", lines[1])
    assert lines[2].startswith("S_y = {") and lines[3].startswith("S_z = {[2, 0, 0]; [")
    for t, level in fit.switches(0, 0):
        j = int(round(t / prm.interval_s))
        label = "0" if j == 0 else ("ΔT" if j == 1 else f"{j}ΔT")
        assert f"; ({label}, {level * prm.level_thrust_N:.6g}N)" in lines[1]
    th.write_switch_law_json(fit, tmp_path / "s.json")
    back = json.loads((tmp_path / "s.json").read_text(encoding="utf-8"))
    assert back == json.loads(json.dumps(th.switch_law_dict(fit)))
    assert back["params"]["levels"] == 20 and back["paths"][1]["status"] == "ok"
    assert [e["level"] for e in back["paths"][0]["switches"]["y"]] == [lv for _, lv in fit.switches(0, 1)]
    th.write_switch_law_csv(fit, tmp_path / "s.csv")
    with open(tmp_path / "s.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == fit.switch_count.sum()
    z = [r for r in rows if r["path"] == "1" and r["axis"] == "z"]
    assert [(float(r["time_s"]), int(r["level"])) for r in z] == fit.switches(1, 2)
    assert all(float(r["thrust_N"]) == int(r["level"]) * prm.level_thrust_N for r in rows)
    # strategy "none" has no threshold (infinite): strict JSON writes null
    th.write_switch_law_json(th.fit_thrust(d, strategy="none"), tmp_path / "n.json")
    text = (tmp_path / "n.json").read_text(encoding="utf-8")
    assert json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))["threshold_Ns"] is None
