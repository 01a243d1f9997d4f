"""Unit tests of uam_control.metrics: expected values derived by hand."""
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from uam_control import metrics as m
from uam_control.result import SimResult

pytestmark = pytest.mark.unit

DT = 1e-3


def _t(T=1.0, dt=DT):
    return np.arange(0.0, T + dt / 2, dt)


# ----------------------------------------------------------------- error statistics

def test_rmse_square_wave_is_amplitude():
    # e = +/-a: e^2 = a^2 at every sample, so RMSE = a exactly.
    a = 0.3
    e = a * np.where(np.arange(1000) % 2 == 0, 1.0, -1.0)
    assert m.rmse(e) == pytest.approx(a, rel=1e-12)


def test_std_sine_whole_periods():
    # A sin(2 pi f t) over whole periods sampled uniformly (endpoint excluded):
    # mean 0, mean of sin^2 = 1/2 -> std = A / sqrt(2); a constant offset does not change it.
    A, f = 2.0, 3.0
    t = np.linspace(0, 2.0, 4000, endpoint=False)  # 6 whole periods
    e = np.column_stack([A * np.sin(2 * np.pi * f * t), 5.0 + A * np.sin(2 * np.pi * f * t)])
    np.testing.assert_allclose(m.std(e), [A / math.sqrt(2)] * 2, rtol=1e-9)
    np.testing.assert_allclose(m.rmse(e[:, 0]), A / math.sqrt(2), rtol=1e-9)


def test_std_is_population():
    # [0, 2]: mean 1, deviations +/-1 -> population std 1 (sample std would be sqrt 2).
    assert m.std([0.0, 2.0]) == pytest.approx(1.0)


def test_iae_trapezoid():
    # |e| = t on [0, 1] (linear, so the trapezoid is exact): integral = 1/2.
    # e = -2 constant on the second column: integral = 2.
    t = _t(1.0)
    e = np.column_stack([t, -2.0 * np.ones_like(t)])
    np.testing.assert_allclose(m.iae(t, e), [0.5, 2.0], rtol=1e-12)
    assert m.iae([0.0], [3.0]) == 0.0


def test_max_abs():
    e = np.array([[1.0, -4.0], [-3.0, 2.0]])
    np.testing.assert_array_equal(m.max_abs(e), [3.0, 4.0])


def test_shapes_1d_and_2d():
    e = np.ones((10, 3))
    assert m.rmse(e).shape == (3,)
    assert m.rmse(e[:, 0]).shape == ()


# ----------------------------------------------------------------- step response

def _second_order(t, zeta, wn):
    # Unit step response of wn^2 / (s^2 + 2 zeta wn s + wn^2), 0 < zeta < 1.
    wd = wn * math.sqrt(1 - zeta ** 2)
    phi = math.acos(zeta)
    return 1 - np.exp(-zeta * wn * t) * np.sin(wd * t + phi) / math.sqrt(1 - zeta ** 2)


@pytest.mark.parametrize("zeta", [0.2, 0.5, 0.7])
def test_overshoot_second_order(zeta):
    # Peak overshoot of the underdamped second-order step: 100 exp(-zeta pi / sqrt(1 - zeta^2)).
    t = _t(10.0)
    y = _second_order(t, zeta, wn=5.0)
    expected = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2))
    assert m.overshoot(t, y, 0.0, 1.0) == pytest.approx(expected, abs=0.01)


def test_overshoot_scaled_negative_step_and_axes():
    # Same response scaled to a step 2 -> -1 (size 3, downward): overshoot in percent is unchanged.
    t = _t(10.0)
    zeta = 0.5
    y = _second_order(t, zeta, 5.0)
    yy = np.column_stack([y, 2.0 - 3.0 * y])
    expected = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2))
    np.testing.assert_allclose(m.overshoot(t, yy, [0.0, 2.0], [1.0, -1.0]), expected, atol=0.01)


def test_overshoot_none_and_zero_step():
    t = _t(5.0)
    y = 1 - np.exp(-t)  # monotone, never passes 1
    assert m.overshoot(t, y, 0.0, 1.0) == 0.0
    # zero-size step: defined as 0, not nan
    out = m.overshoot(t, np.column_stack([y, y]), [0.0, 1.0], [1.0, 1.0])
    np.testing.assert_array_equal(out, [0.0, 0.0])


def test_settling_time_first_order():
    # y = 1 - exp(-t/T): |y - 1| = exp(-t/T) <= 0.02 from t = T ln 50 on.
    T = 0.4
    t = _t(5.0)
    y = 1 - np.exp(-t / T)
    assert m.settling_time(t, y, 1.0, 0.02, y0=0.0) == pytest.approx(T * math.log(50), abs=1e-5)
    # Absolute band 0.05 (y0=None), same response scaled by 2: 2 exp(-t/T) <= 0.05 -> T ln 40.
    assert m.settling_time(t, 2 * y, 2.0, 0.05) == pytest.approx(T * math.log(40), abs=1e-5)


def test_settling_time_second_order_envelope_bound():
    # The 2 % settling time of an underdamped response is at most the envelope bound
    # ln(50 / sqrt(1 - zeta^2)) / (zeta wn) and more than the time of the first peak pi / wd.
    zeta, wn = 0.3, 4.0
    t = _t(10.0)
    ts = m.settling_time(t, _second_order(t, zeta, wn), 1.0, 0.02, y0=0.0)
    bound = math.log(50 / math.sqrt(1 - zeta ** 2)) / (zeta * wn)
    assert math.pi / (wn * math.sqrt(1 - zeta ** 2)) < ts <= bound + 1e-3


def test_settling_time_never_and_always():
    t = _t(1.0)
    y = np.column_stack([np.ones_like(t), np.zeros_like(t)])
    out = m.settling_time(t, y, [1.0, 1.0], 0.02, y0=[0.0, 0.0])
    assert out[0] == 0.0 and np.isinf(out[1])


def test_rise_time_first_order():
    # y = 1 - exp(-t/T) reaches f at t = -T ln(1 - f): 10-90 % rise = T ln 9.
    T = 0.25
    t = _t(5.0)
    y = 1 - np.exp(-t / T)
    assert m.rise_time(t, y, 0.0, 1.0) == pytest.approx(T * math.log(9), abs=1e-6)
    # Downward step 3 -> 1 with the same shape: same rise time.
    assert m.rise_time(t, 3 - 2 * y, 3.0, 1.0) == pytest.approx(T * math.log(9), abs=1e-6)


def test_rise_time_ramp_never_and_zero_step():
    # Ramp y = t to a target 1 reached at t = 1: 10-90 % takes 0.8 s.
    t = _t(2.0)
    y = np.column_stack([t, 0.5 * np.ones_like(t), np.ones_like(t)])
    out = m.rise_time(t, y, [0.0, 0.0, 1.0], [1.0, 1.0, 1.0])
    assert out[0] == pytest.approx(0.8, abs=1e-9)
    assert np.isinf(out[1])  # stuck at 50 %
    assert out[2] == 0.0  # zero step


# ----------------------------------------------------------------- control effort

def test_total_variation_and_rate():
    # A sine of amplitude A, frequency f over whole periods: TV = 4 A per period -> rate 4 A f.
    A, f = 1.5, 10.0
    t = _t(1.0, dt=1e-4)
    u = A * np.sin(2 * np.pi * f * t)
    assert m.total_variation(u) == pytest.approx(4 * A * f * 1.0, rel=1e-4)
    assert m.total_variation_rate(t, np.column_stack([u, 0 * u])) == pytest.approx([4 * A * f, 0.0], rel=1e-4)
    # Square wave +/-1 switching at every sample of N=5 samples: 4 jumps of 2.
    assert m.total_variation([1, -1, 1, -1, 1]) == 8.0


def test_saturation_fraction():
    # 4 samples, limits [1, 2, inf]; level 0.95 -> thresholds 0.95, 1.9, inf.
    tau = np.array([[0.95, 0.0, 1e6],
                    [-1.2, 1.89, 0.0],
                    [0.5, -1.9, 0.0],
                    [0.0, 2.5, 0.0]])
    np.testing.assert_allclose(m.saturation_fraction(tau, [1.0, 2.0, np.inf]), [0.5, 0.5, 0.0])
    assert m.saturation_fraction(tau[:, 0], 1.0, level=1.0) == 0.25


def test_reduction_percent():
    # 0.6 vs 1.0 is 40 % lower; equal is 0; twice as large is -100 %.
    np.testing.assert_allclose(m.reduction_percent([0.6, 1.0, 2.0], 1.0), [40.0, 0.0, -100.0])
    with pytest.raises(ValueError, match="zero"):
        m.reduction_percent(1.0, 0.0)


# ----------------------------------------------------------------- properties

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
series = hnp.arrays(np.float64, hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=40),
                    elements=finite)


@settings(max_examples=60, deadline=None)
@given(series)
def test_rmse_std_mean_identity(e):
    r, s, mu = m.rmse(e), m.std(e), e.mean(axis=0)
    assert np.all(r >= np.abs(mu) - 1e-9 * (1 + np.abs(mu)))
    np.testing.assert_allclose(r ** 2, s ** 2 + mu ** 2, rtol=1e-7, atol=1e-6)
    assert np.all(m.max_abs(e) >= r - 1e-9 * (1 + r))


@settings(max_examples=60, deadline=None)
@given(series, finite)
def test_total_variation_offset_invariant(u, c):
    np.testing.assert_allclose(m.total_variation(u + c), m.total_variation(u), rtol=1e-9, atol=1e-6)
    assert np.all(m.total_variation(u) >= 0)


@settings(max_examples=40, deadline=None)
@given(series)
def test_iae_bounds(e):
    # On a uniform grid of step dt: 0 <= IAE <= max|e| * duration.
    t = np.arange(e.shape[0]) * 0.01
    val = m.iae(t, e)
    assert np.all(val >= 0)
    assert np.all(val <= m.max_abs(e) * (t[-1] - t[0]) + 1e-9)


# ----------------------------------------------------------------- bad input

@pytest.mark.parametrize("fn", [m.rmse, m.std, m.max_abs, m.total_variation])
def test_bad_input_single_arg(fn):
    with pytest.raises(ValueError, match="NaN"):
        fn(np.array([[0.0, np.nan]]))
    with pytest.raises(ValueError, match="empty"):
        fn(np.zeros((0, 2)))
    with pytest.raises(ValueError, match="shape"):
        fn(np.zeros((2, 2, 2)))


def test_bad_time_axis():
    e = np.zeros((5, 2))
    with pytest.raises(ValueError, match="samples"):
        m.iae(np.arange(4.0), e)
    with pytest.raises(ValueError, match="increasing"):
        m.iae(np.array([0, 1, 1, 2, 3.0]), e)
    with pytest.raises(ValueError, match="NaN"):
        m.settling_time(np.array([0, 1, np.nan, 3, 4.0]), e, 0.0)
    with pytest.raises(ValueError, match="two samples"):
        m.total_variation_rate([0.0], [[1.0, 2.0]])


def test_bad_parameters():
    t = _t(1.0)
    y = np.zeros((len(t), 2))
    with pytest.raises(ValueError, match="y_final"):
        m.overshoot(t, y, 0.0, [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="lo"):
        m.rise_time(t, y, 0.0, 1.0, lo=0.9, hi=0.1)
    with pytest.raises(ValueError, match="band"):
        m.settling_time(t, y, 1.0, band=-0.1)
    with pytest.raises(ValueError, match="tau_max"):
        m.saturation_fraction(y, 0.0)
    with pytest.raises(ValueError, match="NaN"):
        m.overshoot(t, y, np.nan, 1.0)


# ----------------------------------------------------------------- SimResult level

def _result(controller, *, case="case2", ex=0.01, ez=0.02, offset=(0.0, 0.0), T=2.0, limit=None):
    """A synthetic run: Xr = Xd (no contact), X = Xr - error with a chosen RMSE per axis.

    The error per axis is offset + amp * sign(sin(2 pi 5 t)) (a square wave), so its
    std is amp and its RMSE sqrt(amp^2 + offset^2).
    """
    t = _t(T)
    n = len(t)
    Xd = np.column_stack([0.4 + 0.05 * np.sin(t), 0.3 + 0.0 * t])
    sq = np.where(np.sin(2 * np.pi * 5 * t + 1e-3) >= 0, 1.0, -1.0)
    err = np.column_stack([offset[0] + ex * sq, offset[1] + ez * sq])
    X = Xd - err
    z2, z3 = np.zeros((n, 2)), np.zeros((n, 3))
    u = np.column_stack([np.sin(2 * np.pi * t), 2 * np.cos(2 * np.pi * t)])
    F = np.column_stack([np.zeros(n), np.where(t >= T - 1.0, 3.0, 0.0)])
    tau = np.column_stack([np.linspace(0, 2, n), np.zeros(n), np.ones(n)])
    meta = {"case": case}
    if limit is not None:
        meta["torque_limit"] = limit
    return SimResult(case=case, controller=controller, t=t, X=X, Xdot=z2, Xd=Xd, Xr=Xd.copy(), u=u,
                     tau=tau, tau_applied=tau, F_e=F, q=z3, qdot=z3, theta=z3, q_ref=z3,
                     disturbance=z2, base_accel=z2, phi_hat=z2, s=z2, meta=meta)


def test_case_metrics_values_and_json():
    r = _result("fontsm_dob", ex=0.01, ez=0.02, offset=(0.03, 0.0), limit=[1.0, 1.0, 1.0])
    d = m.case_metrics(r)
    # square wave +/-0.01 on offset 0.03: std 0.01, RMSE sqrt(0.01^2 + 0.03^2)
    assert d["std_x"] == pytest.approx(0.01, rel=1e-3)
    assert d["rmse_x"] == pytest.approx(math.hypot(0.01, 0.03), rel=1e-3)
    assert d["rmse_z"] == pytest.approx(0.02, rel=1e-12)
    assert d["max_abs_x"] == pytest.approx(0.04)
    assert d["rmse_path_x"] == pytest.approx(d["rmse_x"])  # Xr = Xd here
    assert d["iae_z"] == pytest.approx(0.02 * 2.0, rel=1e-3)
    # u_x = sin(2 pi t) over 2 s: TV = 4 per period * 2 periods = 8 -> 4 N/s; peak 1
    assert d["u_tv_rate_x"] == pytest.approx(4.0, rel=1e-4)
    assert d["u_peak_z"] == pytest.approx(2.0)
    # F_z = 3 N for the last 1 s of 2 s: RMS = 3 sqrt(1/2); final = 3
    assert d["fe_rms_z"] == pytest.approx(3 / math.sqrt(2), rel=1e-3)
    assert d["fe_peak_z"] == 3.0 and d["fe_final_z"] == 3.0 and d["fe_final_x"] == 0.0
    # tau_1 ramps 0 -> 2: |tau| >= 0.95 over the last (2 - 0.95)/2 of samples; tau_3 = 1 always.
    assert d["sat_frac_j1"] == pytest.approx(1.05 / 2, abs=2e-3)
    assert d["sat_frac_j2"] == 0.0 and d["sat_frac_j3"] == 1.0
    assert "overshoot_x" not in d
    assert all(isinstance(v, float) for v in d.values())
    json.dumps(d)


def test_case_metrics_skip_and_no_limit():
    r = _result("fontsm", T=2.0)
    d = m.case_metrics(r, skip=1.0)
    assert "sat_frac_j1" not in d
    assert d["duration"] == pytest.approx(1.0)
    assert d["fe_rms_z"] == pytest.approx(3.0, rel=1e-3)  # only the contact second is left
    with pytest.raises(ValueError, match="skip"):
        m.case_metrics(r, skip=5.0)


def test_case_metrics_case1_step():
    # X = target (1 - exp(-t/T)) from 0 -> overshoot 0, rise T ln 9, settling T ln 50.
    T = 0.2
    r = _result("fontsm_dob", case="case1", T=3.0)
    tgt = np.array([0.4, 0.3])
    r.Xd = np.tile(tgt, (len(r.t), 1))
    r.Xr = r.Xd.copy()
    r.X = tgt * (1 - np.exp(-r.t / T))[:, None]
    d = m.case_metrics(r)
    assert d["overshoot_x"] == 0.0
    assert d["rise_time_z"] == pytest.approx(T * math.log(9), abs=1e-5)
    assert d["settling_time_x"] == pytest.approx(T * math.log(50), abs=1e-5)


def test_case_metrics_bad_shapes_and_nan():
    r = _result("fontsm")
    r.X = r.X[:, :1]
    with pytest.raises(ValueError, match="result.X"):
        m.case_metrics(r)
    r = _result("fontsm")
    r.u[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        m.case_metrics(r)


# ----------------------------------------------------------------- paper comparison

def test_paper_numbers():
    rows = {(r["axis"], r["metric"], r["baseline"]): r["paper_percent"] for r in m.PAPER_CASE2_REDUCTIONS}
    assert len(rows) == 8
    assert rows[("x", "std", "pd_leso")] == 41.97 and rows[("x", "std", "fontsm")] == 49.67
    assert rows[("x", "rmse", "pd_leso")] == 59.94 and rows[("x", "rmse", "fontsm")] == 70.36
    assert rows[("z", "std", "pd_leso")] == 36.28 and rows[("z", "std", "fontsm")] == 10.00
    assert rows[("z", "rmse", "pd_leso")] == 53.19 and rows[("z", "rmse", "fontsm")] == 32.73


def test_reduction_table_on_synthetic_runs():
    # Zero-mean square-wave errors: std = RMSE = amplitude. Amplitudes (x, z):
    # ours (0.006, 0.009), PD-LESO (0.01, 0.018), FONTSM (0.02, 0.010)
    # -> x: 40 % and 70 % lower; z: 50 % and 10 % lower, for both STD and RMSE.
    runs = {"fontsm_dob": _result("fontsm_dob", ex=0.006, ez=0.009),
            "pd_leso": _result("pd_leso", ex=0.01, ez=0.018),
            "fontsm": _result("fontsm", ex=0.02, ez=0.010)}
    mets = {k: m.case_metrics(v) for k, v in runs.items()}
    rows = m.reduction_table(mets)
    assert len(rows) == 8
    expected = {("x", "pd_leso"): 40.0, ("x", "fontsm"): 70.0, ("z", "pd_leso"): 50.0, ("z", "fontsm"): 10.0}
    for r in rows:
        assert r["ours_percent"] == pytest.approx(expected[(r["axis"], r["baseline"])], abs=1e-6)
        assert r["difference"] == pytest.approx(r["ours_percent"] - r["paper_percent"])
    md = m.format_reduction_markdown(rows)
    lines = md.strip().splitlines()
    assert lines[0] == "| axis | metric | baseline | paper % | ours % |"
    assert len(lines) == 2 + 8
    assert "| x | STD | PD-LESO | 41.97 | 40.00 |" in lines
    table = m.metrics_markdown(mets, keys=("rmse_x", "std_z", "nonexistent"))
    assert "| FONTSM-DOB | 0.006 | 0.009 | - |" in table
    with pytest.raises(ValueError, match="pd_leso"):
        m.reduction_table({"fontsm_dob": mets["fontsm_dob"], "fontsm": mets["fontsm"]})
