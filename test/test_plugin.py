"""A controller plugin from outside the project: examples/uam_admittance, installed into a fresh
venv beside the project's (nothing of the project is edited), run through every way the stack
runs a controller; and bad declarations, each refused with one line naming the plugin.

The fresh venv (``python -m venv --without-pip``) sees the project venv's packages through a
``.pth`` file; the plugin is pip-installed into it offline (``--no-index --no-deps
--no-build-isolation``: setuptools comes from the project venv). Everything then runs with that
venv's interpreter: simulate(), the launcher (which starts its nodes with the same
interpreter), the controller node's console script, uam-study and uam-analyze. Short runs
(0.2-0.5 s of simulated time; one of 5 s for the tracking bound), two shared cores.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

REPO = Path(__file__).resolve().parent.parent
EXAMPLE = REPO / 'examples' / 'uam_admittance'
BIN = Path(sys.executable).parent
RUN_TIMEOUT = 180.0

pytestmark = [pytest.mark.slow, pytest.mark.cli]


def _make_venv(root: Path, *dists: Path) -> Path:
    """A fresh venv at ``root`` that sees this interpreter's site-packages, with ``dists``
    pip-installed offline; its python."""
    subprocess.run([sys.executable, '-m', 'venv', '--without-pip', str(root)], check=True)
    vpy = root / 'bin' / 'python'
    site = subprocess.run([str(vpy), '-c', 'import sysconfig; print(sysconfig.get_paths()["purelib"])'],
                          check=True, capture_output=True, text=True).stdout.strip()
    Path(site, 'uam_project_venv.pth').write_text(sysconfig.get_paths()['purelib'] + '\n')
    for d in dists:
        # pip itself from the project venv (through the .pth), installing into this venv
        r = subprocess.run([str(vpy), '-m', 'pip', 'install', '--quiet', '--disable-pip-version-check',
                            '--no-deps', '--no-build-isolation', '--no-index', str(d)],
                           capture_output=True, text=True, cwd=root)
        assert r.returncode == 0, r.stdout + r.stderr
    return vpy


def _example_copy(base: Path) -> Path:
    """A copy of the example: pip builds in the source folder (build/, *.egg-info), and the
    tree stays untouched."""
    import shutil
    dst = base / 'uam_admittance_src'
    shutil.copytree(EXAMPLE, dst, ignore=shutil.ignore_patterns('build', '*.egg-info', '__pycache__'))
    return dst


def _run(vpy, argv, env, timeout=RUN_TIMEOUT, cwd=None):
    # (never from the repository: ``python -c`` puts the working directory first on sys.path,
    # and the tree's uam_control would shadow the installed one)
    return subprocess.run([str(vpy), *map(str, argv)], env=env, capture_output=True, text=True,
                          timeout=timeout, cwd=cwd or tempfile.gettempdir())


@pytest.fixture(scope='module')
def plugin_py(tmp_path_factory):
    """The python of a fresh venv holding examples/uam_admittance (non-editable, offline)."""
    base = tmp_path_factory.mktemp('plugin')
    root = base / 'venv'
    vpy = _make_venv(root, _example_copy(base))
    site = Path(_run(vpy, ['-c', 'import uam_admittance, os; print(os.path.dirname(uam_admittance.__file__))'],
                     dict(os.environ)).stdout.strip())
    assert site.is_relative_to(root), site           # the venv's own copy, not the tree's
    return vpy


def _script(vpy, code, env, timeout=RUN_TIMEOUT):
    r = _run(vpy, ['-c', textwrap.dedent(code)], env, timeout)
    assert r.returncode == 0, r.stdout + r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


# ----------------------------------------------------------------------------- the plugin works

def test_plugin_is_registered_and_tracks_case2(plugin_py, ros_env):
    """simulate() of case 2 (5 s) with the plugin: registered with its declared defaults, finite,
    and tracking within a bound derived from the disturbance and the joint PD stiffness."""
    got = _script(plugin_py, '''
        import json, numpy as np
        from uam_control import registry
        from uam_control.config import load_config
        from uam_control.metrics import case_metrics
        from uam_sim.simulate import simulate
        cfg = load_config()
        spec = registry.get("admittance")
        res = simulate(cfg, case="case2", controller="admittance")
        m = case_metrics(res)
        print(json.dumps({"names": registry.names(), "refused": registry.refused(),
                          "label": spec.label, "kp": list(cfg.controller.admittance.kp),
                          "defaults": spec.defaults(), "finite": bool(np.isfinite(res.tau).all()
                          and np.isfinite(res.X).all()), "n": len(res.t),
                          "rmse": [m["rmse_x"], m["rmse_z"]], "rmse_path": [m["rmse_path_x"], m["rmse_path_z"]],
                          "start": list(cfg.case2.start), "goal": list(cfg.case2.goal)}))
    ''', ros_env)
    assert got['names'][:3] == ['fontsm_dob', 'fontsm', 'pd_leso'] and 'admittance' in got['names']
    assert got['refused'] == {} and got['label'] == 'Admittance'
    assert got['kp'] == got['defaults']['kp']
    assert got['finite'] and got['n'] == 5001
    # Bound: tracking "sensibly" = an RMS error of X_r - X below 1 % of the distance the
    # gripper travels in case 2 (start -> goal); fixed before the run, not fitted to it.
    bound = 0.01 * float(np.hypot(*np.subtract(got['goal'], got['start'])))
    assert max(got['rmse']) < bound, (got['rmse'], bound)


def test_a_second_process_loads_the_plugins_closed_loop_from_its_own_cache(plugin_py, ros_env):
    """The plugin's closed-loop variant goes into a numba cache index of the plugin's own (not
    an index that processes without the plugin load): after one process ran the plugin, a
    second loads the variant from disk (numba's cache hits, no miss), and a process of the
    project's own venv, which cannot import the plugin, still loads a built-in's closed loop
    from its index."""
    code = '''
        import json
        from uam_sim import simulate as sm
        sm.simulate(case="case2", controller="admittance", duration=0.05)
        d = sm.closed_loop_of("admittance")
        print(json.dumps({"hits": sum(d._cache_hits.values()), "misses": sum(d._cache_misses.values()),
                          "index": str(d._cache._cache_file._index_path)}))
    '''
    _script(plugin_py, code, ros_env)               # compiles it, or loads it already cached
    got = _script(plugin_py, code, ros_env)
    assert got['hits'] >= 1 and got['misses'] == 0, got
    assert 'closed_loop__plugin_admittance__' in Path(got['index']).name, got
    builtin = subprocess.run([sys.executable, '-c', textwrap.dedent('''
        import json
        from uam_sim.simulate import closed_loop_of, simulate
        simulate(case="case2", controller="pd_leso", duration=0.05)
        d = closed_loop_of("pd_leso")
        print(json.dumps({"hits": sum(d._cache_hits.values()), "misses": sum(d._cache_misses.values())}))
    ''')], env=ros_env, capture_output=True, text=True, timeout=RUN_TIMEOUT,
        cwd=tempfile.gettempdir())
    assert builtin.returncode == 0, builtin.stderr
    got = json.loads(builtin.stdout.strip().splitlines()[-1])
    assert got['hits'] >= 1 and got['misses'] == 0, builtin.stdout


def test_the_plugin_on_the_whole_aircraft_compiled_gives_the_python_loops_bits(plugin_py, ros_env):
    """simulate(engine='uam') with the plugin runs the coupled engine's compiled loop (a variant
    of uam_sim.uam_loop calling the plugin's step through its pointer): the same bits as the
    Python loop (simulate_ticks), and a second process loads that variant from its cache."""
    code = '''
        import dataclasses, json, numpy as np
        from uam_sim import simulate as sm
        a = sm.simulate(case="case2", controller="admittance", duration=0.2, engine="uam")
        b = sm.simulate_ticks(case="case2", controller="admittance", duration=0.2, engine="uam")
        arrays = [f.name for f in dataclasses.fields(a) if isinstance(getattr(a, f.name), np.ndarray)]
        differ = [f for f in arrays if not np.array_equal(getattr(a, f), getattr(b, f))]
        differ += [k for k in a.meta["vehicle"] if not np.array_equal(a.meta["vehicle"][k], b.meta["vehicle"][k])]
        d = sm.closed_loop_of("admittance", engine="uam")
        print(json.dumps({"n": len(a.t), "fields": len(arrays), "differ": differ,
                          "moved": float(np.ptp(a.meta["vehicle"]["position"][:, 2])),
                          "hits": sum(d._cache_hits.values()), "misses": sum(d._cache_misses.values()),
                          "index": str(d._cache._cache_file._index_path)}))
    '''
    _script(plugin_py, code, ros_env)               # compiles it, or loads it already cached
    got = _script(plugin_py, code, ros_env)
    assert got['n'] == 201 and got['fields'] >= 15 and got['differ'] == [], got
    assert got['moved'] > 0.0                       # the vehicle is free: the arm moves it
    assert got['hits'] >= 1 and got['misses'] == 0, got
    assert 'uam_loop__plugin_admittance__' in Path(got['index']).name, got


def test_uam_case_lockstep_equals_simulate_and_realtime_runs(plugin_py, ros_env, tmp_path, procs):
    """uam-case --controller admittance: separate processes in lockstep give simulate()'s
    numbers exactly; composed in lockstep too; a short real-time run completes."""
    env = dict(ros_env)
    launcher = [str(plugin_py), '-m', 'uam_control.tools.launcher']
    dur = 0.2
    runs = {'separate': ['--processes', 'separate'], 'composed': ['--processes', 'composed'],
            'realtime': ['--processes', 'composed', '--mode', 'realtime']}
    for name, extra in runs.items():
        out = tmp_path / name
        procs.start(name, launcher + ['--case', 'case2', '--controller', 'admittance', '--duration', str(dur),
                                      '--out', str(out), *extra], env=env)
        assert procs.wait(name, RUN_TIMEOUT) == 0, procs.describe([name])
        # (the table names it by name, not label: metrics.CONTROLLER_LABELS is hard-coded)
        assert '| Admittance |' in procs.stdout(name)
    got = _script(plugin_py, f'''
        import json, numpy as np
        from uam_control.config import load_config
        from uam_control.tools.analyze import load_session
        from uam_sim.simulate import simulate
        ref = simulate(load_config(), case="case2", controller="admittance", duration={dur})
        worst = {{}}
        for name in ("separate", "composed"):
            s = load_session("{tmp_path}/" + name + "/case2_admittance/session.mcap")
            assert not s.cut_short and s.ticks == len(ref.t), (name, s.ticks)
            worst[name] = max(float(np.max(np.abs(getattr(s.result, f) - getattr(ref, f))))
                              for f in ref.ARRAY_FIELDS)
        rt = load_session("{tmp_path}/realtime/case2_admittance/session.mcap")
        worst["realtime_finite"] = bool(np.isfinite(rt.result.tau).all())
        print(json.dumps(worst))
    ''', env)
    # exactly: the same compiled step on the same float64 values (as test_launcher's <= 1e-9)
    assert got['separate'] <= 1e-9 and got['composed'] <= 1e-9, got
    assert got['realtime_finite']
    rows = json.loads((tmp_path / 'separate' / 'metrics.json').read_text())
    assert [(r['case'], r['controller']) for r in rows] == [('case2', 'admittance')]


def test_controller_node_console_script_takes_the_plugin(plugin_py, ros_env, tmp_path, procs):
    """The node's console script (uam-controller), run by the plugin venv's interpreter with
    ``-p controller.algorithm:=admittance``, in a lockstep run of separate node processes: the
    run equals simulate()."""
    from uam_control.config import config_dir
    files = [config_dir() / 'uam.yaml', config_dir() / 'profile_tuned.yaml']
    dur = 0.2
    npz = tmp_path / 'run.npz'

    def argv(entry, **params):
        a = [str(plugin_py), *entry, '--ros-args']
        for f in files:
            a += ['--params-file', str(f)]
        for k, v in {'use_sim_time': 'true', 'case': 'case2', 'mode': 'lockstep', **params}.items():
            a += ['-p', f'{k}:={v}']
        return a
    # no observer: the plugin declares it needs none, and a run of it has none (uam-case asks
    # the registry). One started beside it is in no tick of the run: the plant does not wait
    # for it, and it can miss a 0.2 s run whole (seen: 2 of 7 runs, exit 3, no tick 0 in 5 s)
    procs.start('planner', argv(['-m', 'uam_control.ros.planner_node']))
    procs.start('controller', argv([str(BIN / 'uam-controller')], **{'controller.algorithm': 'admittance'}))
    procs.start('plant', argv(['-m', 'uam_sim.ros.plant_node'], duration=dur, log_npz=npz))
    deadline = time.monotonic() + RUN_TIMEOUT
    # the loop's three (the planner serves the latched /plan and ends on the plant's 'done'; in
    # about 1 of 40 separate-process runs here it once stayed up. One cause was found since: the
    # DDS library's spin while it deletes the participant after 'run complete', now cut off by
    # the teardown limit (docs/decisions.md §39). This test is about the controller node)
    codes = {n: procs.wait(n, max(0.1, deadline - time.monotonic()))
             for n in ('plant', 'controller')}
    assert codes == dict.fromkeys(codes, 0), procs.describe()
    assert 'run complete' in procs.stderr('controller')
    got = _script(plugin_py, f'''
        import json, numpy as np
        from uam_control.config import load_config
        from uam_control.ros.common import load_run_log
        from uam_sim.simulate import simulate
        got, extras, meta = load_run_log("{npz}")
        ref = simulate(load_config(), case="case2", controller="admittance", duration={dur})
        print(json.dumps({{"controller": meta["controller"], "worst": max(
            float(np.max(np.abs(getattr(got, f) - getattr(ref, f)))) for f in ref.ARRAY_FIELDS)}}))
    ''', ros_env)
    assert got == {'controller': 'admittance', 'worst': 0.0}


def test_uam_study_with_the_plugin_and_its_tuning(plugin_py, ros_env, tmp_path):
    """uam-study on a tiny spec with the plugin, then with a tune section of budget 2."""
    from uam_sim.study import report as study_report
    base = {'name': 'tiny', 'cases': ['case2'], 'controllers': ['admittance', 'pd_leso'],
            'seeds': [0], 'duration': 0.2, 'scenarios': [{'name': 'nominal'}]}
    spec = tmp_path / 'tiny.yaml'
    spec.write_text(yaml.safe_dump(base))
    r = _run(plugin_py, [BIN / 'uam-study', spec, '--out', tmp_path / 'plain', '--scheduler', 'serial'],
             ros_env, 300)
    assert r.returncode == 0, r.stdout + r.stderr
    rows = {(row['controller'], row['status']) for row in study_report.read_csv(tmp_path / 'plain' / 'runs.csv')}
    assert rows == {('admittance', 'ok'), ('pd_leso', 'ok')}, rows
    # with the fair tuning (budget 2, one training seed)
    spec.write_text(yaml.safe_dump({**base, 'controllers': ['admittance'], 'tune': {
        'budget': 2, 'seeds': [1000], 'max_effort': 1.0e9, 'max_saturation': 1.0}}))
    out = tmp_path / 'tuned'
    r = _run(plugin_py, [BIN / 'uam-study', spec, '--out', out, '--scheduler', 'serial'], ros_env, 300)
    assert r.returncode == 0, r.stdout + r.stderr
    prof = yaml.safe_load((out / 'profile_tuned.yaml').read_text())
    tuned = prof['/**']['ros__parameters']['controller']['admittance']
    # the tuned gains are the plugin's declared tuning keys, every joint the same value
    for key in ('kp', 'kd', 'ik_gain'):
        v = tuned[key]
        vals = v if isinstance(v, list) else [v]
        assert len(set(vals)) == 1 and vals[0] > 0, (key, v)


def test_uam_analyze_of_a_plugin_recording(plugin_py, ros_env, tmp_path, procs):
    out = tmp_path / 'case'
    procs.start('uam-case', [str(plugin_py), '-m', 'uam_control.tools.launcher', '--case', 'case2',
                             '--controller', 'admittance', '--duration', '0.2', '--processes', 'composed',
                             '--out', str(out)])
    assert procs.wait('uam-case', RUN_TIMEOUT) == 0, procs.describe()
    mcap = out / 'case2_admittance' / 'session.mcap'
    an = tmp_path / 'analysis'
    r = _run(plugin_py, [BIN / 'uam-analyze', mcap, '--out', an], ros_env)
    assert r.returncode == 0, r.stdout + r.stderr
    assert list(an.rglob('*.png')), sorted(p.name for p in an.rglob('*'))


# ----------------------------------------------------------------------------- bad declarations

BAD_PKG = '''
from collections import namedtuple
from dataclasses import dataclass, field
import numba, numpy as np
from uam_control.controllers import ImpedanceController
from uam_control.params import Range, param
from uam_control.registry import ControllerSpec
from uam_admittance import AdmittanceParams, Admittance

@dataclass(frozen=True)
class NoRange:
    gain: float = param("1/s", "a gain without a range", default=1.0)

NORANGE = ControllerSpec(name="norange", label="No range", params=NoRange, factory=Admittance)
CLASH = ControllerSpec(name="pd_leso", label="Clash", params=AdmittanceParams, factory=Admittance)

BadP = namedtuple("BadP", "g")
BadS = namedtuple("BadS", "frame")

@numba.njit(cache=False)
def two_torques(P, S, inp, out):
    out.tau[0] = P.g
    out.tau[1] = P.g          # tau[2] never written
    out.info[:23] = 0.0
    S.frame.flags[0] += 1.0
    return 0

@numba.njit(cache=False)
def nan_torque(P, S, inp, out):
    out.tau[:] = np.nan
    out.info[:23] = 0.0
    return 0

@numba.njit(cache=False)
def wrong_return(P, S, inp, out):
    out.tau[:] = 0.0
    return (1.0, 2.0)

def _factory(step):
    class C(ImpedanceController):
        kernel = step
        def __init__(self, cfg):
            super().__init__(cfg)
            self.P, self.S = BadP(g=1.0), BadS(frame=self.frame_state)
            self.bind()
    return C

@dataclass(frozen=True)
class Gain:
    g: float = param("N m", "a torque", check=Range(0, 10), default=1.0)

SHORTTAU = ControllerSpec(name="shorttau", label="Short tau", params=Gain, factory=_factory(two_torques))
NANTAU = ControllerSpec(name="nantau", label="NaN tau", params=Gain, factory=_factory(nan_torque))
WRONGRET = ControllerSpec(name="wrongret", label="Wrong return", params=Gain, factory=_factory(wrong_return))
# factories named, not imported: a good one, one whose module does not exist, one not a name
NAMED = ControllerSpec(name="named", label="Named", params=AdmittanceParams,
                       factory="uam_admittance.controller:Admittance")
NOWHERE = ControllerSpec(name="nowhere", label="Nowhere", params=Gain, factory="uam_badplugins.nomodule:C")
BADNAME = ControllerSpec(name="badname", label="Bad name", params=Gain, factory="not a module name")
'''


@pytest.fixture(scope='module')
def bad_py(tmp_path_factory):
    """A fresh venv holding the admittance example and a dist of bad declarations."""
    base = tmp_path_factory.mktemp('bad')
    pkg = base / 'src'
    (pkg / 'uam_badplugins').mkdir(parents=True)
    (pkg / 'uam_badplugins' / '__init__.py').write_text(BAD_PKG)
    eps = {'norange': 'NORANGE', 'clash': 'CLASH', 'shorttau': 'SHORTTAU', 'nantau': 'NANTAU',
           'wrongret': 'WRONGRET', 'named': 'NAMED', 'nowhere': 'NOWHERE', 'badname': 'BADNAME'}
    (pkg / 'pyproject.toml').write_text(
        '[build-system]\nrequires = ["setuptools>=61"]\nbuild-backend = "setuptools.build_meta"\n'
        '[project]\nname = "uam-badplugins"\nversion = "0"\n'
        '[project.entry-points."uam_impedance.controllers"]\n'
        + ''.join(f'{k} = "uam_badplugins:{v}"\n' for k, v in eps.items())
        + 'broken = "uam_badplugins.missing:CONTROLLER"\n'
        '[tool.setuptools]\npackages = ["uam_badplugins"]\n')
    return _make_venv(base / 'venv', _example_copy(base), pkg)


def test_bad_declarations_are_refused_in_one_line_and_the_rest_works(bad_py, ros_env):
    got = _script(bad_py, '''
        import json, warnings
        warnings.simplefilter("ignore")
        from uam_control import registry
        from uam_control.config import load_config
        from uam_control.controllers import make_controller
        from uam_sim.simulate import simulate
        refused = registry.refused()
        cfg = load_config()
        first_step = {}
        for name in ("shorttau", "nantau", "wrongret", "nowhere"):
            try:
                make_controller(cfg, name)
                first_step[name] = None
            except ValueError as exc:
                first_step[name] = str(exc)
        ok = {c: bool(len(simulate(cfg, case="case2", controller=c, duration=0.05).t) == 51)
              for c in ("pd_leso", "fontsm_dob", "admittance", "named")}
        print(json.dumps({"refused": registry.refused(), "at_load": refused, "first_step": first_step,
                          "names": registry.names(), "ok": ok}))
    ''', ros_env)
    at_load = got['at_load']
    assert set(at_load) == {'norange', 'clash', 'broken', 'badname'}, at_load
    assert "factory 'not a module name' must be 'module:attr'" in at_load['badname']
    assert "parameter 'gain' has no range" in at_load['norange']
    assert "name 'pd_leso' clashes with the built-in pd_leso" in at_load['clash']
    assert 'cannot be loaded: ModuleNotFoundError' in at_load['broken']
    fs = got['first_step']
    assert 'tau (3,) non-finite or unwritten' in fs['shorttau'] and 'nan' in fs['shorttau']
    assert 'tau (3,) non-finite or unwritten' in fs['nantau']
    assert 'does not compile as step(P, S, inp, out) -> int' in fs['wrongret']
    assert "ModuleNotFoundError: No module named 'uam_badplugins.nomodule'" in fs['nowhere']
    for name, line in {**at_load, **fs}.items():
        assert '\n' not in line and line.startswith(f"controller plugin '{name}' ("), line
        assert line == got['refused'][name]
    from uam_control import registry
    builtins = [n for n in registry.names() if registry.is_builtin(n)]
    assert builtins[:3] == ['fontsm_dob', 'fontsm', 'pd_leso']
    assert got['names'] == builtins + ['admittance', 'named']     # the built-ins, then the good plugins
    assert got['ok'] == {'pd_leso': True, 'fontsm_dob': True, 'admittance': True, 'named': True}


@pytest.mark.ros
def test_the_cli_names_a_refused_plugin(bad_py, ros_env, tmp_path):
    """uam-case with a plugin refused at load or at its first step: exit non-zero, one line
    naming the plugin and the problem; a built-in still runs from the same venv."""
    launcher = ['-m', 'uam_control.tools.launcher', '--case', 'case2', '--duration', '0.1']
    r = _run(bad_py, launcher + ['--controller', 'norange', '--out', tmp_path / 'a'], ros_env)
    assert r.returncode != 0
    assert "controller plugin 'norange' (uam_badplugins:NORANGE) refused: parameter 'gain' has no range" \
        in r.stderr, r.stderr
    r = _run(bad_py, launcher + ['--controller', 'nantau', '--processes', 'composed', '--out', tmp_path / 'b'],
             ros_env)
    assert r.returncode != 0
    assert "controller plugin 'nantau' (uam_badplugins:NANTAU) refused: its step left tau" in r.stderr + r.stdout, \
        r.stdout + r.stderr
    r = _run(bad_py, launcher + ['--controller', 'pd_leso', '--processes', 'composed', '--out', tmp_path / 'c'],
             ros_env)
    assert r.returncode == 0, r.stdout + r.stderr
