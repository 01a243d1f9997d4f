"""The world-frame reference (``reference.frame: world``) and the vehicle's sensors.

* uam_control.base_motion: the map of a world point into the arm's frame B is the inverse of
  B's pose, is the identity at the start pose, and its velocity is the time derivative of the
  mapped point along a moving, rotating pose (central differences);
* the vehicle's sensors (uam_sim.realism.VehicleSensors): exact when off; with noise, the
  stated RMS per channel and its own stream (the same noise at a tick whether earlier ticks
  were read or not); the arm's readings are the same with the vehicle's noise on or off;
* the band-limited compensation's pose filter (PoseFilter): nothing at tau = 0, a still pose
  kept, a first-order lag of position and attitude with the right velocity and rate, skipped
  ticks stepped exactly;
* on the aircraft in light wind, the compensated reference holds the gripper in the world (the
  body-frame one lets it ride with the vehicle), the band-limited one part of the way; with a
  vehicle 1e6 x heavier both frames give the same arm motion;
* a world-frame reference on a hovering plant is refused, in-process and by uam-case.
"""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from uam_control import base_motion as bm
from uam_control.config import ConfigError, load_config


def _quat(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * a])


def _pose(t):
    """A moving, rotating vehicle: position, quaternion, world velocity, body rate at t."""
    p = np.array([0.2 + 0.05 * np.sin(3 * t), 0.01 * t, -0.05 + 0.03 * np.cos(2 * t)])
    v = np.array([0.15 * np.cos(3 * t), 0.01, -0.06 * np.sin(2 * t)])
    th = 0.2 * np.sin(4 * t)                       # pitch about the body y axis
    q = _quat([0.0, 1.0, 0.0], th)
    w = np.array([0.0, 0.8 * np.cos(4 * t), 0.0])  # d(th)/dt about y
    return p, q, v, w


def test_to_body_inverts_from_body_and_is_the_identity_at_the_start_pose():
    m3 = bm.mount_vector((-0.2, 0.05))
    X = np.array([0.41, 0.23])
    at_rest = bm.odometry(-m3, [1.0, 0.0, 0.0, 0.0], np.zeros(3), np.zeros(3))
    r, rd, rdd = bm.to_body(X, [0.1, -0.2], [1.0, 2.0], at_rest, m3)
    np.testing.assert_allclose(r, X, atol=1e-15)
    np.testing.assert_allclose(rd, [0.1, -0.2], atol=1e-15)
    np.testing.assert_allclose(rdd, [1.0, 2.0], atol=1e-15)
    for t in (0.1, 0.7, 1.3):
        p, q, v, w = _pose(t)
        odo = bm.odometry(p, q, v, w)
        r, _, _ = bm.to_body(X, np.zeros(2), np.zeros(2), odo, m3)
        np.testing.assert_allclose(bm.from_body(r, odo, m3), X, atol=1e-14)
        np.testing.assert_allclose(bm.gripper_in_world(r[None], p[None], q[None], m3)[0], X, atol=1e-14)


def test_the_compensated_velocity_is_the_derivative_of_the_compensated_point():
    """r(t) = to_body(X_w(t), pose(t)); its central difference equals to_body's r' to O(h^2)."""
    m3 = bm.mount_vector((-0.2, 0.05))

    def X_w(t):
        return np.array([0.45 - 0.02 * t ** 2, 0.2 + 0.03 * t]), np.array([-0.04 * t, 0.03])

    h = 1e-5
    for t in (0.2, 0.9):
        def r_at(s):
            X, Xd = X_w(s)
            return bm.to_body(X, Xd, np.zeros(2), bm.odometry(*_pose(s)), m3)
        fd = (r_at(t + h)[0] - r_at(t - h)[0]) / (2 * h)
        np.testing.assert_allclose(r_at(t)[1], fd, atol=1e-8)


def test_vehicle_sensors_are_exact_when_off_and_have_the_stated_noise_on_their_own_stream():
    from uam_sim.realism import NOISE_BLOCK, VehicleSensors
    p, q, v, w = _pose(0.4)
    f = np.array([0.1, 0.0, -9.8])
    off = VehicleSensors(load_config())
    odo, (gyro, acc) = off.read(7, p, q, v, w, f)
    exact = bm.odometry(p, q, v, w)
    for a, b in zip(odo, exact):
        assert np.array_equal(a, b)
    assert np.array_equal(gyro, w) and np.array_equal(acc, f)

    sig = {'odometry_position_noise': 5e-4, 'odometry_attitude_noise': 2e-3, 'odometry_velocity_noise': 5e-3,
           'odometry_rate_noise': 1e-3, 'imu_gyro_noise': 2e-3, 'imu_accel_noise': 1.6e-2}
    cfg = load_config(overrides={f'sensing.{k}': s for k, s in sig.items()})
    vs = VehicleSensors(cfg)
    n = 2 * NOISE_BLOCK
    err = {k: [] for k in sig}
    for k in range(n):
        o, (g, a) = vs.read(k, p, q, v, w, f)
        err['odometry_position_noise'].append(o.position - exact.position)
        # attitude: the small rotation between the true and the measured orientation, in the body
        dR = bm.rotation(q).T @ bm.rotation(o.quaternion)
        err['odometry_attitude_noise'].append([dR[2, 1], dR[0, 2], dR[1, 0]])
        err['odometry_velocity_noise'].append(o.velocity - exact.velocity)
        err['odometry_rate_noise'].append(o.rate - exact.rate)
        err['imu_gyro_noise'].append(g - w)
        err['imu_accel_noise'].append(a - f)
        assert abs(np.linalg.norm(o.quaternion) - 1.0) < 1e-12
    for k, s in sig.items():
        rms = np.sqrt(np.mean(np.square(err[k]), axis=0))
        # 3 n samples a channel: the RMS of n normals is within 5 % of sigma with p > 0.999
        np.testing.assert_allclose(rms, s, rtol=0.05, err_msg=k)
    # tick k's noise does not depend on which ticks were read before it
    again = VehicleSensors(cfg)
    k = NOISE_BLOCK + 17
    got = again.read(k, p, q, v, w, f)[0].position
    vs.reset()
    for j in range(k):
        vs.row(j)
    assert np.array_equal(vs.read(k, p, q, v, w, f)[0].position, got)
    with pytest.raises(ValueError, match='tick order'):
        vs.row(0)


def test_the_arms_sensors_do_not_change_with_the_vehicles_noise():
    pytest.importorskip('mujoco')
    from uam_sim.simulate import simulate
    noisy = {'sensing.odometry_position_noise': 1e-3, 'sensing.imu_gyro_noise': 1e-2,
             'sensing.joint_encoder_noise': 1e-4}
    a = simulate(load_config(overrides={'sensing.joint_encoder_noise': 1e-4}), case='case2',
                 controller='pd_leso', engine='uam', duration=0.05)
    b = simulate(load_config(overrides=noisy), case='case2', controller='pd_leso', engine='uam', duration=0.05)
    # body-frame reference: the odometry's noise reaches no signal of the arm
    for f in a.ARRAY_FIELDS:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f


WIND = {'wind.mean': [5.0, 0.0, 0.0], 'wind.speed_20ft': 7.7}


def test_the_pose_filter_passes_a_still_pose_and_nothing_at_zero_time_constant():
    odo = bm.odometry(*_pose(0.3))
    assert bm.PoseFilter(0.0, 1e-3)(7, odo) is odo           # tau = 0: the odometry itself
    f = bm.PoseFilter(0.5, 1e-3)
    still = bm.odometry([0.1, 0.0, -0.2], _quat([0.2, 1.0, 0.1], 0.3), np.zeros(3), np.zeros(3))
    for k in range(50):
        out = f(k, still)
    np.testing.assert_allclose(out.position, still.position, atol=1e-15)
    np.testing.assert_allclose(out.quaternion, still.quaternion, atol=1e-15)
    np.testing.assert_allclose(out.velocity, 0.0, atol=1e-13)
    np.testing.assert_allclose(out.rate, 0.0, atol=1e-13)
    for bad in (-1.0, float('nan')):
        with pytest.raises(ValueError):
            bm.PoseFilter(bad, 1e-3)


def test_the_pose_filter_is_a_first_order_lag_in_position_and_attitude():
    """A ramp in position (v) and a steady pitch rate (w): after 10 tau the filtered pose lags
    the true one by v tau and by the angle w tau, and moves with the true velocity and rate
    (the first-order lag's steady state, to the O(dt / tau) of its discrete step)."""
    tau, dt, n = 0.2, 1e-3, 2000
    v, w = np.array([0.3, 0.0, -0.1]), 0.5
    f = bm.PoseFilter(tau, dt)
    for k in range(n + 1):
        t = k * dt
        out = f(k, bm.odometry(v * t, _quat([0, 1, 0], w * t), v, [0.0, w, 0.0]))
    t = n * dt
    np.testing.assert_allclose(v * t - out.position, v * tau, rtol=5e-3)
    # its velocity, reported in the filtered frame as odometry is: the true one once in W
    np.testing.assert_allclose(bm.rotation(out.quaternion) @ out.velocity, v, rtol=5e-3)
    pitch = 2.0 * np.arctan2(out.quaternion[2], out.quaternion[0])
    assert w * t - pitch == pytest.approx(w * tau, rel=5e-3)
    np.testing.assert_allclose(out.rate, [0.0, w, 0.0], rtol=5e-3, atol=1e-12)


def test_the_pose_filter_steps_over_skipped_ticks_exactly():
    """A real-time controller that skips ticks passes their numbers: one call over n ticks of a
    held pose moves the filtered position as n calls do."""
    a, b = bm.PoseFilter(0.3, 1e-3), bm.PoseFilter(0.3, 1e-3)
    start = bm.odometry(np.zeros(3), [1.0, 0, 0, 0], np.zeros(3), np.zeros(3))
    held = bm.odometry([0.2, 0.0, 0.1], [1.0, 0, 0, 0], np.zeros(3), np.zeros(3))
    a(0, start), b(0, start)
    for k in range(1, 11):
        pa = a(k, held).position
    pb = b(10, held).position
    np.testing.assert_allclose(pb, pa, rtol=1e-13)
    assert 0.0 < pb[0] < 0.2


def test_the_world_frame_reference_holds_the_gripper_in_the_world():
    """Case 2 in light wind (W_20 = 7.7 m/s, mean 5 m/s), 1 s: the wind pushes the vehicle
    centimetres. With the body-frame reference the gripper rides with it; with the world-frame
    one the arm takes the base's motion out: at least 90 % less world-frame error."""
    pytest.importorskip('mujoco')
    from uam_sim.batch import run_metrics
    from uam_sim.simulate import simulate
    err = {}
    for frame in ('body', 'world'):
        cfg = load_config(overrides=dict(WIND, **{'reference.frame': frame}))
        r = simulate(cfg, case='case2', controller='fontsm_dob', engine='uam', duration=1.0)
        m = run_metrics(r, cfg)
        err[frame] = np.hypot(m['world_rmse_x'], m['world_rmse_z'])
        if frame == 'world':
            # the recorded X_d is what the controller got: the plan mapped into B, not the plan
            assert np.abs(r.Xd - r.meta['plan_world']).max() > 1e-3
    print(f"world-frame gripper error, 1 s in light wind: body {err['body']:.3e} m, world {err['world']:.3e} m")
    assert err['body'] > 5e-3           # the vehicle moved the gripper (the check is not trivial)
    assert err['world'] < 0.1 * err['body']


def test_the_band_limited_compensation_takes_out_part_of_the_drift():
    """The same light wind, 2 s: through the low-pass (tau = 1 s) the arm follows the vehicle's
    drift late, so the gripper's world-frame error lies between the full compensation's and the
    body frame's (tau -> infinity: the start pose for ever, the body frame)."""
    pytest.importorskip('mujoco')
    from uam_sim.batch import run_metrics
    from uam_sim.simulate import simulate
    err = {}
    for name, ov in (('body', {'reference.frame': 'body'}), ('full', {'reference.frame': 'world'}),
                     ('lowpass', {'reference.frame': 'world', 'reference.compensation_time_constant': 1.0})):
        cfg = load_config(overrides=dict(WIND, **ov))
        m = run_metrics(simulate(cfg, case='case2', controller='pd_leso', engine='uam', duration=2.0), cfg)
        err[name] = np.hypot(m['world_rmse_x'], m['world_rmse_z'])
    print('world-frame gripper error, 2 s in light wind: ' + ', '.join(f'{k} {v:.3e} m' for k, v in err.items()))
    assert err['full'] < err['lowpass'] < err['body']


def test_on_a_very_heavy_vehicle_both_frames_give_the_same_arm_motion():
    """Vehicle mass and inertia x 1e6: it barely moves, so the map into B is the identity to
    within B's displacement d and tilt a: the references differ by at most d + a r (r the
    arm's reach) and the gripper paths, which follow the references with the same closed loop,
    by at most twice that."""
    pytest.importorskip('mujoco')
    from uam_sim.simulate import simulate
    cfg = load_config()
    v, arm = cfg.vehicle, cfg.arm
    heavy = {'vehicle.mass': v.mass * 1e6, 'vehicle.inertia': [i * 1e6 for i in v.inertia],
             'vehicle.thrust_max': v.thrust_max * 1e6}
    rs = {fr: simulate(load_config(overrides=dict(heavy, **{'reference.frame': fr})), case='case2',
                       controller='fontsm_dob', engine='uam', duration=0.5) for fr in ('body', 'world')}
    veh = rs['world'].meta['vehicle']
    m3 = bm.mount_vector(v.arm_mount)
    pB = np.array([p + bm.rotation(q) @ m3 for p, q in zip(veh['position'], veh['quaternion'])])
    d = np.linalg.norm(pB - pB[0], axis=1).max()
    tilt = (2.0 * np.arccos(np.clip(np.abs(veh['quaternion'][:, 0]), 0.0, 1.0))).max()
    reach = np.hypot(*arm.base_position) + sum(arm.link_lengths) + arm.tool_length
    bound = 2.0 * (d + tilt * reach)
    dX = np.abs(rs['world'].X - rs['body'].X).max()
    print(f'heavy vehicle: |dX| = {dX:.3e} m, bound {bound:.3e} m')
    assert dX <= bound
    assert np.abs(rs['body'].X - rs['body'].X[0]).max() > 1e3 * bound


def test_a_world_frame_reference_on_a_hovering_plant_is_refused(tmp_path):
    from uam_sim.simulate import simulate
    cfg = load_config(overrides={'reference.frame': 'world'})
    for engine in ('builtin', 'mujoco'):
        with pytest.raises(ConfigError, match="engine 'uam'"):
            simulate(cfg, case='case2', controller='pd_leso', engine=engine, duration=0.01)
    params = tmp_path / 'world.yaml'
    params.write_text('/**:\n  ros__parameters:\n    reference:\n      frame: world\n')
    p = subprocess.run([sys.executable, '-m', 'uam_control.tools.launcher', '--controller', 'pd_leso',
                        '--params-file', str(params), '--out', str(tmp_path / 'out'), '--no-plots'],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    assert '--engine uam' in p.stderr and 'Traceback' not in p.stderr
    assert not (tmp_path / 'out').exists() or not any((tmp_path / 'out').rglob('*.mcap'))
