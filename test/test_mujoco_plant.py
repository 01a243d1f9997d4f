"""The MuJoCo plant (uam_sim.mujoco_engine) against the built-in one (uam_sim.plant).

Stated tolerances (docs/decisions.md §25 gives the measured figures, about 100x below):

* the same torque sequence over 2 s, disturbances on: q, theta 1e-11 rad, qdot, thetadot
  1e-9 rad/s, F_e 1e-9 N at every tick;
* closed-loop case 2 (5 s), each controller: case metrics within 1e-6 of each other
  (relative), q within 1e-8 rad;
* a lockstep run of the node stack on the MuJoCo plant (uam-case --engine mujoco): the
  in-process MuJoCo loop's numbers (1e-9), and the built-in plant's within the closed-loop
  tolerance.

Each agreement test can fail: a 0.1 % change of one parameter on one side breaks the
first one by orders of magnitude (checked below), and the MJCF is checked against the
config and the URDF on a config whose every number differs from the shipped one.
"""
from __future__ import annotations

import json
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

mujoco = pytest.importorskip('mujoco')

TOL_ANGLE, TOL_RATE, TOL_FORCE = 1e-11, 1e-9, 1e-9
TOL_METRIC_REL, TOL_LOOP_Q = 1e-6, 1e-8


def _torques(plant, n, dt):
    """A torque sequence that moves every joint: the holding torque plus sines of 0.9-2.1 Hz
    (up to 1.5 N m), through the saturation at times."""
    t = np.arange(n) * dt
    hold = plant.arm.gravity(plant.q0)
    return hold[None, :] + np.stack([1.5 * np.sin(2 * np.pi * 1.3 * t),
                                     1.0 * np.sin(2 * np.pi * 0.9 * t + 1.0),
                                     0.6 * np.sin(2 * np.pi * 2.1 * t + 2.0)], axis=1)


def _run_open_loop(cfg_a, cfg_b, seconds, callback='compiled'):
    from uam_control.trajectory import case_plan
    from uam_sim.plant import Plant
    q0 = case_plan(cfg_a, 'case2').q_start
    a, b = Plant(cfg_a, q0), Plant(cfg_b, q0, engine='mujoco', callback=callback)
    assert a.engine == 'builtin' and b.engine == 'mujoco'
    assert b.dynamics.callback == callback     # the compiled callback is available here
    n = int(round(seconds / cfg_a.simulation.dt)) + 1
    tau = _torques(a, n, cfg_a.simulation.dt)
    keys = ('q', 'qd', 'theta', 'thetad', 'F_e', 'q_true', 'F_e_true', 'Xdd', 'disturbance')
    ra = {k: [] for k in keys}
    rb = {k: [] for k in keys}
    for k in range(n):
        ma, mb = a.measure(), b.measure()
        for key in keys:
            ra[key].append(ma[key])
            rb[key].append(mb[key])
        if k < n - 1:
            a.step(tau[k])
            b.step(tau[k])
    return ({k: np.array(v) for k, v in ra.items()}, {k: np.array(v) for k, v in rb.items()})


@pytest.mark.unit
@pytest.mark.parametrize('callback', ['compiled', 'python'])
def test_the_same_torques_give_the_same_motion_over_2_s(callback):
    """Both callers of the passive forces (the compiled callback of uam_sim.mujoco_callback,
    and the Python one)."""
    from uam_control.config import load_config
    cfg = load_config()
    assert np.any(cfg.disturbance.force_amplitude) and np.any(cfg.disturbance.base_accel_amplitude)
    a, b = _run_open_loop(cfg, cfg, 2.0, callback)
    # the motion is not trivial: every joint and motor moves, the contact force changes,
    # the saturation acts, the disturbance is on
    assert np.all(np.ptp(a['q'], axis=0) > 0.05), np.ptp(a['q'], axis=0)
    assert np.all(np.ptp(a['theta'], axis=0) > 0.05)
    assert np.all(np.ptp(a['F_e'], axis=0) > 0.5), np.ptp(a['F_e'], axis=0)
    assert np.all(np.abs(a['disturbance']).max(axis=0) > 0.1)
    err = {k: float(np.max(np.abs(a[k] - b[k]))) for k in a}
    assert err['q'] <= TOL_ANGLE and err['theta'] <= TOL_ANGLE, err
    assert err['qd'] <= TOL_RATE and err['thetad'] <= TOL_RATE, err
    assert err['F_e'] <= TOL_FORCE, err
    assert err['disturbance'] <= 1e-12, err
    # the gripper acceleration (the paper-form observer's input): 1e-9 of its range
    assert err['Xdd'] <= 1e-9 * np.ptp(a['Xdd']), err
    # and on a config whose every number differs (the MJCF follows the config)
    a, b = _run_open_loop(_changed_config(), _changed_config(), 0.5, callback)
    assert np.max(np.abs(a['q'] - b['q'])) <= TOL_ANGLE and np.max(np.abs(a['F_e'] - b['F_e'])) <= TOL_FORCE


@pytest.mark.unit
def test_the_compiled_and_the_python_callback_are_the_same_kernel():
    """Both callers hand uam_sim.mujoco_callback.passive_forces the same inputs (MuJoCo's
    time, userdata and Jacobians): the runs are equal bit for bit, with model error, noise
    and delay on."""
    from uam_control.config import config_dir, load_config
    from uam_sim.plant import Plant
    cfg = load_config(config_dir() / 'realistic.yaml')
    q0 = [0.1, 0.9, 0.7]
    a = Plant(cfg, q0, engine='mujoco', callback='compiled')
    b = Plant(cfg, q0, engine='mujoco', callback='python')
    assert (a.dynamics.callback, b.dynamics.callback) == ('compiled', 'python')
    tau = _torques(a, 301, cfg.simulation.dt)
    for k in range(301):
        ma, mb = a.measure(), b.measure()
        for key in ('q_true', 'qd_true', 'theta_true', 'F_e_true', 'Xdd_true', 'X', 'disturbance', 'q', 'F_e'):
            assert np.array_equal(ma[key], mb[key]), (k, key)
        a.step(tau[k])
        b.step(tau[k])


@pytest.mark.unit
@pytest.mark.parametrize('nuserdata', [0, 'engine'])
def test_the_callbacks_leave_other_models_alone(nuserdata):
    """Installed while another model steps (MuJoCo's callbacks are process-wide), neither
    callback adds a force: a model with no userdata, or with as much as the engine's but
    not its tag."""
    from uam_control.config import load_config
    from uam_sim.mujoco_callback import UD_SIZE, compiled_callback, python_callback
    from uam_sim.plant import Plant
    n = UD_SIZE if nuserdata == 'engine' else 0
    Plant(load_config(), [0.0, 0.9, 0.9], engine='mujoco')     # an engine exists in the process
    xml = (f'<mujoco><size nuserdata="{n}"/><worldbody><body><joint type="hinge" axis="0 1 0"/>'
           '<inertial pos="0.1 0 0" mass="1" diaginertia="1 1 1"/><site pos="0.2 0 0"/></body>'
           '<body><joint type="slide" axis="1 0 0"/><inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/>'
           '</body></worldbody></mujoco>')
    m = mujoco.MjModel.from_xml_string(xml)
    z = np.zeros((3, m.nv))
    for cb in (compiled_callback(), python_callback(z, z.copy(), np.zeros((4, 1)), np.zeros((4, 1)),
                                                    np.zeros((4, 1)), np.zeros(12))):
        assert cb is not None
        d = mujoco.MjData(m)
        d.qvel[:] = [1.0, -0.5]
        mujoco.set_mjcb_passive(cb)
        try:
            mujoco.mj_forward(m, d)
        finally:
            mujoco.set_mjcb_passive(None)
        assert np.array_equal(d.qfrc_passive, np.zeros(m.nv))


@pytest.mark.unit
def test_the_builtin_plant_imports_nothing_of_mujoco():
    """The built-in plant (the default: every in-process run and study, the plant node)
    does not pay for importing MuJoCo (0.3 s); make_plant(..., 'mujoco') imports it."""
    import subprocess
    prog = ('import sys; from uam_control.config import load_config; from uam_sim.plant import make_plant; '
            'import uam_sim.simulate; make_plant(load_config(), [0.0, 0.9, 0.9]); '
            'assert "mujoco" not in sys.modules, "imported"; '
            'make_plant(load_config(), [0.0, 0.9, 0.9], "mujoco"); assert "mujoco" in sys.modules')
    subprocess.run([sys.executable, '-c', prog], check=True, timeout=300)


@pytest.mark.unit
def test_the_comparison_sees_a_small_model_difference():
    """The tolerance above is tight: 0.1 % more target mass in MuJoCo's MJCF alone breaks it."""
    import dataclasses

    from uam_control.config import load_config
    cfg = load_config()
    heavier = dataclasses.replace(cfg, target=dataclasses.replace(cfg.target, mass=cfg.target.mass * 1.001))
    a, b = _run_open_loop(cfg, heavier, 0.5)
    assert np.max(np.abs(a['q'] - b['q'])) > 1e3 * TOL_ANGLE
    assert np.max(np.abs(a['F_e'] - b['F_e'])) > 1e3 * TOL_FORCE


@pytest.mark.unit
def test_realism_applies_identically_on_both_plants():
    """Model error, sensors (quantisation, noise, differentiator, bias) and actuators (gain,
    delay): the same code on both plants, so the measurements agree as the truth does."""
    from uam_control.config import config_dir, load_config
    cfg = load_config(config_dir() / 'realistic.yaml')
    assert cfg.actuation.delay > 0 and cfg.model_error.inertial > 0 and cfg.sensing.joint_encoder_bits > 0
    a, b = _run_open_loop(cfg, cfg, 0.5)
    assert np.max(np.abs(a['q_true'] - b['q_true'])) <= TOL_ANGLE
    assert np.max(np.abs(a['F_e_true'] - b['F_e_true'])) <= TOL_FORCE
    # measured values: the same noise draws and quantisation (a reading on the other side of
    # a quantisation step from a 1e-13 difference is possible, not seen: exact equality here)
    assert np.max(np.abs(a['q'] - b['q'])) <= TOL_ANGLE
    assert np.max(np.abs(a['F_e'] - b['F_e'])) <= TOL_FORCE
    assert np.ptp(a['F_e'][:, 0] - a['F_e_true'][:, 0]) > 0   # the noise is on


def _urdf_facts(text):
    root = ET.fromstring(text)
    links = {ln.get('name'): ln for ln in root.findall('link')}
    joints = {j.get('name'): j for j in root.findall('joint')}
    out = {}
    for i in (1, 2, 3):
        ln, j = links[f'link_{i}'], joints[f'joint_{i}']
        inert = ln.find('inertial')
        out[i] = {
            'origin': [float(v) for v in j.find('origin').get('xyz').split()],
            'axis': [float(v) for v in j.find('axis').get('xyz').split()],
            'limits': (float(j.find('limit').get('lower')), float(j.find('limit').get('upper'))),
            'damping': float(j.find('dynamics').get('damping')),
            'mass': float(inert.find('mass').get('value')),
            'com': [float(v) for v in inert.find('origin').get('xyz').split()],
            'iyy': float(inert.find('inertia').get('iyy')),
        }
    g = joints['gripper_joint']
    out['tool'] = [float(v) for v in g.find('origin').get('xyz').split()]
    out['gripper_mass'] = float(links['gripper'].find('inertial').find('mass').get('value'))
    return out


def _changed_config():
    """A config whose every number of the arm and transmission differs from the shipped one."""
    from uam_control.config import load_config
    return load_config(overrides={
        'arm.link_lengths': [0.13, 0.11, 0.10], 'arm.link_masses': [0.21, 0.16, 0.09],
        'arm.link_com': [0.45, 0.55, 0.5], 'arm.link_inertias': [3.0e-4, 1.6e-4, 1.1e-4],
        'arm.base_position': [0.09, 0.06], 'arm.tool_length': 0.08, 'arm.gripper_mass': 0.12,
        'arm.joint_lower': [-0.5, -0.2, -0.25], 'arm.joint_upper': [1.7, 2.3, 2.2],
        'arm.joint_damping': [0.004, 0.006, 0.007], 'arm.gravity': [0.1, 9.7],
        'transmission.motor_inertia': [2.1e-3, 1.4e-3, 1.1e-3],
        'transmission.motor_damping': [0.021, 0.019, 0.018],
        'transmission.cable_stiffness': [4100.0, 2900.0, 2100.0],
        'transmission.cable_damping': [1.1, 0.7, 0.6],
        'target.mass': 0.11, 'target.stiffness': 24.0, 'target.damping': 2.1})


@pytest.mark.unit
@pytest.mark.parametrize('which', ['shipped', 'changed'])
def test_mjcf_urdf_and_config_agree(which):
    from uam_control.arm import ArmModel
    from uam_control.config import load_config
    from uam_control.ros.urdf import make_urdf
    from uam_sim.mjcf import make_mjcf
    cfg = load_config() if which == 'shipped' else _changed_config()
    arm, tr, tg = cfg.arm, cfg.transmission, cfg.target
    u = _urdf_facts(make_urdf(cfg))
    m = mujoco.MjModel.from_xml_string(make_mjcf(cfg))
    a = arm.link_lengths
    origins = [[arm.base_position[0], 0.0, arm.base_position[1]], [a[0], 0, 0], [a[1], 0, 0]]
    for i in (1, 2, 3):
        b = m.body(f'link_{i}')
        j = m.joint(f'joint_{i}')
        # the URDF and the config
        assert u[i]['origin'] == pytest.approx(origins[i - 1], abs=1e-15)
        assert u[i]['mass'] == arm.link_masses[i - 1] and u[i]['iyy'] == arm.link_inertias[i - 1]
        assert u[i]['com'] == pytest.approx([arm.link_com[i - 1] * a[i - 1], 0, 0], abs=1e-15)
        assert u[i]['limits'] == (arm.joint_lower[i - 1], arm.joint_upper[i - 1])
        assert u[i]['damping'] == arm.joint_damping[i - 1]
        # the MJCF (as MuJoCo compiled it) and the URDF
        assert list(b.pos) == pytest.approx(u[i]['origin'], abs=1e-15)
        assert float(b.mass[0]) == u[i]['mass']
        assert list(b.ipos) == pytest.approx(u[i]['com'], abs=1e-15)
        assert float(b.inertia[1]) == pytest.approx(u[i]['iyy'], rel=1e-15)   # about the joint axis
        assert np.allclose(b.iquat, [1, 0, 0, 0])            # principal axes = the link frame
        assert list(j.axis) == u[i]['axis'] == [0.0, -1.0, 0.0]
        assert tuple(j.range) == u[i]['limits'] and not j.limited[0]   # written, not enforced
        assert float(j.damping[0]) == u[i]['damping']
        # the rotors and cables of the transmission
        r, mot = m.body(f'rotor_{i}'), m.joint(f'motor_{i}')
        assert float(r.inertia[1]) == tr.motor_inertia[i - 1] and list(mot.axis) == [0.0, -1.0, 0.0]
        assert float(mot.damping[0]) == tr.motor_damping[i - 1] and r.parentid[0] == 0
        c = m.tendon(f'cable_{i}').id
        assert float(m.tendon_stiffness[c]) == tr.cable_stiffness[i - 1]
        assert float(m.tendon_damping[c]) == tr.cable_damping[i - 1]
        assert list(m.tendon_lengthspring[c]) == [0.0, 0.0]
        adr, num = m.tendon_adr[c], m.tendon_num[c]
        assert num == 2 and list(m.wrap_objid[adr:adr + 2]) == [mot.id, j.id]
        assert list(m.wrap_prm[adr:adr + 2]) == [1.0, -1.0]      # theta_i - q_i
    g = m.body('gripper')
    assert list(g.pos) == pytest.approx(u['tool'], abs=1e-15)
    assert u['tool'] == pytest.approx([a[2] + arm.tool_length, 0, 0], abs=1e-15)
    assert float(g.mass[0]) == u['gripper_mass'] == arm.gripper_mass
    assert list(m.opt.gravity) == [arm.gravity[0], 0.0, arm.gravity[1]]
    assert m.opt.timestep == cfg.simulation.dt / cfg.simulation.substeps
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    t = m.body('target')
    assert float(t.mass[0]) == tg.mass and float(m.body_gravcomp[t.id]) == 1.0
    for name in ('target_x', 'target_z'):
        assert float(m.joint(name).stiffness[0]) == tg.stiffness
        assert float(m.joint(name).damping[0]) == tg.damping
    # MuJoCo's kinematics put the gripper where the model's do
    d = mujoco.MjData(m)
    q = np.array([0.3, 0.8, -0.4])
    d.qpos[:3] = q
    mujoco.mj_kinematics(m, d)
    X = d.site('gripper').xpos
    assert [X[0], X[2]] == pytest.approx(ArmModel(arm).fk(q), abs=1e-15)


@pytest.mark.closed_loop
def test_the_python_loop_equals_the_compiled_loop_on_the_builtin_plant():
    """simulate_ticks (the loop the MuJoCo plant runs in) against simulate(): bit for bit."""
    from uam_control.config import load_config
    from uam_sim.simulate import simulate, simulate_ticks
    cfg = load_config()
    a = simulate(cfg, case='case2', controller='fontsm_dob', duration=0.5)
    b = simulate_ticks(cfg, case='case2', controller='fontsm_dob', duration=0.5)
    for f in a.ARRAY_FIELDS:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f


@pytest.mark.closed_loop
@pytest.mark.slow
@pytest.mark.parametrize('controller', ['fontsm_dob', 'fontsm', 'pd_leso'])
def test_closed_loop_case2_on_both_plants(controller):
    from uam_control.config import load_config
    from uam_control.metrics import case_metrics
    from uam_sim.simulate import simulate, simulate_ticks
    cfg = load_config()
    a = simulate(cfg, case='case2', controller=controller)
    b = simulate_ticks(cfg, case='case2', controller=controller, engine='mujoco')
    assert b.meta['engine'] == 'mujoco' and len(b.t) == len(a.t) == 5001
    assert np.max(np.abs(a.q - b.q)) <= TOL_LOOP_Q
    ma, mb = case_metrics(a), case_metrics(b)
    assert set(ma) == set(mb)
    for k in ma:
        assert abs(ma[k] - mb[k]) <= TOL_METRIC_REL * abs(ma[k]) + 1e-15, (k, ma[k], mb[k])


@pytest.mark.unit
def test_plant_node_rejects_an_unknown_engine():
    from uam_control.config import load_config
    from uam_sim.plant import make_plant
    with pytest.raises(ValueError, match='engine'):
        make_plant(load_config(), [0.0, 0.9, 0.9], 'bullet')


LAUNCHER = [sys.executable, '-m', 'uam_control.tools.launcher']


@pytest.mark.cli
@pytest.mark.ros
@pytest.mark.slow
def test_uam_case_on_the_mujoco_plant_agrees_with_the_builtin_plant(procs, tmp_path):
    from uam_control.config import load_config
    from uam_control.ros.interface import read_end_record
    from uam_control.tools.analyze import load_session
    from uam_sim.simulate import simulate, simulate_ticks

    out = tmp_path / 'out'
    procs.start('uam-case', LAUNCHER + ['--case', 'case2', '--controller', 'fontsm_dob', '--engine', 'mujoco',
                                        '--duration', '0.3', '--out', str(out), '--no-plots'])
    assert procs.wait('uam-case', 180) == 0, procs.describe()
    run = out / 'case2_fontsm_dob'
    assert json.loads((run / 'metrics.json').read_text())['engine'] == 'mujoco'
    plant_end = read_end_record(run / 'logs' / 'plant.end.json')
    assert plant_end['nodes'][0]['run']['engine'] == 'mujoco'
    assert "engine:=mujoco" in (run / 'commands.txt').read_text()
    session = load_session(run / 'session.mcap')
    assert not session.cut_short and session.ticks == 301 and session.run['engine'] == 'mujoco'
    got = session.result
    cfg = load_config()
    mj = simulate_ticks(cfg, case='case2', controller='fontsm_dob', duration=0.3, engine='mujoco')
    ref = simulate(cfg, case='case2', controller='fontsm_dob', duration=0.3)
    for f in ref.ARRAY_FIELDS:
        assert np.max(np.abs(getattr(got, f) - getattr(mj, f))) <= 1e-9, f
    for f, tol in (('q', TOL_LOOP_Q), ('theta', TOL_LOOP_Q), ('X', TOL_LOOP_Q), ('F_e', 1e-6), ('tau', 1e-6)):
        assert np.max(np.abs(getattr(got, f) - getattr(ref, f))) <= tol, f


@pytest.mark.cli
@pytest.mark.ros
@pytest.mark.slow
def test_uam_case_on_the_mujoco_plant_in_real_time(procs, tmp_path):
    """Real time at 1 kHz, one process (the plant's 0.16 ms a tick fits the period): the run
    completes, recorded, on the MuJoCo plant. No timing is asserted (a shared machine)."""
    from uam_control.tools.analyze import load_session
    out = tmp_path / 'out'
    procs.start('uam-case', LAUNCHER + ['--case', 'case2', '--controller', 'pd_leso', '--engine', 'mujoco',
                                        '--mode', 'realtime', '--processes', 'composed',
                                        '--duration', '0.3', '--out', str(out), '--no-plots'])
    assert procs.wait('uam-case', 180) == 0, procs.describe()
    session = load_session(out / 'case2_pd_leso' / 'session.mcap')
    assert not session.cut_short and session.ticks == 301
    assert session.run['engine'] == 'mujoco' and session.run['mode'] == 'realtime'
    assert session.metrics['rmse_x'] < 1e-3 and session.metrics['rmse_z'] < 1e-3
