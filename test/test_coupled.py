"""The coupled aircraft (engine 'uam': uam_sim.uam_engine): four checks that pin its physics.

* Decoupled limit: vehicle mass, inertia and thrust limit x 1e6 (the flight controller's gains
  are accelerations, so it flies the heavy vehicle the same way): the arm's gripper trajectory
  equals the hovering MuJoCo engine's (its hover acceleration off: the coupled engine injects
  none) within a bound derived from the base motion the heavy vehicle still has.
* Conservation: no gravity, no thrust, no drag, the target let go (a world tether, or the
  grasp's non-central damping on a point mass, would change the momentum): the total linear
  and angular momentum stay constant under arbitrary arm torques over 2 s.
* Hover: arm static (motors held by a PD), no wind, no disturbance force, the vehicle started
  level with equal thrusts and empty integrators: within 1 mm of its setpoint after settling,
  total thrust = total weight.
* Reaction: flight controller off, no gravity: a torque step on motor 1 moves the vehicle as
  momentum requires, against a closed form written here from the config (planar momentum of
  every body with the arm's own kinematics), not from MuJoCo's.
"""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip('mujoco')

from uam_control.config import load_config  # noqa: E402
from uam_control.trajectory import case_plan  # noqa: E402
from uam_sim.plant import make_plant  # noqa: E402
from uam_sim.simulate import simulate  # noqa: E402

#: no gravity, no thrust (flight controller off: the rotors keep their trim, 0 without gravity),
#: no drag, no tether, no disturbance force
FREE = {'arm.gravity': [0.0, 0.0], 'flight_controller.mode': 'off', 'vehicle.air_density': 0.0,
        'target.stiffness': 0.0, 'target.damping': 0.0, 'disturbance.force_amplitude': [0.0, 0.0],
        'disturbance.base_accel_amplitude': [0.0, 0.0]}


def _quat_matrix(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


# ----------------------------------------------------------------------------- decoupled limit
def test_decoupled_limit_gives_the_hovering_arm():
    """Case 2, FONTSM-DOB, 2 s. Tolerance, derived from the heavy vehicle's own motion: in the
    arm's frame B the base motion acts on the arm as a force of at most

        dF = m_arm (|a_B| + |alpha| r + |w|^2 r + g tilt) + K_e (|dp_B| + tilt r_a) + B_e (|v_B| + |w| r_a)

    (the inertial load of B's acceleration, rotation and tilted gravity on the arm's masses
    within r of B's origin, and the change of the world-fixed tether at the gripper, anchor
    within r_a of B's origin). The closed loop holds the gripper to the impedance M, B, K
    (critically damped: its impulse response is >= 0, so its peak response to a bounded force
    is at most dF/K); twice that for the inner loop's own deviation from the target impedance:
    |dX| <= 2 dF / K_x. The vehicle's motion is read from the run (meta['vehicle'], base_accel)."""
    base = {'disturbance.base_accel_amplitude': [0.0, 0.0]}
    cfg = load_config(overrides=base)
    S = 1e6
    v = cfg.vehicle
    heavy = load_config(overrides=dict(base, **{'vehicle.mass': v.mass * S,
                                                'vehicle.inertia': [i * S for i in v.inertia],
                                                'vehicle.thrust_max': v.thrust_max * S}))
    D = 2.0
    rh = simulate(cfg, case='case2', controller='fontsm_dob', engine='mujoco', duration=D)
    ru = simulate(heavy, case='case2', controller='fontsm_dob', engine='uam', duration=D)
    assert ru.X.shape == rh.X.shape
    dt = cfg.simulation.dt
    veh = ru.meta['vehicle']
    w = veh['body_rate']
    alpha = np.gradient(w, dt, axis=0)
    tilt = 2.0 * np.arccos(np.clip(np.abs(veh['quaternion'][:, 0]), 0.0, 1.0))
    mount = np.array([v.arm_mount[0], 0.0, v.arm_mount[1]])
    pB = np.array([p + _quat_matrix(q) @ mount for p, q in zip(veh['position'], veh['quaternion'])])
    dpB = np.linalg.norm(pB - pB[0], axis=1).max()
    vB = np.linalg.norm(np.gradient(pB, dt, axis=0), axis=1).max()
    aB = np.linalg.norm(ru.base_accel, axis=1).max()
    arm, tg = cfg.arm, cfg.target
    r = np.hypot(*arm.base_position) + sum(arm.link_lengths) + arm.tool_length
    r_a = r
    m_arm = sum(arm.link_masses) + arm.gripper_mass + 3 * 0.01
    g = float(np.hypot(*arm.gravity))
    wm, am, tm = np.linalg.norm(w, axis=1).max(), np.linalg.norm(alpha, axis=1).max(), tilt.max()
    dF = (m_arm * (aB + am * r + wm ** 2 * r + g * tm) + tg.stiffness * (dpB + tm * r_a)
          + tg.damping * (vB + wm * r_a))
    bound = 2.0 * dF / min(cfg.impedance.stiffness)
    dX = np.abs(ru.X - rh.X).max()
    print(f'decoupled limit: |dX| = {dX:.3e} m, bound {bound:.3e} m (dF = {dF:.3e} N); '
          f'|dq| = {np.abs(ru.q - rh.q).max():.3e} rad, |dF_e| = {np.abs(ru.F_e - rh.F_e).max():.3e} N')
    assert dX <= bound, (dX, bound)
    # the bound is a small one: the arm moved (the case is not trivial) and the limit is tight
    assert np.abs(rh.X - rh.X[0]).max() > 1e4 * bound


# ----------------------------------------------------------------------------- conservation
def _momentum_drift(substeps: int, T: float = 2.0):
    """Max |P(t) - P(0)| and |L(t) - L(0)| (about W's origin) over T, and their scales (the
    largest momentum of the vehicle alone: what the arm exchanges with it)."""
    import mujoco
    cfg = load_config(overrides=dict(FREE, **{'simulation.substeps': substeps}))
    plant = make_plant(cfg, case_plan(cfg, 'case2').q_start, 'uam', grasp=False)
    e = plant.dynamics
    m, d = e.model, e.data
    M = m.body_subtreemass[0]
    N = int(round(T / cfg.simulation.dt))
    P, L = np.zeros((N, 3)), np.zeros((N, 3))
    Pv = Lv = 0.0
    amp, om, ph = np.array([1.5, 1.0, 0.6]), np.array([7.0, 11.0, 17.0]), np.array([0.3, 1.1, 2.0])
    vb = e._body
    for k in range(N):
        plant.measure()                      # a forward pass at this state
        mujoco.mj_subtreeVel(m, d)
        P[k] = M * d.subtree_linvel[0]
        L[k] = d.subtree_angmom[0] + np.cross(d.subtree_com[0], P[k])
        Pv = max(Pv, np.linalg.norm(m.body_mass[vb] * d.qvel[0:3]))
        Lv = max(Lv, np.linalg.norm(m.body_inertia[vb] * d.qvel[3:6]))
        plant.step(amp * np.sin(om * k * cfg.simulation.dt + ph))
    assert np.abs(e.thrust()).max() == 0.0
    return np.abs(P - P[0]).max(), np.abs(L - L[0]).max(), Pv, Lv


def test_momentum_is_conserved_without_gravity_thrust_and_wind():
    """Tolerance 1e-8 of the momentum the arm exchanges with the vehicle (measured: about 6e-10
    linear, 1.4e-9 angular), and the drift must be integration error: RK4 at half the step
    shrinks it at least 8 times (order >= 3; measured about 15). A force the model leaves out
    or adds (an external one, or the grasp's couple: 3e-3 of the angular momentum) would
    neither be this small nor shrink with the step."""
    dP, dL, Ps, Ls = _momentum_drift(4)
    dP2, dL2, _, _ = _momentum_drift(8)
    print(f'conservation: |dP|/P = {dP / Ps:.2e}, |dL|/L = {dL / Ls:.2e}; at h/2: {dP2 / Ps:.2e}, {dL2 / Ls:.2e}')
    assert Ps > 0.1 and Ls > 0.01                      # the vehicle was pushed around
    assert dP <= 1e-8 * Ps and dL <= 1e-8 * Ls
    assert dP2 <= dP / 8 and dL2 <= dL / 8


# ----------------------------------------------------------------------------- hover
def test_hover_holds_position_and_thrust_equals_weight():
    """Arm static (its motors held at their start angles by a PD), no wind, no disturbance
    force, the target let go; hovering in trim, the flight controller is told to hold a point
    3 cm away (2, 1, -2 cm), 10 s. After settling (the last 2 s): within 1 mm of it, and total
    thrust = total weight (vehicle and arm) within 0.1 % (what remains is the vehicle's
    residual acceleration: a 1e-3 g is 2.6e-2 N). With the target grasped its tether (25 N/m,
    stiffer than the position loop's m K_p K_v = 4.5 N/m at PX4's default gains) holds the
    vehicle back and the velocity integrator takes tens of seconds (docs/decisions.md §30)."""
    cfg = load_config(overrides={'disturbance.force_amplitude': [0.0, 0.0]})
    plant = make_plant(cfg, case_plan(cfg, 'case2').q_start, 'uam', grasp=False)
    e = plant.dynamics
    sp = np.array(e.fc.p_sp) + [0.02, 0.01, -0.02]
    e.fc.reset(sp, e.thrust0, e.alpha0)
    th0 = plant.x[6:9].copy()
    hold = e.world.hold
    N = 10000
    for _ in range(N):
        m = plant.measure()
        plant.step(hold + 50.0 * (th0 - m['theta']) - 1.0 * m['thetad'])
    rec = e.vehicle_record()
    dev = np.linalg.norm(rec['position'] - sp, axis=1)
    weight = e.fc_mass * float(np.hypot(*cfg.arm.gravity))
    T = rec['thrust'].sum(axis=1)
    late = slice(N - 2000, None)
    print(f'hover: deviation at start {dev[0] * 1e3:.1f} mm, after 8 s {dev[late].max() * 1e3:.3f} mm; '
          f'|T - W|/W after 8 s {np.abs(T[late] - weight).max() / weight:.2e}')
    assert dev[0] > 0.029
    assert dev[late].max() < 1e-3
    assert np.abs(T[late] - weight).max() <= 1e-3 * weight


# ----------------------------------------------------------------------------- reaction
def _predicted_vehicle_motion(cfg, x, pv, psi, rotors=True):
    """(v_x, v_z, psi') of the vehicle from zero total momentum, planar (x, z; angles about -y,
    positive from x toward z), from the arm's state x and the vehicle's pose (pv, psi): every
    body's momentum written from the config's masses, inertias and lengths."""
    from uam_sim.mjcf import ROTOR_MASS
    arm, tr, veh = cfg.arm, cfg.transmission, cfg.vehicle
    a = np.array(arm.link_lengths)
    mount, base = np.array(veh.arm_mount), np.array(arm.base_position)
    q, qd, thd = x[0:3], x[3:6], x[9:12]
    phi, phid = np.cumsum(q), np.cumsum(qd)
    bodies = []                                   # (mass, position in B, its rate in B, inertia, relative rate)
    j, jd = base.copy(), np.zeros(2)
    for k in range(3):
        e = np.array([np.cos(phi[k]), np.sin(phi[k])])
        ed = np.array([-np.sin(phi[k]), np.cos(phi[k])]) * phid[k]
        c = arm.link_com[k] * a[k]
        bodies.append((arm.link_masses[k], j + c * e, jd + c * ed, arm.link_inertias[k], phid[k]))
        j, jd = j + a[k] * e, jd + a[k] * ed
    bodies.append((arm.gripper_mass, j + arm.tool_length * e, jd + arm.tool_length * ed, 0.0, 0.0))
    for i in range(3):
        bodies.append((ROTOR_MASS, base.copy(), np.zeros(2), tr.motor_inertia[i] if rotors else 0.0, thd[i]))
    Rm = np.array([[np.cos(psi), -np.sin(psi)], [np.sin(psi), np.cos(psi)]])

    def momentum(u):
        vv, w = u[0:2], u[2]
        P = veh.mass * vv
        L = veh.inertia[1] * w + veh.mass * (pv[0] * vv[1] - pv[1] * vv[0])
        for m, b, bd, inertia, rel in bodies:
            rb = Rm @ (mount + b)
            r = pv + rb
            vel = vv + w * np.array([-rb[1], rb[0]]) + Rm @ bd
            P = P + m * vel
            L = L + m * (r[0] * vel[1] - r[1] * vel[0]) + inertia * (w + rel)
        return np.array([P[0], P[1], L])
    b0 = momentum(np.zeros(3))
    A = np.column_stack([momentum(np.eye(3)[i]) - b0 for i in range(3)])
    return np.linalg.solve(A, -b0)


def test_arm_torque_step_moves_the_free_vehicle_as_momentum_requires():
    """0.5 N m on motor 1 from t = 0 for 0.5 s (others 0), from rest. Tolerance 1e-7 of the
    peak of each: the closed form uses the config's numbers and the arm's kinematics, MuJoCo its
    own; what differs is RK4's momentum drift (< 1e-8: the conservation check) and rounding
    (measured: 1.4e-10). Left out of the closed form, the rotors' spin J_m theta' alone moves it
    by more than 1e-3: the check sees every body's share."""
    cfg = load_config(overrides=FREE)
    plant = make_plant(cfg, case_plan(cfg, 'case2').q_start, 'uam', grasp=False)
    d = plant.dynamics.data
    N = 500
    got, want, no_rotor = np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, 3))
    for k in range(N):
        plant.measure()
        pv = d.qpos[[0, 2]].copy()
        psi = -2.0 * np.arctan2(d.qpos[5], d.qpos[3])     # pitch about +y -> angle about -y
        got[k] = d.qvel[0], d.qvel[2], -d.qvel[4]
        want[k] = _predicted_vehicle_motion(cfg, plant.x, pv, psi)
        no_rotor[k] = _predicted_vehicle_motion(cfg, plant.x, pv, psi, rotors=False)
        plant.step([0.5, 0.0, 0.0])
    peak = np.abs(got).max(axis=0)
    err = np.abs(want - got).max(axis=0) / peak
    print(f'reaction: peak vehicle v_x, v_z, pitch rate {peak}, closed-form error (relative) {err}, '
          f'without the rotors\' spin {np.abs(no_rotor - got).max(axis=0) / peak}')
    assert peak[2] > 1.0                              # it turned: rad/s
    assert np.all(err <= 1e-7)
    assert np.abs(no_rotor - got).max(axis=0).max() / peak.max() > 1e-3
    # the vehicle turns against the arm: motor 1 drives link 1 toward +q, the body the other way
    assert plant.x[0] > plant.q0[0] and got[-1, 2] < 0.0
    # out of the plane nothing moves
    assert abs(d.qvel[1]) < 1e-12 and abs(d.qvel[3]) < 1e-12 and abs(d.qvel[5]) < 1e-12


# ----------------------------------------------------------------------------- the rest of the engine
def test_every_registered_controller_runs_on_the_coupled_plant():
    """simulate(engine='uam') with each controller of the registry: finite, the vehicle's state
    at every tick in meta['vehicle'] (the hovering engines' results carry none)."""
    from uam_control import registry
    cfg = load_config()
    for name in registry.names():
        r = simulate(cfg, case='case2', controller=name, engine='uam', duration=0.3)
        veh = r.meta['vehicle']
        assert r.meta['engine'] == 'uam'
        assert veh['position'].shape == (len(r.t), 3) and veh['thrust'].shape == (len(r.t), 4)
        assert np.isfinite(r.X).all() and np.isfinite(r.tau).all() and np.isfinite(veh['position']).all()
        # the arm stays on its task: within 5 mm of the hovering plant's start point
        assert np.abs(r.X - r.X[0]).max() < 5e-3
    assert 'vehicle' not in simulate(cfg, case='case2', engine='mujoco', duration=0.01).meta


def test_dryden_gusts_have_the_stated_intensity_and_their_own_stream():
    """The low-altitude Dryden gusts (W_20 = 15 m/s at 10 m, mean wind 20 m/s) over 20000 s at
    100 Hz: each component's standard deviation is sigma within 8 % (the estimate's own error,
    sqrt(2 L / (V T)), is below 2 %), the mean is the mean wind; the gusts come from their own
    stream: the same seed gives the same gusts, another seed others."""
    from uam_sim.wind import DrydenWind, dryden_low_altitude
    over = {'wind.mean': [20.0, 0.0, 0.0], 'wind.speed_20ft': 15.0, 'wind.altitude': 10.0,
            'simulation.dt': 0.01}
    cfg = load_config(overrides=over)
    w = DrydenWind(cfg)
    n = 2_000_000
    s = w.series(n)
    g = np.array([w.at(k) for k in range(100)])            # tick by tick: the same draws
    assert np.array_equal(g, s[:100])
    sigma, L = dryden_low_altitude(15.0, 10.0)
    assert sigma[2] == pytest.approx(1.5) and L[2] == pytest.approx(10.0)
    std = s.std(axis=0)
    print(f'Dryden: std {std}, sigma {sigma}, mean {s.mean(axis=0)}')
    assert np.all(np.abs(std / sigma - 1.0) < 0.08), (std, sigma)
    assert np.abs(s.mean(axis=0) - [20.0, 0.0, 0.0]).max() < 0.2
    again = DrydenWind(cfg)
    assert np.array_equal(np.array([again.at(k) for k in range(100)]), g[:100])
    other = DrydenWind(cfg.with_overrides({'disturbance.seed': 7}))
    assert not np.array_equal(np.array([other.at(k) for k in range(100)]), g[:100])


@pytest.mark.parametrize('key, value, words', [
    ('vehicle.thrust_min', 9.0, 'vehicle.thrust_max = 8.54858: must be > vehicle.thrust_min = 9.0'),
    ('flight_controller.tilt_max', 1.6, 'flight_controller.tilt_max = 1.6: must be in (0, 1.5]'),
    ('flight_controller.mode', 'manual', 'flight_controller.mode = \'manual\': must be one of position, off'),
    ('wind.altitude', 400.0, 'wind.altitude = 400.0: must be in (0, 304.8]'),
    ('vehicle.inertia', [0.02, 0.0, 0.04], 'vehicle.inertia = 0.0: must be > 0'),
])
def test_bad_vehicle_values_fail_with_one_line(key, value, words):
    from uam_control.params import ConfigError
    with pytest.raises(ConfigError) as err:
        load_config(overrides={key: value})
    msg = str(err.value)
    assert words in msg and '\n' not in msg, msg


def test_a_position_rate_that_does_not_divide_the_control_rate_fails_with_one_line():
    """Checked where the autopilot is built (a hovering run does not care about its rate)."""
    from uam_control.params import ConfigError
    from uam_sim.flight import FlightController
    cfg = load_config(overrides={'flight_controller.position_rate': 300.0})
    with pytest.raises(ConfigError, match=r'^flight_controller.position_rate = 300.0: must divide the control '
                                          r'rate 1/simulation.dt = 1000 Hz into whole periods$'):
        FlightController(cfg, 1.0, [1.0, 1.0, 1.0], [0.0, 0.0, 9.81])


def test_mixer_gives_yaw_the_lowest_priority():
    """A yaw error too large for the rotors' limits: thrust, roll and pitch torque are kept
    exactly and the yaw torque is reduced, not the other way round (without this, the arm's
    weight moment on a rolled vehicle, which has a yaw part, tipped it over in turbulence)."""
    from uam_sim.flight import FlightController, allocation
    cfg = load_config()
    g = [0.0, 0.0, 9.81]
    fc = FlightController(cfg, 2.6, [0.03, 0.05, 0.06], g)
    fc.reset(np.zeros(3), np.full(4, 2.6 * 9.81 / 4), [0.0, 0.2 / 0.05, 0.0])
    out = np.zeros(4)
    half = np.array([np.cos(0.5), 0.0, 0.0, np.sin(0.5)])       # yawed by 1 rad
    fc.step(1, np.zeros(3), half, np.zeros(3), np.zeros(3), out)
    wrench = allocation(cfg) @ out
    assert out.max() <= cfg.vehicle.thrust_max and out.min() >= cfg.vehicle.thrust_min
    assert wrench[0] == pytest.approx(fc.T, rel=1e-12)
    assert wrench[1] == pytest.approx(fc.tau[0], abs=1e-12) and wrench[2] == pytest.approx(fc.tau[1], abs=1e-12)
    assert 0.0 < -wrench[3] < -fc.tau[2] or 0.0 < wrench[3] < fc.tau[2]


def test_the_aircraft_rides_strong_turbulence():
    """W_20 = 15 m/s at 10 m (sigma_u = 2.8, sigma_w = 1.5 m/s), mean wind 5 m/s, Case 2
    FONTSM-DOB for 3 s: the vehicle stays upright (tilt < 0.35 rad; measured 0.19 over 5 s; with
    the yaw-blind mixer of before it passed 0.3 rad at 2.5 s and turned over) and
    the arm keeps its task; the gusts reach the airframe (it moves sideways, y)."""
    cfg = load_config(overrides={'wind.mean': [5.0, 0.0, 0.0], 'wind.speed_20ft': 15.0})
    r = simulate(cfg, case='case2', controller='fontsm_dob', engine='uam', duration=3.0)
    veh = r.meta['vehicle']
    tilt = 2.0 * np.arccos(np.clip(np.abs(veh['quaternion'][:, 0]), 0.0, 1.0))
    assert tilt.max() < 0.35
    assert np.abs(veh['position'][:, 1]).max() > 1e-3
    assert np.std(veh['wind'], axis=0).min() > 0.1
    assert np.sqrt(np.mean((r.Xr - r.X) ** 2)) < 1e-4


@pytest.mark.cli
@pytest.mark.ros
@pytest.mark.slow
def test_uam_case_on_the_whole_aircraft_reports_the_vehicle_and_equals_the_in_process_run(procs, tmp_path):
    """``uam-case --engine uam``: the node stack on the coupled aircraft, lockstep, recorded.
    The arm's signals are the in-process run's (simulate_ticks, the same engine) to 1e-9, and
    /odometry and /imu carry the vehicle at every tick: its pose is the in-process vehicle
    record, its IMU reads the specific force (about -g along the body's z in hover)."""
    import json
    import sys

    from uam_control.tools.analyze import load_session
    from uam_control.ros.interface import read_end_record
    from uam_sim.simulate import simulate_ticks

    out = tmp_path / 'out'
    procs.start('uam-case', [sys.executable, '-m', 'uam_control.tools.launcher', '--case', 'case2',
                             '--controller', 'pd_leso', '--engine', 'uam', '--duration', '0.3',
                             '--out', str(out), '--no-plots', '--no-animate'])
    assert procs.wait('uam-case', 240) == 0, procs.describe()
    run = out / 'case2_pd_leso'
    assert json.loads((run / 'metrics.json').read_text())['engine'] == 'uam'
    assert read_end_record(run / 'logs' / 'plant.end.json')['nodes'][0]['run']['engine'] == 'uam'
    session = load_session(run / 'session.mcap')
    assert not session.cut_short and session.ticks == 301
    assert session.counts['/odometry'] == session.counts['/imu'] == 301
    got = session.result
    ref = simulate_ticks(load_config(), case='case2', controller='pd_leso', duration=0.3, engine='uam')
    for f in ref.ARRAY_FIELDS:
        assert np.max(np.abs(getattr(got, f) - getattr(ref, f))) <= 1e-9, f
    veh = got.meta['vehicle']
    np.testing.assert_allclose(veh['position'], ref.meta['vehicle']['position'][:301], atol=1e-12)
    np.testing.assert_allclose(veh['quaternion'], ref.meta['vehicle']['quaternion'][:301], atol=1e-12)
    # the IMU reads the specific force R^T (a - g): a from the odometry's own velocities (central
    # differences of R v_body), another path than the engine's accelerations the IMU reports
    from mcap_ros2.reader import read_ros2_messages
    msgs = {t: [m.ros_msg for m in read_ros2_messages(str(run / 'session.mcap'), topics=[t])]
            for t in ('/imu', '/odometry')}
    f = np.array([[m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z]
                  for m in msgs['/imu']])
    assert f.shape == (301, 3)

    def rot(o):
        w, x, y, z = o.w, o.x, o.y, o.z
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                         [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                         [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    R = [rot(m.pose.pose.orientation) for m in msgs['/odometry']]
    v = np.array([Rk @ [m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z]
                  for Rk, m in zip(R, msgs['/odometry'])])
    np.testing.assert_allclose(v, ref.meta['vehicle']['velocity'][:301], atol=1e-9)   # the twist is R^T v
    dt = load_config().simulation.dt
    gw = np.array([0.0, 0.0, load_config().arm.gravity[1]])
    a = (v[2:] - v[:-2]) / (2 * dt)
    f_odo = np.array([Rk.T @ (ak - gw) for Rk, ak in zip(R[1:-1], a)])
    assert np.max(np.abs(f[1:-1] - f_odo)) < 0.05 * np.max(np.abs(f)), np.max(np.abs(f[1:-1] - f_odo))
    # from trim: at rest, the accelerometer reads -g along the body's z
    np.testing.assert_allclose(f[0], [0.0, 0.0, -gw[2]], atol=0.2)


@pytest.mark.cli
@pytest.mark.ros
@pytest.mark.slow
def test_uam_case_with_a_world_frame_reference_and_noisy_odometry_equals_the_in_process_run(procs, tmp_path):
    """``reference.frame: world`` (band-limited: tau = 0.5 s) and the realistic noise on
    /odometry and /imu, lockstep, separate processes: the controller node maps the plan into
    the arm's frame at each tick's /odometry, low-passed; the arm's signals are the in-process run's (the same noise, the same map), the
    recorded reference is the mapped one, and the recorded odometry is noisy (not the truth)."""
    import sys

    from uam_control.tools.analyze import load_session
    from uam_sim.simulate import simulate_ticks

    params = tmp_path / 'world.yaml'
    params.write_text('/**:\n  ros__parameters:\n    reference:\n      frame: world\n'
                      '      compensation_time_constant: 0.5\n'
                      '    sensing:\n      odometry_position_noise: 5.0e-4\n      odometry_attitude_noise: 2.0e-3\n'
                      '      odometry_velocity_noise: 5.0e-3\n      odometry_rate_noise: 1.1e-3\n'
                      '      imu_gyro_noise: 1.1e-3\n      imu_accel_noise: 1.6e-2\n')
    out = tmp_path / 'out'
    procs.start('uam-case', [sys.executable, '-m', 'uam_control.tools.launcher', '--case', 'case2',
                             '--controller', 'fontsm_dob', '--engine', 'uam', '--duration', '0.2',
                             '--params-file', str(params), '--out', str(out), '--no-plots', '--no-animate'])
    assert procs.wait('uam-case', 240) == 0, procs.describe()
    session = load_session(out / 'case2_fontsm_dob' / 'session.mcap')
    assert not session.cut_short and session.ticks == 201
    got = session.result
    ref = simulate_ticks(load_config(str(params)), case='case2', controller='fontsm_dob', duration=0.2, engine='uam')
    for f in ref.ARRAY_FIELDS:
        assert np.max(np.abs(getattr(got, f) - getattr(ref, f))) <= 1e-9, f
    assert np.abs(ref.Xd - ref.meta['plan_world']).max() > 1e-4       # the reference was mapped
    # the recording's vehicle pose is the odometry's: noisy, about 0.5 mm from the truth
    dp = got.meta['vehicle']['position'] - ref.meta['vehicle']['position'][:201]
    assert 2e-4 < np.sqrt(np.mean(dp ** 2)) < 1e-3


#: every stream of a run switched on: the wind's gusts, the sensors' noise and bias, the drives'
#: delay and torque-constant error, the model error (the compiled loop reads each of them)
EVERY_STREAM = {'wind.mean': [3.0, 1.0, 0.0], 'wind.speed_20ft': 6.0, 'sensing.joint_encoder_bits': 14,
                'sensing.joint_encoder_noise': 1e-4, 'sensing.motor_encoder_bits': 14,
                'sensing.velocity_cutoff': 100.0, 'sensing.force_noise': [0.01, 0.01],
                'sensing.force_bias': [0.05, 0.05], 'sensing.accel_noise': [0.01, 0.01],
                'actuation.delay': 1, 'actuation.torque_constant_error': 0.03, 'model_error.inertial': 0.1,
                'model_error.compliance': 0.2, 'disturbance.seed': 7}


def _same_run(a, b):
    """Every signal of two results and their vehicle records, bit for bit."""
    import dataclasses
    for f in dataclasses.fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, np.ndarray):
            assert va.shape == vb.shape and np.array_equal(va, vb), f.name
    assert a.meta['vehicle'].keys() == b.meta['vehicle'].keys()
    for k, v in a.meta['vehicle'].items():
        assert v.shape == b.meta['vehicle'][k].shape and np.array_equal(v, b.meta['vehicle'][k]), k
    assert np.array_equal(a.meta['plan_world'], b.meta['plan_world'])


@pytest.mark.closed_loop
def test_the_compiled_coupled_loop_is_the_python_loop_bit_for_bit():
    """simulate(engine='uam') runs the coupled engine's ticks in one compiled kernel around
    MuJoCo's C functions (uam_sim.uam_loop); simulate_ticks runs them from Python. With every
    random stream on, each registered controller gives the same bits both ways, the vehicle's
    record included (its speed: bench/bench_coupled.py, not a test)."""
    from uam_control import registry
    from uam_sim.simulate import simulate_ticks
    cfg = load_config(overrides=EVERY_STREAM)
    for name in registry.names():
        a = simulate(cfg, case='case2', controller=name, engine='uam', duration=0.3)
        b = simulate_ticks(cfg, case='case2', controller=name, engine='uam', duration=0.3)
        assert np.std(a.meta['vehicle']['wind'], axis=0).min() > 0.0     # the gusts are on
        assert not np.array_equal(a.q_meas, a.q)                          # and the noise
        _same_run(a, b)


@pytest.mark.closed_loop
def test_the_vehicle_record_of_a_long_run_is_the_compiled_loops():
    """The Python loop's vehicle record (a buffer that doubles, from 1024 rows) past two
    doublings: the same rows as the compiled loop's, which writes into one array."""
    from uam_sim.simulate import simulate_ticks
    cfg = load_config(overrides=EVERY_STREAM)
    a = simulate(cfg, case='case2', controller='pd_leso', engine='uam', duration=2.1)
    b = simulate_ticks(cfg, case='case2', controller='pd_leso', engine='uam', duration=2.1)
    assert a.meta['vehicle']['position'].shape == (2101, 3)
    _same_run(a, b)


def test_an_engine_without_its_record_steps_the_same_and_keeps_no_rows():
    """The plant node's coupled engine keeps no vehicle record (``record=False``: a run of
    hours would hold it whole); its steps are those of an engine that keeps one."""
    from uam_sim.plant import make_plant
    from uam_control.trajectory import case_plan
    cfg = load_config()
    q0 = case_plan(cfg, 'case2').q_start
    kept, bare = make_plant(cfg, q0, 'uam'), make_plant(cfg, q0, 'uam', record=False)
    tau = kept.arm.gravity(q0)
    for _ in range(50):
        kept.step(tau)
        bare.step(tau)
    assert np.array_equal(kept.x, bare.x) and np.array_equal(kept.dynamics.thrust(), bare.dynamics.thrust())
    assert kept.dynamics.vehicle_record()['position'].shape == (51, 3)
    assert bare.dynamics._rows.size == 0
    with pytest.raises(RuntimeError, match='keeps no vehicle record'):
        bare.dynamics.vehicle_record()


@pytest.mark.closed_loop
def test_a_diverging_coupled_run_stops_at_the_same_tick_in_both_loops(tmp_path, monkeypatch):
    """A grasp spring 3000x stiffer than the config's makes RK4 at 0.25 ms unstable: both loops
    stop at the same tick with RunDiverged, and their partial records are the same bits."""
    from uam_sim.simulate import RunDiverged, simulate_ticks
    monkeypatch.chdir(tmp_path)         # MuJoCo writes its warnings to MUJOCO_LOG.TXT here
    cfg = load_config(overrides={'target.grasp_stiffness': 1e7})
    got = []
    for run in (simulate, simulate_ticks):
        with pytest.raises(RunDiverged, match='non-finite plant state') as e:
            run(cfg, case='case2', controller='pd_leso', engine='uam', duration=0.3)
        got.append(e.value)
    assert got[0].tick == got[1].tick > 0
    _same_run(got[0].result, got[1].result)


@pytest.mark.parametrize('engine', ['uam', 'mujoco'])
def test_a_state_that_mujoco_resets_is_a_failed_step(engine, tmp_path, monkeypatch):
    """MuJoCo resets its data on a bad velocity (warning BADQVEL, not the bad acceleration the
    steps used to look for): the state it leaves is finite, the model's reference pose. The
    engine's step reports it as a failure instead of carrying on from there."""
    monkeypatch.chdir(tmp_path)         # MuJoCo writes its warnings to MUJOCO_LOG.TXT here
    cfg = load_config()
    plant = make_plant(cfg, case_plan(cfg, 'case2').q_start, engine)
    eng = plant.dynamics
    x = plant.x.copy()
    assert eng.step(x, plant.tau_applied, 0.0)          # a good step
    x[3:6] = 1e30                                         # joint velocities MuJoCo refuses
    ok = eng.step(x, plant.tau_applied, 0.001)
    assert eng.data.userdata[0] == 0.0                    # MuJoCo did reset the data
    assert np.isfinite(eng.data.qpos).all()
    assert ok is False
