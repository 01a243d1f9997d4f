"""Fractional operators (uam_control.fractional): closed forms, error bounds, streaming.

Every expected value below comes from a closed form or an independent
quadrature, never from the code under test:

* I^mu t^p = Gamma(p+1)/Gamma(p+1+mu) t^(p+mu)         (p = 0 gives t^mu/Gamma(1+mu))
* I^mu e^(-t) = sum_j (-1)^j t^(j+mu) / Gamma(j+1+mu)   (termwise integration of the series)
* I^mu sin(t) by scipy.integrate.quad with the algebraic weight (t - tau)^(mu-1)
* Caputo D^a t = t^(1-a)/Gamma(2-a); RL D^a 1 = t^(-a)/Gamma(1-a); Caputo D^a 1 = 0.

Error budget used for the tolerances (see the module docstring):

* product trapezoid vs exact, g in C^2:  |err| <= dt^2/8 max|g''| t^mu/Gamma(1+mu)
  (constants and linear g are integrated exactly -> only rounding, ~1e-15 relative);
* streaming vs full-memory trapezoid:    |diff| <= tol * PT[|g|](t)   (tol = 1e-9 here);
* a backward difference (I_k - I_{k-1})/dt of the exact I is the mean of the
  derivative over [t_{k-1}, t_k] -> lies between its values at the two ends, and
  differs from the midpoint value by at most dt^2/24 max|third derivative of I|.
"""
import math
import time
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from uam_control.fractional import (
    FractionalIntegral,
    FullMemoryIntegral,
    full_memory_integral,
    integral_of_power,
    sig,
)

pytestmark = pytest.mark.unit

DT = 1e-3
TOL = 1e-9
ORDERS = (0.1, 0.3, 0.5, 0.7, 0.9)
T_CHECK = (0.01, 0.1, 1.0, 2.5, 5.0)
N5 = 5001  # samples of a 5 s run, t_0 = 0 .. t_5000 = 5 s


def _idx(t):
    return int(round(t / DT))


def _run(op, G):
    """Step an operator through the rows of G, returning every output."""
    return np.array([op.step(g) for g in G])


def _sqrt_interp_bound(mu, t):
    """Rigorous bound of |I^mu sqrt - PT[sqrt]|(t) from the linear-interpolation error.

    On [0, dt] the interpolation error of sqrt is <= sqrt(dt)/4; on [t_j, t_j+dt]
    (j >= 1) it is <= dt^2/8 max|g''| = dt^2/32 t_j^(-3/2).  Each interval's
    error is weighted by the exact kernel mass dt^mu/Gamma(1+mu) ((n-j)^mu - (n-j-1)^mu).
    """
    n = _idx(t)
    j = np.arange(n)
    e = np.where(j == 0, math.sqrt(DT) / 4, DT ** 2 / 32 * np.maximum(j * DT, DT) ** -1.5)
    mass = DT ** mu / math.gamma(1 + mu) * ((n - j) ** mu - (n - j - 1.0) ** mu)
    return float(e @ mass)


# --------------------------------------------------------------------------------------
# closed forms at interior points, reference and streaming
# --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def power_runs():
    """For each order: samples of [1, t, t^2, sqrt t], the FFT reference, the
    full-memory stepper and the streaming stepper over 5 s."""
    t = np.arange(N5) * DT
    G = np.stack([np.ones_like(t), t, t ** 2, np.sqrt(t)], axis=1)
    out = {}
    for mu in ORDERS:
        ref = full_memory_integral(G, mu, DT)
        full = _run(FullMemoryIntegral(mu, DT, channels=4), G)
        stream = _run(FractionalIntegral(mu, DT, channels=4, tol=TOL), G)
        out[mu] = (G, ref, full, stream)
    return out


@pytest.mark.parametrize("mu", ORDERS)
@pytest.mark.parametrize("which", ["fft", "full", "stream"])
def test_powers_closed_form(power_runs, mu, which):
    G, ref, full, stream = power_runs[mu]
    res = {"fft": ref, "full": full, "stream": stream}[which]
    # streaming adds at most tol * PT[|g|] ~ tol * exact (g >= 0 here); the references only rounding
    rel_soe = TOL if which == "stream" else 0.0
    # rounding: FFT convolution errors scale with the largest output (~10 here), eps*log(n)*10 ~ 1e-14
    rnd = 2e-14
    for t in T_CHECK:
        k = _idx(t)
        # p = 0 and p = 1: the piecewise-linear interpolant is exact -> rounding only
        for col, p in ((0, 0.0), (1, 1.0)):
            exact = integral_of_power(p, mu, t)
            assert abs(res[k, col] - exact) <= rnd + (1e-13 + 1.01 * rel_soe) * exact, (which, mu, t, p)
        # p = 2: g_lin - g = (tau - t_j)(t_j+1 - tau) in [0, dt^2/4] -> 0 <= PT - exact <= dt^2/4 t^mu/Gamma(1+mu)
        exact = integral_of_power(2.0, mu, t)
        slack = rnd + 1e-13 * exact + 1.01 * rel_soe * exact
        d = res[k, 2] - exact
        assert -slack <= d <= DT ** 2 / 4 * t ** mu / math.gamma(1 + mu) + slack, (which, mu, t)
        # p = 0.5: concave, g_lin <= g -> 0 <= exact - PT <= interpolation bound (not C^2 at 0)
        exact = integral_of_power(0.5, mu, t)
        slack = rnd + 1e-13 * exact + 1.01 * rel_soe * exact
        d = exact - res[k, 3]
        assert -slack <= d <= _sqrt_interp_bound(mu, t) + slack, (which, mu, t)


@pytest.mark.parametrize("mu", (0.1, 0.5, 0.9))
def test_smooth_functions_quad_and_series(mu):
    # g = sin(t): expected value by adaptive quadrature with the algebraic weight (t - tau)^(mu - 1);
    # g = exp(-t), g(0) = 1 != 0: expected value from the termwise-integrated series.
    # Both in C^2 with |g''| <= 1, so |PT - exact| <= dt^2/8 t^mu/Gamma(1+mu), *including* the first
    # samples (no O(dt^(1+mu)) start-up error: constants are integrated exactly).
    t = np.arange(N5) * DT
    G = np.stack([np.sin(t), np.exp(-t)], axis=1)
    ref = full_memory_integral(G, mu, DT)
    stream = _run(FractionalIntegral(mu, DT, channels=2, tol=TOL), G)
    for tc in (DT, 2 * DT, 0.01, 0.1, 1.0, 2.5, 5.0):
        k = _idx(tc)
        q, qerr = quad(math.sin, 0.0, tc, weight="alg", wvar=(0.0, mu - 1.0), epsabs=0.0, epsrel=1e-13)
        ex_sin = q / math.gamma(mu)
        ex_exp = math.fsum((-1) ** j * tc ** (j + mu) / math.gamma(j + 1 + mu) for j in range(80))
        bound = DT ** 2 / 8 * tc ** mu / math.gamma(1 + mu)
        for res, soe in ((ref, 0.0), (stream, TOL)):
            # |sin| <= 1 and |exp(-t)| <= 1, so tol * PT[|g|] <= tol * t^mu/Gamma(1+mu)
            extra = 1e-14 + abs(qerr) + 1.01 * soe * tc ** mu / math.gamma(1 + mu)
            assert abs(res[k, 0] - ex_sin) <= bound + extra, (mu, tc)
            assert abs(res[k, 1] - ex_exp) <= bound + extra, (mu, tc)


# --------------------------------------------------------------------------------------
# streaming vs full memory
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("mu", (0.1, 0.5, 0.9))
def test_streaming_matches_full_memory_two_channels(mu):
    # A controller-like input: g = sig(e)^0.5 of a decaying, sign-changing, noisy error (channel 0)
    # and of a slow oscillation (channel 1).  The documented bound: |diff| <= tol * PT[|g|](t_k).
    rng = np.random.default_rng(1)
    t = np.arange(N5) * DT
    e = np.stack([0.2 * np.exp(-1.5 * t) * np.cos(7 * t) + 1e-3 * rng.standard_normal(N5),
                  0.05 * np.sin(2 * t) + 0.01], axis=1)
    G = sig(e, 0.5)
    fi = FractionalIntegral(mu, DT, channels=2, tol=TOL)
    fm = FullMemoryIntegral(mu, DT, channels=2)
    vs = np.empty((N5, 2))
    vf = np.empty((N5, 2))
    ds = np.empty((N5, 2, 2))
    df = np.empty((N5, 2, 2))
    for k in range(N5):
        vs[k] = fi.step(G[k])
        vf[k] = fm.step(G[k])
        ds[k] = fi.derivative_rl(), fi.derivative_caputo()
        df[k] = fm.derivative_rl(), fm.derivative_caputo()
    ref = full_memory_integral(G, mu, DT)
    np.testing.assert_allclose(vf, ref, rtol=0, atol=1e-13)
    bound = TOL * full_memory_integral(np.abs(G), mu, DT)
    assert np.all(np.abs(vs - vf) <= bound + 1e-15)
    # derivatives: worst case 2 tol PT[|g|] / dt (the difference of two bounded errors)
    assert np.all(np.abs(ds - df) <= (2 * bound / DT + 1e-12)[:, None, :])


@pytest.mark.parametrize("window", (1, 4, 50))
def test_window_length_does_not_change_result(window):
    # The local window only moves the split between exact weights and exponential sum.
    t = np.arange(2001) * DT
    G = np.cos(3 * t) + 0.3
    ref = full_memory_integral(G, 0.5, DT)
    out = _run(FractionalIntegral(0.5, DT, tol=TOL, window_steps=window), G)[:, 0]
    assert np.all(np.abs(out - ref) <= TOL * full_memory_integral(np.abs(G), 0.5, DT) + 1e-15)


def test_full_memory_stepper_matches_fft_across_growth():
    # Internal buffers double at 1024 and 2048 samples; the short-series direct path (< 64) too.
    rng = np.random.default_rng(2)
    G = rng.standard_normal((3000, 2))
    fm = FullMemoryIntegral(0.3, DT, channels=2)
    np.testing.assert_allclose(_run(fm, G), full_memory_integral(G, 0.3, DT), rtol=0, atol=1e-13)
    np.testing.assert_allclose(full_memory_integral(G[:40, 0], 0.3, DT),
                               full_memory_integral(G[:40], 0.3, DT)[:, 0], rtol=0, atol=1e-15)
    assert full_memory_integral(G[:1], 0.3, DT).tolist() == [[0.0, 0.0]]


@pytest.mark.slow
def test_streaming_one_hour_closed_form():
    # 3.6e6 steps at 1 ms with g = [1, t]; the trapezoid is exact for both, so the only error is the
    # exponential-sum history: |err| <= tol * I^mu g (relative tol), plus accumulated rounding.
    mu = 0.5
    fi = FractionalIntegral(mu, DT, channels=2, tol=TOL)
    checks = {_idx(t): t for t in (0.01, 1.0, 60.0, 600.0, 1800.0, 3599.0, 3600.0)}
    n = _idx(3600.0) + 1
    g = np.array([1.0, 0.0])
    step = fi.step
    got = {}
    t0 = time.perf_counter()
    for k in range(n):
        g[1] = k * DT
        v = step(g)
        if k in checks:
            got[k] = v
    elapsed = time.perf_counter() - t0
    worst = 0.0
    for k, t in checks.items():
        exact = np.array([integral_of_power(0, mu, t), integral_of_power(1, mu, t)])
        rel = np.abs(got[k] / exact - 1.0)
        worst = max(worst, rel.max())
        assert np.all(rel <= 1.01 * TOL + 1e-13), (t, rel)
    # Caputo derivative of t at 1 h: D^(1/2) t = t^(1/2)/Gamma(3/2); mean-value bracket + slack
    d = fi.derivative_caputo()[1]
    lo = (3600.0 - DT) ** 0.5 / math.gamma(1.5)
    hi = 3600.0 ** 0.5 / math.gamma(1.5)
    slack = 2 * TOL * integral_of_power(1, mu, 3600.0) / DT
    assert lo - slack <= d <= hi + slack
    print(f"1 h streaming run: {elapsed:.1f} s ({elapsed / n * 1e6:.2f} us/step), max rel err {worst:.2e}")


# --------------------------------------------------------------------------------------
# derivatives
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("mu", (0.3, 0.5, 0.8))
@pytest.mark.parametrize("cls", ["stream", "full"])
def test_caputo_and_rl_derivatives(mu, cls):
    a = 1.0 - mu  # derivative order
    op = FractionalIntegral(mu, DT, channels=2, tol=TOL) if cls == "stream" else FullMemoryIntegral(
        mu, DT, channels=2)
    v0 = op.step([1.0, 0.0])
    # k = 0: I_0 = 0 and both derivatives are defined as 0 (documented)
    assert v0.tolist() == [0.0, 0.0]
    assert op.derivative_rl().tolist() == [0.0, 0.0] and op.derivative_caputo().tolist() == [0.0, 0.0]
    checks = {_idx(t) for t in T_CHECK}
    soe = TOL if cls == "stream" else 1e-15
    for k in range(1, N5):
        t = k * DT
        op.step([1.0, t])
        if k not in checks:
            continue
        rl, cap = op.derivative_rl(), op.derivative_caputo()
        # slack: streaming worst case 2 tol I/dt (I^mu of [1, t] is the closed form, PT exact)
        slack = 2 * soe * np.array([integral_of_power(0, mu, t), integral_of_power(1, mu, t)]) / DT + 1e-12
        # g = 1: RL D^a 1 = t^(-a)/Gamma(1-a) (decreasing): the backward difference lies between its ends
        f = lambda s: s ** (-a) / math.gamma(1 - a)
        assert f(t) - slack[0] <= rl[0] <= f(t - DT) + slack[0]
        # ... and matches the midpoint value to dt^2/24 * max|f''| (f'' = a(a+1) s^(-a-2)/Gamma(1-a))
        assert abs(rl[0] - f(t - DT / 2)) <= DT ** 2 / 24 * a * (a + 1) * (t - DT) ** (-a - 2) / math.gamma(
            1 - a) + slack[0]
        # g = 1: Caputo D^a 1 = 0. Observed ~5e-10 streaming (the kernel error is smooth in time);
        # assert the documented worst case and, as a regression guard, 100 tol.
        assert abs(cap[0]) <= min(slack[0], 100 * TOL + 1e-12)
        # g = t: Caputo D^a t = t^(1-a)/Gamma(2-a) (increasing): bracket and midpoint
        fc = lambda s: s ** (1 - a) / math.gamma(2 - a)
        assert fc(t - DT) - slack[1] <= cap[1] <= fc(t) + slack[1]
        assert abs(cap[1] - fc(t - DT / 2)) <= DT ** 2 / 24 * (1 - a) * a * (1 + a) * (t - DT) ** (
            -a - 1) / math.gamma(2 - a) + slack[1]
        # for g(0) = 0 the two derivatives coincide
        assert cap[1] == rl[1]


@pytest.mark.parametrize("mu", (0.3, 0.5, 0.8))
def test_caputo_bdf2_is_second_order_at_tk(mu):
    # D^r with controller.fontsm*.fractional_difference: bdf2 (docs/decisions.md §17). For
    # g = c + t the product trapezoid integrates g exactly, so the only error is the
    # difference's: Caputo D^a (c + t) = t^(1-a)/Gamma(2-a) (a = 1 - mu; the constant c is
    # removed exactly). With y = I^mu t = t^(1+mu)/Gamma(2+mu), the BDF2 error at t_k is
    # -dt^2/3 y3(xi) + O(dt^3), y3 = y''' = (1+mu) mu (mu-1) t^(mu-2)/Gamma(2+mu); at
    # t >= 0.25 s it is at most dt^2/3 |y3(t - 2 dt)| (|y3| decreasing). The backward
    # difference's error is about dt/2 |y''(t)|: first order, halving dt halves it.
    a = 1.0 - mu
    exact = lambda t: t ** (1 - a) / math.gamma(2 - a)                          # noqa: E731
    y3 = lambda t: (1 + mu) * mu * (1 - mu) * t ** (mu - 2) / math.gamma(2 + mu)  # noqa: E731
    errs = {}
    for dt in (2e-3, 1e-3):
        op = FractionalIntegral(mu, dt, channels=1, tol=1e-12)
        e2, e1 = [], []
        for k in range(int(round(1.0 / dt)) + 1):
            t = k * dt
            op.step([3.0 + t])
            if t >= 0.25 and k % int(round(0.05 / dt)) == 0:
                d2 = op.derivative_caputo(order=2)[0]
                d1 = op.derivative_caputo(order=1)[0]
                soe = 2e-12 * 4.0 * integral_of_power(0, mu, t) / dt   # kernel tolerance, 2 tol |g| / dt
                assert abs(d2 - exact(t)) <= dt ** 2 / 3 * y3(t - 2 * dt) * 1.01 + soe
                e2.append(abs(d2 - exact(t)))
                e1.append(abs(d1 - exact(t)))
        errs[dt] = (max(e2), max(e1))
    # orders of convergence measured: 2 for BDF2, 1 for the backward difference
    assert 3.6 < errs[2e-3][0] / errs[1e-3][0] < 4.4
    assert 1.8 < errs[2e-3][1] / errs[1e-3][1] < 2.2
    # and at t_k BDF2 is the better of the two by far
    assert errs[1e-3][0] < 0.01 * errs[1e-3][1]


def test_derivative_order_must_be_1_or_2():
    op = FractionalIntegral(0.5, DT)
    op.step([1.0])
    op.step([1.0])
    with pytest.raises(ValueError, match="order = 3"):
        op.derivative_caputo(order=3)


# --------------------------------------------------------------------------------------
# state, memory, validation
# --------------------------------------------------------------------------------------
def test_memory_constant_and_reset():
    fi = FractionalIntegral(0.5, DT, channels=2)
    g = np.array([0.3, -0.2])
    for _ in range(10):
        fi.step(g)
    m10 = fi.memory_nbytes()
    for _ in range(100000 - 10):
        fi.step(g)
    assert fi.memory_nbytes() == m10
    assert fi.steps == 100000
    first = fi.step(g)  # noqa: F841
    fi.reset()
    assert fi.steps == 0 and fi.value.tolist() == [0.0, 0.0]
    fresh = FractionalIntegral(0.5, DT, channels=2)
    for k in range(30):
        np.testing.assert_array_equal(fi.step(g * k), fresh.step(g * k))
    # the reference grows with the history
    fm = FullMemoryIntegral(0.5, DT)
    for _ in range(10):
        fm.step(1.0)
    m = fm.memory_nbytes()
    for _ in range(5000):
        fm.step(1.0)
    assert fm.memory_nbytes() > m


def test_value_previous_and_bad_samples():
    fi = FractionalIntegral(0.5, DT, channels=2)
    a = fi.step([1.0, 2.0])
    b = fi.step([1.0, 2.0])
    np.testing.assert_array_equal(fi.value, b)
    np.testing.assert_array_equal(fi.previous, a)
    # a returned array is the caller's: modifying it does not corrupt the operator
    b[:] = 99.0
    assert fi.value[0] != 99.0
    with pytest.raises(ValueError, match="shape"):
        fi.step([1.0, 2.0, 3.0])
    for bad in ([np.nan, 1.0], [1.0, np.inf]):
        with pytest.raises(ValueError, match="finite"):
            fi.step(bad)
    # the rejected samples left the state untouched
    ref = FractionalIntegral(0.5, DT, channels=2)
    ref.step([1.0, 2.0])
    ref.step([1.0, 2.0])
    np.testing.assert_array_equal(fi.step([0.5, 0.5]), ref.step([0.5, 0.5]))
    # scalar input for one channel
    assert FractionalIntegral(0.5, DT).step(1.0).shape == (1,)


def test_horizon_warning():
    fi = FractionalIntegral(0.5, DT, horizon=0.05)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for _ in range(51):  # t = 0 .. 0.05 s: inside the horizon, no warning
            fi.step(1.0)
    with pytest.warns(RuntimeWarning, match="horizon"):
        fi.step(1.0)


@pytest.mark.parametrize("order", [0.0, 1.0, -0.2, 1.5, float("nan"), float("inf")])
def test_bad_order_raises(order):
    with pytest.raises(ValueError, match="order"):
        FractionalIntegral(order, DT)
    with pytest.raises(ValueError, match="order"):
        FullMemoryIntegral(order, DT)
    with pytest.raises(ValueError, match="order"):
        full_memory_integral(np.ones(5), order, DT)


@pytest.mark.parametrize("dt", [0.0, -1e-3, float("nan"), float("inf")])
def test_bad_dt_raises(dt):
    with pytest.raises(ValueError, match="dt"):
        FractionalIntegral(0.5, dt)
    with pytest.raises(ValueError, match="dt"):
        FullMemoryIntegral(0.5, dt)
    with pytest.raises(ValueError, match="dt"):
        full_memory_integral(np.ones(5), 0.5, dt)


@pytest.mark.parametrize("kw, name", [({"channels": 0}, "channels"), ({"horizon": 0.001}, "horizon"),
                                      ({"horizon": float("inf")}, "horizon"), ({"tol": 0.0}, "tol"),
                                      ({"tol": 1e-20}, "tol"), ({"window_steps": 0}, "window_steps")])
def test_bad_options_raise(kw, name):
    with pytest.raises(ValueError, match=name):
        FractionalIntegral(0.5, DT, **kw)


def test_error_message_names_range():
    with pytest.raises(ValueError) as exc:
        FractionalIntegral(1.2, DT)
    msg = str(exc.value)
    assert "order" in msg and "1.2" in msg and "0 < order < 1" in msg


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------
def test_sig_basics():
    assert sig(0.0, 0.5) == 0.0
    assert sig(0.0, 0.0) == 0.0 and sig(0.0, -1.0) == 0.0
    assert sig(-4.0, 0.5) == -2.0 and sig(9.0, 0.5) == 3.0
    x = np.array([-8.0, -1e-300, 0.0, 1e-300, 8.0])
    out = sig(x, 1.0 / 3.0)
    assert out.shape == x.shape and not np.any(np.isnan(out))
    np.testing.assert_allclose(out[[0, 4]], [-2.0, 2.0], rtol=1e-15)
    assert out[2] == 0.0
    np.testing.assert_allclose(sig(x[:, None], np.array([0.5, 1.0])), np.stack(
        [np.sign(x) * np.sqrt(np.abs(x)), x], axis=1), rtol=1e-15)


@settings(max_examples=200, deadline=None)
@given(x=st.floats(-1e6, 1e6, allow_nan=False), beta=st.floats(0.01, 2.0))
def test_sig_odd_and_finite(x, beta):
    y = sig(x, beta)
    assert math.isfinite(y)
    assert sig(-x, beta) == -y
    assert abs(y) == pytest.approx(abs(x) ** beta, rel=1e-12, abs=0)
    # same sign as x (y may underflow to 0 for tiny |x| and beta > 1, never to the other sign)
    assert np.sign(y) in (np.sign(x), 0.0)
    if abs(x) >= 1e-100:
        assert np.sign(y) == np.sign(x)


def test_integral_of_power_values():
    # I^mu 1 = t^mu/Gamma(1+mu); I^(1/2) t = t^(3/2)/Gamma(5/2)
    assert integral_of_power(0, 0.5, 4.0) == pytest.approx(2.0 / math.gamma(1.5), rel=1e-15)
    assert integral_of_power(1, 0.5, 4.0) == pytest.approx(8.0 / math.gamma(2.5), rel=1e-15)
    np.testing.assert_allclose(integral_of_power(2, 0.3, np.array([0.0, 1.0])), [0.0, 2 / math.gamma(3.3)])
    with pytest.raises(ValueError, match="p"):
        integral_of_power(-1.0, 0.5, 1.0)


@pytest.mark.parametrize("mu", ORDERS)
def test_kernel_sum_of_exponentials_relative_error(mu):
    # The exponential sum must approximate t^(mu-1)/Gamma(mu) to relative tol on [L dt, horizon];
    # re-checked here on a grid 50x finer than the one used at construction.
    fi = FractionalIntegral(mu, DT, tol=TOL)
    s, w = fi.exponents, fi.weights
    assert np.all(w > 0) and np.all(s > 0) and fi.kernel_error <= TOL / 2
    t = np.geomspace(fi.window_steps * DT, fi.horizon, 200_000)
    approx = np.zeros_like(t)
    for sk, wk in zip(s, w):
        approx += wk * np.exp(-sk * t)
    rel = np.abs(approx * math.gamma(mu) * t ** (1.0 - mu) - 1.0)
    assert rel.max() <= TOL, rel.max()
    assert fi.n_terms < 100
