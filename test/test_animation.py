"""The animation of a run (uam_control.animation, uam-analyze --animate, uam-case's report).

Unit tests (no ROS) on a run built here: the frames are the requested rate of simulated time;
the drawn stick figure is the forward kinematics of q at the frame's tick, written out in
the test from the link lengths (a geometry other than the default one), the arrow the force
times the scale; the cylinder rebuilt from X and F_e is the plant's own p_o; the GIF read
back with Pillow has the frames, size and timing asked for; bad input is refused with a
message.

Then one short uam-case run (case 2, FONTSM-DOB, 0.4 s, composed, lockstep) with its
animation: the file it writes; what a frame draws against the messages in the recording,
read here without the analysis code; the geometry taken from the recording, not the
installed defaults (the same recording with other link lengths in its session record); a
recording without /contact_wrench refused by ``uam-analyze --animate`` with exit 2.
"""
from __future__ import annotations

import os
import sys
import types

import numpy as np
import pytest

from uam_control import animation as an
from uam_control import mcap_io

from sessions import rewrite as _rewrite

LAUNCHER = [sys.executable, '-m', 'uam_control.tools.launcher']
CASE, CTRL, DURATION = 'case2', 'fontsm_dob', 0.4
RUN_TIMEOUT = 180.0


def _fk(lengths, tool, base, q):
    """The stick figure by hand: p_{i+1} = p_i + a_i [cos phi_i, sin phi_i], phi_i = q_1 + ...
    + q_i (angles from body x toward +z, z down), then the tool along link 3."""
    phi = np.cumsum(q)
    pts = [np.asarray(base, float)]
    for a, f in zip(lengths, phi):
        pts.append(pts[-1] + a * np.array([np.cos(f), np.sin(f)]))
    pts.append(pts[-1] + tool * np.array([np.cos(phi[2]), np.sin(phi[2])]))
    return np.array(pts)


def _run(n=501, dt=1e-3, seed=0):
    """A run-like SimResult: smooth joint angles, X their FK, paths and a force that turns."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    q = np.array([0.2, 0.9, 0.8]) + 0.3 * np.sin(np.outer(t, [3.0, 2.0, 5.0]) + rng.random(3))
    return t, q


def _result(cfg, n=501, case='case2'):
    from uam_control.arm import ArmModel
    t, q = _run(n, cfg.simulation.dt)
    arm = ArmModel(cfg.arm)
    X = np.array([arm.fk(qi) for qi in q])
    F = np.stack([2.0 * np.cos(4 * t), 3.0 * np.sin(4 * t) - 1.0], axis=1)
    return types.SimpleNamespace(case=case, controller='fontsm_dob', t=t, q=q, X=X,
                                 Xd=X + 0.01, Xr=X - 0.002, F_e=F)


@pytest.fixture(scope='module')
def odd_cfg():
    """A geometry that is not the default one, so that a default arm would be caught."""
    from uam_control.config import load_config
    return load_config().with_overrides({'arm.link_lengths': [0.2, 0.1, 0.15],
                                         'arm.base_position': [0.0, 0.1],
                                         'arm.tool_length': 0.05})


# ----------------------------------------------------------------------------- unit

@pytest.mark.unit
def test_frames_are_taken_at_the_rate_of_simulated_time_and_capped():
    t = np.arange(5001) * 1e-3          # 5 s at 1 kHz
    ticks, play = an.frame_ticks(t, fps=25, max_frames=1000)
    # every 1/25 s = 40 ticks, from 0 to 5000 inclusive: 126 frames, played at 25 fps
    assert np.array_equal(ticks, np.arange(0, 5001, 40)) and play == 25
    ticks, play = an.frame_ticks(t, fps=25, max_frames=51)
    # capped: 51 frames evenly over 5 s (every 100 ticks), 50 intervals in 5 s: 10 fps
    assert np.array_equal(ticks, np.arange(0, 5001, 100)) and play == pytest.approx(10.0)
    ticks, _ = an.frame_ticks(np.arange(1001) * 1e-3, fps=3)
    # 1 s at 3 fps: t = 0, 1/3, 2/3, 1 -> the nearest ticks 0, 333, 667, 1000
    assert ticks.tolist() == [0, 333, 667, 1000]
    ticks, _ = an.frame_ticks(np.arange(901) * 1e-3, fps=3)
    # 0.9 s: t = 1 is beyond the run, no frame for it
    assert ticks.tolist() == [0, 333, 667]
    with pytest.raises(an.AnimationError, match='fps'):
        an.frame_ticks(t, fps=0)


@pytest.mark.unit
def test_a_frame_draws_the_fk_of_q_and_the_force_scaled(odd_cfg):
    r = _result(odd_cfg)
    scene = an.scene_from_result(r, odd_cfg)
    fig = an.AnimationFigure(scene)
    for i in (0, 137, 500):
        g = fig.draw(i)
        want = _fk([0.2, 0.1, 0.15], 0.05, [0.0, 0.1], r.q[i])
        assert np.allclose(g['links'], want, atol=1e-12)
        # the artists hold it: joints 1-3 and the end of link 3; then the tool segment
        x, z = fig.links.get_data()
        assert np.allclose(np.c_[x, z], want[:4], atol=1e-12)
        gx, gz = fig.gripper.get_data()
        assert np.allclose(np.c_[gx[:2], gz[:2]], want[3:], atol=1e-12)
        # the arrow: from the gripper point, F_e times the scale (m/N)
        assert np.allclose(g['arrow'][0], want[-1], atol=1e-12)
        assert np.allclose(g['arrow'][1] - g['arrow'][0], fig.scale * r.F_e[i], atol=1e-15)
        assert np.allclose(fig.arrow.get_offsets(), [want[-1]], atol=1e-12)
        assert (fig.arrow.U[0], fig.arrow.V[0]) == (r.F_e[i, 0], r.F_e[i, 1])
        assert fig.arrow.scale == pytest.approx(1.0 / fig.scale)
        assert fig.arrow.scale_units == 'xy' and fig.arrow.angles == 'xy'
        assert np.array_equal(fig.x_trail.get_data()[0], r.X[:i + 1, 0])
        assert f't = {r.t[i]:6.3f} s' in fig.label.get_text()
    # the scale is round (1, 2 or 5 times a power of ten, rounded down) and the largest
    # force is drawn at most 0.3 reach long, at least 0.3 / 2.5 reach
    reach = 0.2 + 0.1 + 0.15 + 0.05
    fmax = np.linalg.norm(r.F_e, axis=1).max()
    assert fig.scale * fmax <= 0.3 * reach < 2.5 * fig.scale * fmax
    assert fig.scale / 10 ** np.floor(np.log10(fig.scale)) in (1.0, 2.0, 5.0)
    # the axes: equal, z drawn down, everything of every frame inside
    ax = fig.ax
    assert ax.get_aspect() == 1.0 and ax.yaxis_inverted()
    (x0, x1), (z1, z0) = ax.get_xlim(), ax.get_ylim()
    pts = np.vstack([scene.points.reshape(-1, 2), scene.X + fig.scale * scene.F_e])
    assert x0 < pts[:, 0].min() and pts[:, 0].max() < x1
    assert z0 < pts[:, 1].min() and pts[:, 1].max() < z1


@pytest.mark.unit
def test_the_cylinder_is_the_plants_p_o_and_the_anchor_the_plants():
    """target_positions from the plant's own X and F_e gives back its state p_o."""
    from uam_control.config import load_config
    from uam_control.trajectory import case_plan
    from uam_sim.plant import SL_PO, Plant
    cfg = load_config()
    plant = Plant(cfg, case_plan(cfg, 'case2').q_start)
    hold = plant.arm.gravity(plant.q0)
    X, F, P = [], [], []
    for k in range(600):
        m = plant.measure()
        X.append(m['X']), F.append(m['F_e']), P.append(plant.x[SL_PO].copy())
        plant.step(hold + np.array([0.3 * np.sin(10 * k * 1e-3), -0.2, 0.1]))
    X, F, P = map(np.array, (X, F, P))
    tg = cfg.target
    p_o = an.target_positions(X, F, cfg.simulation.dt, tg.grasp_stiffness, tg.grasp_damping)
    gap = np.abs(X - P).max()          # the cylinder lags the gripper by about a millimetre
    assert gap > 5e-4
    assert np.abs(p_o - P).max() < 0.02 * gap
    # better than the static guess X - F_e / k_g
    assert np.abs(p_o - P).max() < 0.2 * np.abs(X - F / tg.grasp_stiffness - P).max()
    r = types.SimpleNamespace(case='case2', controller='pd_leso', t=np.arange(600) * 1e-3,
                              q=np.zeros((600, 3)), X=X, Xd=X, Xr=X, F_e=F)
    assert np.allclose(an.scene_from_result(r, cfg).anchor, plant.anchor, atol=1e-9)


@pytest.mark.unit
def test_on_the_whole_aircraft_the_scene_is_in_the_world_and_the_vehicle_moves():
    """engine='uam': every point of B is drawn at origin + R p_B (the vehicle's pose at that
    tick), the anchor stays fixed in the world, and the quadrotor's lines follow the vehicle;
    on the hovering arm the scene stays in B."""
    from uam_control.arm import ArmModel
    from uam_control.config import load_config
    from uam_sim.simulate import simulate
    cfg = load_config()
    r = simulate(cfg, case="case2", controller="pd_leso", duration=0.4, engine="uam")
    sc = an.scene_from_result(r, cfg)
    hover = an.scene_from_result(simulate(cfg, case="case2", controller="pd_leso", duration=0.4), cfg)
    assert hover.origin is None and sc.origin is not None and "world frame" in sc.title
    np.testing.assert_allclose(sc.origin[0], [0.0, 0.0], atol=1e-12)       # B = W at t = 0
    assert np.max(np.abs(sc.origin[-1])) > 1e-4                             # the base moved
    arm = ArmModel(cfg.arm)
    for i in (0, len(sc.t) // 2, len(sc.t) - 1):
        R, o = sc.rotation[i], sc.origin[i]
        np.testing.assert_allclose(R @ R.T, np.eye(2), atol=1e-9)          # a pitch, y unseen
        pb = arm.joint_positions(r.q[i])
        np.testing.assert_allclose(sc.points[i], o + pb @ R.T, atol=1e-12)
        np.testing.assert_allclose(sc.X[i], o + R @ r.X[i], atol=1e-12)
        np.testing.assert_allclose(sc.F_e[i], R @ r.F_e[i], atol=1e-12)
    np.testing.assert_array_equal(sc.anchor, hover.anchor)
    af = an.AnimationFigure(sc)
    af.draw(0)
    first = np.array(af.quad[0].get_data()).T.copy()
    af.draw(len(sc.t) - 1)
    last = np.array(af.quad[0].get_data()).T
    R, o = sc.rotation[-1], sc.origin[-1]
    np.testing.assert_allclose(last, o + af._quad_b[0] @ R.T, atol=1e-12)
    assert not np.allclose(first, last)


def test_the_gif_has_the_frames_size_and_timing(tmp_path, odd_cfg):
    from PIL import Image
    scene = an.scene_from_result(_result(odd_cfg), odd_cfg)
    seen = []
    info = an.write_animation(scene, tmp_path / 'run.gif', fps=20,
                              progress=lambda done, total: seen.append((done, total)))
    # 0.5 s at 20 fps: t = 0, 0.05, ..., 0.5, 11 frames
    assert info.frames == 11 and info.path == tmp_path / 'run.gif' and info.fps == 20
    assert seen[-1] == (11, 11) and len(seen) == 11
    with Image.open(info.path) as im:
        assert im.format == 'GIF' and im.n_frames == 11 and im.size == (640, 400)
        assert im.info['duration'] == 50 and im.info['loop'] == 0
        im.seek(0)
        first = np.asarray(im.convert('RGB'))
        im.seek(10)
        last = np.asarray(im.convert('RGB'))
    assert (first != last).any(axis=2).sum() > 500      # the arm moved
    # html: one file (frames embedded)
    info = an.write_animation(scene, tmp_path / 'run', fmt='html', max_frames=3)
    assert info.path.suffix == '.html' and info.frames == 3
    assert info.path.read_text().count('data:image/png;base64') >= 3


@pytest.mark.unit
def test_bad_input_is_refused_with_a_message(tmp_path, odd_cfg):
    r = _result(odd_cfg, n=50)
    r.q[10, 1] = np.nan
    with pytest.raises(an.AnimationError, match='q: contains NaN'):
        an.scene_from_result(r, odd_cfg)
    r = _result(odd_cfg, n=50)
    r.F_e = r.F_e[:, :1]
    with pytest.raises(an.AnimationError, match=r'F_e: expected shape \(50, 2\)'):
        an.scene_from_result(r, odd_cfg)
    scene = an.scene_from_result(_result(odd_cfg, n=50), odd_cfg)
    with pytest.raises(an.AnimationError, match='format'):
        an.write_animation(scene, tmp_path / 'x.avi', fmt='avi')
    if not an.ffmpeg_available():
        with pytest.raises(an.AnimationError, match='ffmpeg'):
            an.write_animation(scene, tmp_path / 'x.mp4')
        assert not (tmp_path / 'x.mp4').exists()


# ----------------------------------------------------------------------------- recorded

@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    """One uam-case run with its animation: (out dir, session.mcap, stderr)."""
    from rosproc import ProcessGroup
    base = tmp_path_factory.mktemp('anim')
    env = dict(os.environ, PYTHONUNBUFFERED='1', RCUTILS_LOGGING_BUFFERED_STREAM='0')
    group = ProcessGroup(base / 'procs', env=env)
    out = base / 'out'
    try:
        # --no-plots turns the animation off unless asked: --animate
        group.start('uam-case', LAUNCHER + ['--case', CASE, '--controller', CTRL, '--duration',
                                            str(DURATION), '--processes', 'composed',
                                            '--no-plots', '--animate', '--quiet',
                                            '--out', str(out)])
        code = group.wait('uam-case', RUN_TIMEOUT)
        stderr = group.stderr('uam-case')
        assert code == 0, group.describe()
    finally:
        group.close()
    return out, out / f'{CASE}_{CTRL}' / 'session.mcap', stderr


def _recorded_by_tick(path, dt):
    """q and F_e per tick, straight from the messages (header stamps), first of each tick."""
    q, f = {}, {}
    for m, msg in mcap_io.decoded_messages(path, ['/joint_states', '/contact_wrench']):
        st = msg.header.stamp
        k = round((st.sec + st.nanosec * 1e-9) / dt)
        if m.topic == '/joint_states':
            q.setdefault(k, np.array(msg.position))
        else:
            f.setdefault(k, np.array([msg.wrench.force.x, msg.wrench.force.z]))
    return q, f


@pytest.mark.ros
@pytest.mark.cli
@pytest.mark.slow
def test_uam_case_writes_the_animation_of_its_run(recorded):
    from PIL import Image
    out, path, stderr = recorded
    gif = out / 'animations' / f'{CASE}_{CTRL}.gif'
    with Image.open(gif) as im:
        # 0.4 s at 25 fps: t = 0, 0.04, ..., 0.4: 11 frames of 40 ms
        assert im.n_frames == 11 and im.info['duration'] == 40
    assert f'animation 1/1 {gif}: 11 frames at 25 fps' in stderr


@pytest.mark.ros
@pytest.mark.cli
@pytest.mark.slow
def test_a_frame_of_the_recording_draws_its_q_and_f_e(recorded):
    from uam_control.tools.analyze import _session_config, load_session
    _, path, _ = recorded
    a = load_session(path)
    cfg = _session_config(path, a.session)
    dt = cfg.simulation.dt
    q, f = _recorded_by_tick(path, dt)
    scene = an.scene_from_result(a.result, cfg)
    ticks, _ = an.frame_ticks(scene.t)
    fig = an.AnimationFigure(scene, ticks)
    arm = cfg.arm
    assert len(ticks) == 11
    for i in ticks:
        k = round(scene.t[i] / dt)
        g = fig.draw(int(i))
        want = _fk(arm.link_lengths, arm.tool_length, arm.base_position, q[k])
        assert np.allclose(g['links'], want, atol=1e-12), k
        assert np.allclose(g['arrow'][1] - g['arrow'][0], fig.scale * f[k], atol=1e-15), k
        assert (fig.arrow.U[0], fig.arrow.V[0]) == tuple(f[k])
    assert np.abs(scene.F_e).max() > 0.1     # there is a force to draw


@pytest.mark.ros
@pytest.mark.cli
@pytest.mark.slow
def test_the_geometry_is_the_recorded_one_not_the_installed(recorded, tmp_path, capsys):
    """The same recording with other link lengths in its session: the frames draw those."""
    from uam_control.tools.analyze import _session_config, load_session, main
    _, path, _ = recorded
    session = mcap_io.read_session(path)
    session['parameters']['arm']['link_lengths'] = [0.15, 0.1, 0.13]
    odd = _rewrite(path, tmp_path / 'odd.mcap', session=session)
    a = load_session(odd)
    scene = an.scene_from_result(a.result, _session_config(odd, a.session))
    seg = np.linalg.norm(np.diff(scene.points[:, :4], axis=1), axis=2)
    assert np.allclose(seg, [0.15, 0.1, 0.13], atol=1e-12)
    assert main([str(odd), '--out', str(tmp_path / 'a'), '--no-plots', '--fps', '10']) == 0
    assert (tmp_path / 'a' / 'animations' / f'{CASE}_{CTRL}.gif').is_file()


@pytest.mark.ros
@pytest.mark.cli
@pytest.mark.slow
def test_a_recording_without_the_contact_force_is_refused(recorded, tmp_path, capsys):
    from uam_control.tools.analyze import main
    _, path, _ = recorded
    bad = _rewrite(path, tmp_path / 'no_force.mcap', drop=('/contact_wrench',))
    assert main([str(bad), '--out', str(tmp_path / 'a'), '--animate']) == 2
    err = capsys.readouterr().err
    assert 'no_force.mcap' in err and '/contact_wrench' in err and 'Traceback' not in err
    assert not (tmp_path / 'a').exists()
    # mp4 without ffmpeg: refused before anything is read
    if not an.ffmpeg_available():
        assert main([str(path), '--out', str(tmp_path / 'b'), '--animation-format', 'mp4']) == 2
        assert 'ffmpeg' in capsys.readouterr().err and not (tmp_path / 'b').exists()
