"""Model error, sensors and actuators (uam_sim.realism, config sensing/actuation/model_error).

Expected values come from the definitions in docs/decisions.md §18: an encoder reads the
nearest multiple of 2 pi / 2^bits; the differentiator is a first-order low-pass of the
backward difference; the force sensor adds a per-run bias and white noise; the actuators
apply (1 + e_j) delta(tau_j) n ticks late; the true parameters are nominal * (1 + e), e
uniform in [-a, a].
"""
import math

import numpy as np
import pytest
from scipy import stats

from uam_control.config import load_config
from uam_control.trajectory import case_plan
from uam_sim import kernels as kn
from uam_sim.plant import Plant, saturate
from uam_sim.realism import NOISE_BLOCK, Sensors, true_config
from uam_sim.simulate import simulate

pytestmark = pytest.mark.unit

CFG = load_config()
Q0 = case_plan(CFG, "case2").q_start


def _cfg(**over):
    return CFG.with_overrides(over)


def test_all_off_is_the_nominal_exact_world():
    assert true_config(CFG) is CFG
    p = Plant(CFG, Q0)
    for _ in range(5):
        m = p.measure()
        for k in ("q", "qd", "theta", "thetad", "F_e", "Xdd"):
            assert np.array_equal(m[k], m[k + "_true"]), k
        p.step([0.3, -0.2, 0.1])
    assert np.array_equal(p.tau_applied, saturate([0.3, -0.2, 0.1], p.tau_max))


def test_encoder_reads_the_nearest_multiple_of_its_resolution():
    bits = 10
    lsb = 2 * math.pi / 2 ** bits
    p = Plant(_cfg(**{"sensing.joint_encoder_bits": bits, "sensing.motor_encoder_bits": bits}), Q0)
    for _ in range(50):
        m = p.measure()
        for meas, true in (("q", "q_true"), ("theta", "theta_true")):
            n = m[meas] / lsb
            np.testing.assert_allclose(n, np.round(n), atol=1e-9)          # on the grid
            assert np.all(np.abs(m[meas] - m[true]) <= lsb / 2 + 1e-15)     # the nearest point
        p.step([0.5, -0.5, 0.2])


def test_differentiator_is_a_low_passed_backward_difference():
    # A ramp q = q0 + w t read exactly: the difference is w at every tick after the first, so
    # the filtered velocity is w (1 - a^k) with a = exp(-2 pi fc dt) (it starts at rest).
    fc, dt = 50.0, CFG.simulation.dt
    s = Sensors(_cfg(**{"sensing.velocity_cutoff": fc}))
    a = math.exp(-2 * math.pi * fc * dt)
    w = np.array([0.3, -0.2, 0.7])
    out = np.empty(kn.SN_SIZE)
    ms = np.zeros(kn.MS_SIZE)
    for k in range(40):
        x = np.zeros(16)
        x[0:3] = 0.1 + w * k * dt
        x[3:6] = 99.0                      # the plant's velocity: not what the sensor reports
        s.read(k, x, ms, dt, out)
        np.testing.assert_allclose(out[kn.SN_QD:kn.SN_QD + 3], w * (1 - a ** k), rtol=1e-9, atol=1e-12)


def test_force_sensor_bias_and_noise_have_the_stated_statistics():
    sig, bias_sd = 0.02, 0.1
    cfg = _cfg(**{"sensing.force_noise": [sig, sig], "sensing.force_bias": [bias_sd, bias_sd]})
    s = Sensors(cfg)
    bias = s.sp[kn.SP_FBIAS:kn.SP_FBIAS + 2].copy()
    assert np.all(bias != 0) and np.all(np.abs(bias) < 5 * bias_sd)
    n = 20000
    out = np.empty(kn.SN_SIZE)
    ms = np.zeros(kn.MS_SIZE)
    ms[kn.MS_FE:kn.MS_FE + 2] = [1.5, -0.5]
    F = np.empty((n, 2))
    for k in range(n):
        s.read(k, np.zeros(16), ms, 1e-3, out)
        F[k] = out[kn.SN_FE:kn.SN_FE + 2]
    err = F - [1.5, -0.5] - bias
    # mean 0 (99.9 % interval of the mean of n draws) and standard deviation sig (chi-square)
    assert np.all(np.abs(err.mean(axis=0)) < 3.3 * sig / math.sqrt(n))
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], n - 1)
    var = err.var(axis=0, ddof=1)
    assert np.all((n - 1) * var / sig ** 2 > lo) and np.all((n - 1) * var / sig ** 2 < hi)
    # the bias is a per-run draw: another seed, another bias; the same seed, the same
    other = Sensors(cfg.with_overrides({"disturbance.seed": cfg.disturbance.seed + 1}))
    assert not np.array_equal(other.sp[kn.SP_FBIAS:kn.SP_FBIAS + 2], bias)
    assert np.array_equal(Sensors(cfg).sp[kn.SP_FBIAS:kn.SP_FBIAS + 2], bias)


def test_noise_tick_by_tick_equals_noise_of_a_whole_run():
    cfg = _cfg(**{"sensing.joint_encoder_noise": 1e-4, "sensing.accel_noise": [0.01, 0.01]})
    s = Sensors(cfg)
    n = NOISE_BLOCK + 123
    rows = np.array([s.row(k).copy() for k in range(n)])
    assert np.array_equal(rows, Sensors(cfg).noise(n))
    with pytest.raises(ValueError, match="tick order"):
        s.row(0)


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_actuators_apply_the_scaled_command_delay_ticks_late(delay):
    cfg = _cfg(**{"actuation.delay": delay, "actuation.torque_constant_error": 0.05})
    p = Plant(cfg, Q0)
    assert np.all(p.kappa != 1.0) and np.all(np.abs(p.kappa - 1) < 0.25)
    hold = p.tau_applied.copy()
    cmds = [np.array([0.4, -0.3, 0.2]) * (1 + 0.1 * k) for k in range(8)]
    for k, tau in enumerate(cmds):
        ua = p.actuate(tau)
        expected = hold if k < delay else p.kappa * saturate(cmds[k - delay], p.tau_max)
        np.testing.assert_array_equal(ua, expected)
        p.advance()


def test_true_parameters_are_within_the_stated_error_and_drawn_per_run():
    cfg = _cfg(**{"model_error.inertial": 0.1, "model_error.compliance": 0.2})
    t = true_config(cfg)
    pairs = [(CFG.arm.link_masses, t.arm.link_masses, 0.1), (CFG.arm.link_inertias, t.arm.link_inertias, 0.1),
             (CFG.arm.link_com, t.arm.link_com, 0.1), ((CFG.arm.gripper_mass,), (t.arm.gripper_mass,), 0.1),
             (CFG.transmission.motor_inertia, t.transmission.motor_inertia, 0.1),
             (CFG.transmission.cable_stiffness, t.transmission.cable_stiffness, 0.2),
             (CFG.transmission.cable_damping, t.transmission.cable_damping, 0.2),
             ((CFG.target.stiffness,), (t.target.stiffness,), 0.2)]
    rel = []
    for nom, true, a in pairs:
        r = np.array(true) / np.array(nom) - 1
        assert np.all(np.abs(r) <= a) and np.all(r != 0)
        rel.extend(r / a)
    assert len(set(np.round(rel, 12))) == len(rel)      # independent draws
    # untouched: what the model error does not cover, and the nominal config itself
    assert t.arm.link_lengths == CFG.arm.link_lengths and t.transmission.torque_limit == CFG.transmission.torque_limit
    assert true_config(cfg.with_overrides({"disturbance.seed": 7})) != t
    assert true_config(cfg) == t
    # the plant runs the truth: its equilibrium holds its own gravity load
    p = Plant(cfg, Q0)
    np.testing.assert_allclose(p.tau_applied, p.arm.gravity(Q0))
    assert not np.allclose(p.tau_applied, Plant(CFG, Q0).tau_applied)


def test_one_parameter_factor_scales_that_parameter_only():
    """model_error.<param>_factor: the true value is nominal x factor, every other parameter
    stays nominal (the benchmark's one-at-a-time sweeps), and the random errors still apply
    on top."""
    groups = {
        "link_mass": [("arm", "link_masses"), ("arm", "gripper_mass")],
        "link_inertia": [("arm", "link_inertias")],
        "motor_inertia": [("transmission", "motor_inertia")],
        "cable_stiffness": [("transmission", "cable_stiffness")],
        "cable_damping": [("transmission", "cable_damping")],
        "target_stiffness": [("target", "stiffness")],
    }
    every = [f for fs in groups.values() for f in fs] + [("arm", "link_com")]

    def val(c, sect, name):
        return np.atleast_1d(np.array(getattr(getattr(c, sect), name), dtype=float))
    for g, fs in groups.items():
        t = true_config(_cfg(**{f"model_error.{g}_factor": 1.2}))
        for sect, name in every:
            want = 1.2 if (sect, name) in fs else 1.0
            np.testing.assert_allclose(val(t, sect, name), want * val(CFG, sect, name), rtol=1e-15,
                                       err_msg=f"{g}: {sect}.{name}")
    both = true_config(_cfg(**{"model_error.inertial": 0.1, "model_error.link_mass_factor": 0.8}))
    rand = true_config(_cfg(**{"model_error.inertial": 0.1}))
    np.testing.assert_allclose(val(both, "arm", "link_masses"), 0.8 * val(rand, "arm", "link_masses"), rtol=1e-15)
    np.testing.assert_array_equal(val(both, "arm", "link_inertias"), val(rand, "arm", "link_inertias"))
    # the torque constant: the actuators apply factor x delta(tau)
    from uam_sim.realism import actuation
    assert np.all(actuation(_cfg(**{"model_error.torque_constant_factor": 0.9}))[1] == 0.9)
    assert true_config(_cfg(**{"model_error.torque_constant_factor": 0.9})).arm == CFG.arm


def test_realistic_run_is_deterministic_and_the_controller_sees_the_measurements():
    cfg = _cfg(**{
        "sensing.joint_encoder_bits": 14, "sensing.velocity_cutoff": 100.0, "sensing.force_noise": [0.01, 0.01],
        "actuation.delay": 1, "model_error.inertial": 0.1})
    a = simulate(cfg, case="case2", controller="fontsm_dob", duration=0.3)
    b = simulate(cfg, case="case2", controller="fontsm_dob", duration=0.3)
    for f in a.ARRAY_FIELDS + a.MEASURED_FIELDS:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    assert not np.array_equal(a.q_meas, a.q) and not np.array_equal(a.F_e_meas, a.F_e)
    lsb = 2 * math.pi / 2 ** 14
    assert np.abs(a.q_meas - a.q).max() <= lsb / 2 + 1e-15
    # the applied torque lags the command by the delay
    np.testing.assert_allclose(a.tau_applied[1:], saturate(a.tau[:-1], CFG.transmission.torque_limit))
    exact = simulate(CFG, case="case2", controller="fontsm_dob", duration=0.3)
    assert not np.allclose(exact.X, a.X, atol=1e-9)


def test_shipped_realistic_profile_loads_and_runs():
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / "config" / "realistic.yaml"
    cfg = load_config(path)
    assert cfg.sensing.joint_encoder_bits == 14 and cfg.actuation.delay == 1 and cfg.model_error.inertial > 0
    for alg in ("fontsm_dob", "fontsm", "pd_leso"):
        r = simulate(cfg, case="case2", controller=alg, duration=0.2)
        assert np.all(np.isfinite(r.X)) and r.X.shape == (201, 2)
