"""Packaging: the install layouts that `ros2 run`, pip users and colcon users rely on.

There is no ros2 CLI on PyPI, so ``ros2 run uam_impedance <exe>`` is
reproduced here the way ros2run does it (ros2cli ``ros2run/api``):
``ament_index_python.get_package_prefix(pkg)``, every executable file under
``<prefix>/lib/<pkg>`` (``os.access(X_OK)``), the one whose basename is
``<exe>``, run as ``[path] + argv``. It is checked against four real
installs: ``pip install`` of a copy of the tree into a throwaway venv, the
venv this test runs in (``make test`` pip-installs the tree there), and
colcon builds with and without ``--symlink-install``. Also here: the
ROS-free core really imports no rclpy, and the self-checks of
test/rosproc.py (the .pth re-exec keeps the pid; teardown ends what it must).
"""
from __future__ import annotations

import importlib.metadata
import importlib.util
import os
import re
import shutil
import signal
import subprocess
import sys
import sysconfig
import textwrap
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from rosproc import LeftoverProcessError, ProcessGroup, tagged_pids

PKG = 'uam_impedance'
REPO = Path(__file__).resolve().parents[1]

# The contract (not read from setup.py, so that a mistake there shows up here).
NODES = {
    'plant': 'uam_sim.ros.plant_node',
    'planner': 'uam_control.ros.planner_node',
    'observer': 'uam_control.ros.observer_node',
    'controller': 'uam_control.ros.controller_node',
    'composed': 'uam_sim.ros.composed',
    'recorder': 'uam_control.ros.recorder',
}
TOOLS = {
    'uam-case': 'uam_control.tools.launcher',
    'uam-replay': 'uam_control.ros.replay',
    'uam-analyze': 'uam_control.tools.analyze',
}
# A node must strip ROS arguments before argparse sees them.
HELP_ARGV = ['--help', '--ros-args', '-p', 'use_sim_time:=true']
TOP_LEVEL_SKIP = {'.venv', '.git', 'build', 'install', 'log', 'results',
                  '.pytest_cache', '.hypothesis'}


# -- helpers -----------------------------------------------------------------

def copy_tree(dest: Path) -> Path:
    """Copy the source tree (no venv, VCS, build output or caches) to ``dest``.

    Builds run on the copy: pip builds in the tree it is given and colcon
    writes next to it, and a concurrent ``make test`` must not see that.
    """
    def ignore(directory, names):
        skip = {n for n in names if n == '__pycache__' or n.endswith('.egg-info')}
        if Path(directory).resolve() == REPO:
            skip |= TOP_LEVEL_SKIP & set(names)
        return skip
    shutil.copytree(REPO, dest, ignore=ignore, symlinks=True)
    return dest


def ros2run_resolve(package: str, executable: str) -> str | None:
    """``ros2 run``'s lookup (ros2run.api.get_executable_path), with the ament index."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    try:
        prefix = get_package_prefix(package)
    except PackageNotFoundError:
        pytest.fail(f'ament index: package {package!r} not found in '
                    f'AMENT_PREFIX_PATH={os.environ.get("AMENT_PREFIX_PATH")}')
    matches = []
    for dirpath, dirnames, filenames in os.walk(os.path.join(prefix, 'lib', package)):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith('.'))
        for filename in sorted(filenames):
            path = os.path.join(dirpath, filename)
            if os.access(path, os.X_OK) and filename == executable:
                matches.append(path)
    assert len(matches) <= 1, f'ros2run would fail with MultipleExecutables: {matches}'
    return matches[0] if matches else None


def run(argv, env, timeout=60, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([str(a) for a in argv], env=env, cwd=cwd, capture_output=True,
                          text=True, timeout=timeout, stdin=subprocess.DEVNULL)


def check_help(path, env, *, node: bool, cwd):
    argv = [path] + (HELP_ARGV if node else ['--help'])
    r = run(argv, env, cwd=cwd)
    assert r.returncode == 0 and 'usage' in r.stdout.lower(), (
        f'{" ".join(map(str, argv))} -> exit {r.returncode}\n'
        f'stdout:\n{r.stdout}\nstderr:\n{r.stderr}')


def imported_from(module: str, env, cwd, python=sys.executable) -> Path:
    r = run([python, '-c', f'import {module}; print({module}.__file__)'], env, cwd=cwd)
    assert r.returncode == 0, r.stderr
    return Path(r.stdout.strip().splitlines()[-1])


def check_install(prefix: Path, env: dict, monkeypatch, cwd: Path, *, tools_dir: Path):
    """Resolve and run every executable of an install at ``prefix``."""
    monkeypatch.setenv('AMENT_PREFIX_PATH', env['AMENT_PREFIX_PATH'])
    from ament_index_python.packages import get_package_prefix, get_package_share_directory

    assert Path(get_package_prefix(PKG)).resolve() == prefix.resolve()
    share = Path(get_package_share_directory(PKG))
    root = ET.parse(share / 'package.xml').getroot()
    assert root.findtext('name') == PKG
    shipped = sorted(p.name for p in (REPO / 'config').glob('*.yaml'))
    assert shipped, 'config/*.yaml: nothing to ship?'
    assert sorted(p.name for p in (share / 'config').glob('*.yaml')) == shipped
    urdf = sorted(p.name for p in (REPO / 'urdf').glob('*') if p.is_file())
    if urdf:
        assert sorted(p.name for p in (share / 'urdf').iterdir()) == urdf

    for exe in NODES:
        path = ros2run_resolve(PKG, exe)
        assert path is not None, f'ros2 run {PKG} {exe}: no executable in {prefix}/lib/{PKG}'
        check_help(path, env, node=True, cwd=cwd)
    for tool in TOOLS:
        path = tools_dir / tool
        assert os.access(path, os.X_OK), f'{path} missing or not executable'
        check_help(path, env, node=False, cwd=cwd)


def purelib(prefix: Path) -> Path:
    """site-packages of ``pip install --prefix`` (the posix_prefix scheme)."""
    return Path(sysconfig.get_path('purelib', 'posix_prefix',
                                   vars={'base': str(prefix), 'platbase': str(prefix)}))


def strip_repo(pythonpath: str) -> list[str]:
    return [p for p in pythonpath.split(os.pathsep) if p and Path(p).resolve() != REPO]


# -- package metadata ----------------------------------------------------------

@pytest.mark.unit
def test_package_xml_is_valid_format3():
    root = ET.parse(REPO / 'package.xml').getroot()
    assert root.tag == 'package' and root.get('format') == '3'
    assert root.findtext('name') == PKG
    assert root.findtext('export/build_type') == 'ament_python'
    emails = [m.get('email', '') for m in root.findall('maintainer')]
    # colcon-ros silently builds the package as plain Python if this is invalid.
    assert emails and all(re.fullmatch(r'[^@\s]+@[^@\s]+\.[A-Za-z]{2,}', e) for e in emails)
    version = root.findtext('version')
    setup_py = (REPO / 'setup.py').read_text()
    assert f"version='{version}'" in setup_py, 'package.xml and setup.py versions differ'
    if importlib.util.find_spec('catkin_pkg') is not None:  # what colcon-ros uses
        from catkin_pkg.package import parse_package
        parse_package(str(REPO / 'package.xml')).validate()


@pytest.mark.unit
def test_launchers_in_tree_are_executable():
    """The lib/uam_impedance launchers keep their mode through git, pip and colcon."""
    for node in NODES:
        path = REPO / 'resource' / 'ros2run' / node
        assert path.read_text().startswith('#!/bin/sh\n'), path
        assert os.access(path, os.X_OK), f'{path}: chmod +x it (and commit the mode)'
    if shutil.which('git') and (REPO / '.git').exists():
        r = subprocess.run(['git', 'ls-files', '-s', 'resource/ros2run'], cwd=REPO,
                           capture_output=True, text=True)
        for line in r.stdout.splitlines():  # untracked files list nothing
            mode, *_, name = line.split()
            assert mode == '100755', f'{name} is committed without the executable bit ({mode})'


# -- ROS-free core ---------------------------------------------------------------

CORE_MODULES = sorted(
    f'{pkg}.{p.stem}' for pkg in ('uam_control', 'uam_sim')
    for p in (REPO / pkg).glob('*.py') if p.stem != '__init__')


@pytest.mark.unit
@pytest.mark.parametrize('module', CORE_MODULES or ['uam_control'])
def test_core_module_does_not_import_rclpy(module, ros_env, tmp_path):
    code = textwrap.dedent(f"""
        import importlib, sys
        importlib.import_module({module!r})
        bad = sorted(m for m in sys.modules if m == 'rclpy' or m.startswith('rclpy.'))
        assert not bad, bad
    """)
    r = run([sys.executable, '-c', code], ros_env, cwd=tmp_path)
    assert r.returncode == 0, f'importing {module} imports rclpy or fails:\n{r.stderr}'


# -- pip -------------------------------------------------------------------------

@pytest.fixture(scope='module')
def pip_prefix(tmp_path_factory):
    """``pip install --no-deps`` of a copy of the tree into a throwaway venv P; returns P.

    P is what a user gets from ``python -m venv P && P/bin/pip install .``,
    except that P sees this venv's packages (rclpy, numpy ...) through a .pth
    line instead of installing them again. Not ``pip install --prefix``: that
    uninstalls the copy in the running venv first (checked here, pip 23.2).
    Built with the venv's own setuptools when it can build a wheel (no build
    isolation, no index: seconds, offline).
    """
    base = tmp_path_factory.mktemp('pip')
    src = copy_tree(base / 'src')
    prefix = base / 'venv'
    subprocess.run([sys.executable, '-m', 'venv', '--without-pip', str(prefix)], check=True)
    parent_site = sysconfig.get_paths()['purelib']
    (purelib(prefix) / '_uam_test_parent_venv.pth').write_text(parent_site + '\n')
    cmd = [str(prefix / 'bin' / 'python'), '-m', 'pip', 'install', '--no-deps', '--no-compile',
           '--disable-pip-version-check', str(src)]
    if importlib.util.find_spec('wheel') is not None:  # the Makefile installs it
        cmd[4:4] = ['--no-build-isolation', '--no-index']
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(strip_repo(os.environ.get('PYTHONPATH', ''))))
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=base, env=env)
    assert r.returncode == 0, f'{" ".join(cmd)}\n{r.stdout}\n{r.stderr}'
    return prefix


def pip_env(prefix: Path, ros_env: dict) -> dict:
    env = dict(ros_env)
    env['AMENT_PREFIX_PATH'] = os.pathsep.join([str(prefix), sys.prefix])
    env['PYTHONPATH'] = os.pathsep.join(strip_repo(env.get('PYTHONPATH', '')))
    return env


@pytest.mark.cli
def test_pip_install_layout(pip_prefix):
    lib = pip_prefix / 'lib' / PKG
    assert sorted(p.name for p in lib.iterdir()) == sorted(NODES), 'only the node launchers'
    for node in NODES:
        assert os.access(lib / node, os.X_OK), f'pip lost the executable bit of {lib / node}'
        script = pip_prefix / 'bin' / f'uam-{node}'
        first = script.read_text().splitlines()[0]
        # pip writes the console script with the venv's interpreter in its shebang.
        assert first.startswith(f'#!{pip_prefix}/bin/python'), first
    for tool in TOOLS:
        assert (pip_prefix / 'bin' / tool).is_file()
    assert (pip_prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PKG).is_file()
    site = purelib(pip_prefix)
    for module in list(NODES.values()) + list(TOOLS.values()):
        assert (site / (module.replace('.', '/') + '.py')).is_file(), module


@pytest.mark.cli
@pytest.mark.slow
def test_pip_install_ros2run_and_help(pip_prefix, ros_env, monkeypatch, tmp_path):
    env = pip_env(pip_prefix, ros_env)
    python = pip_prefix / 'bin' / 'python'
    assert imported_from('uam_control', env, tmp_path, python).is_relative_to(pip_prefix)
    check_install(pip_prefix, env, monkeypatch, tmp_path, tools_dir=pip_prefix / 'bin')


@pytest.mark.cli
@pytest.mark.slow
def test_this_venv_install_ros2run_and_help(ros_env, monkeypatch, tmp_path):
    """What ``make test`` installed: a plain ``pip install .`` into this venv."""
    try:
        dist = importlib.metadata.distribution(PKG)
    except importlib.metadata.PackageNotFoundError:
        pytest.skip(f'{PKG} is not installed in {sys.prefix} (run `make test`)')
    if not (Path(sys.prefix) / "lib" / PKG).is_dir():
        pytest.skip(f'{PKG} is installed without data files (editable?): {dist._path}')
    prefix = Path(sys.prefix)
    env = dict(ros_env)
    env['PYTHONPATH'] = os.pathsep.join(strip_repo(env.get('PYTHONPATH', '')))
    assert imported_from('uam_control', env, tmp_path).is_relative_to(prefix)
    check_install(prefix, env, monkeypatch, tmp_path, tools_dir=prefix / 'bin')


# -- colcon ----------------------------------------------------------------------

COLCON = Path(sys.executable).parent / 'colcon'


@pytest.fixture(scope='module', params=['symlink-install', 'plain'])
def colcon_install(request, tmp_path_factory):
    """``colcon build`` of a copy of the tree; returns (install prefix, env, mode)."""
    if importlib.util.find_spec('colcon_core') is None or not COLCON.exists():
        pytest.skip('colcon is not installed in this venv (pip install ".[test]" brings it)')
    if importlib.util.find_spec('colcon_ros') is None:
        pytest.skip('colcon-ros is not installed: colcon would not see an ament_python package')
    mode = request.param
    base = tmp_path_factory.mktemp(f'colcon-{mode}')
    copy_tree(base / 'ws' / 'src' / PKG)
    env = dict(os.environ)
    env['COLCON_HOME'] = str(base / 'colcon_home')  # no user defaults.yaml
    env['PYTHONPATH'] = os.pathsep.join(strip_repo(env.get('PYTHONPATH', '')))
    cmd = [str(COLCON), '--log-base', str(base / 'log'), 'build',
           '--base-paths', str(base / 'ws' / 'src'),
           '--build-base', str(base / 'build'), '--install-base', str(base / 'install'),
           '--executor', 'sequential', '--event-handlers', 'console_direct-', 'status-']
    if mode == 'symlink-install':
        cmd.append('--symlink-install')
    r = subprocess.run(cmd, env=env, cwd=base, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, f'{" ".join(cmd)}\n{r.stdout}\n{r.stderr}'
    install = base / 'install'
    prefix = install / PKG
    # colcon-ros writes this hook for ament_python only; a package that colcon took
    # for plain Python (invalid package.xml, e.g. a bad e-mail) would lack it.
    assert (prefix / 'share' / PKG / 'hook' / 'ament_prefix_path.dsv').exists(), (
        f'colcon did not build {PKG} as ament_python:\n{r.stdout}\n{r.stderr}')
    # The environment a colcon user gets from `source install/setup.bash`.
    setup_bash = install / 'setup.bash'
    assert setup_bash.exists(), 'colcon-bash did not write install/setup.bash'
    r = subprocess.run(['bash', '-c', f'source "{setup_bash}" && env -0'], env=env,
                       capture_output=True, timeout=60)
    assert r.returncode == 0, r.stderr
    sourced = dict(item.split('=', 1) for item in r.stdout.decode().split('\0') if '=' in item)
    return prefix, sourced, mode


@pytest.mark.cli
@pytest.mark.slow
def test_colcon_install_ros2run_and_help(colcon_install, monkeypatch, tmp_path):
    prefix, env, mode = colcon_install
    assert str(prefix) in env['AMENT_PREFIX_PATH'].split(os.pathsep)
    lib = prefix / 'lib' / PKG
    for node in NODES:
        launcher, script = lib / node, lib / f'uam-{node}'
        assert launcher.read_text().startswith('#!/bin/sh'), launcher
        assert script.read_text().startswith('#!') and 'python' in script.read_text().splitlines()[0]
        if mode == 'symlink-install':
            assert launcher.is_symlink(), 'colcon --symlink-install links data files'
    where = imported_from('uam_control', env, tmp_path)
    assert not where.is_relative_to(REPO)
    check_install(prefix, env, monkeypatch, tmp_path, tools_dir=lib)


# -- the launcher shim and rosproc ---------------------------------------------------

def _fake_install(root: Path, script_dir: Path) -> Path:
    """A launcher in root/lib/uam_impedance and a fake uam-plant that prints its pid."""
    lib = root / 'lib' / PKG
    lib.mkdir(parents=True)
    shutil.copy2(REPO / 'resource' / 'ros2run' / 'plant', lib / 'plant')
    script_dir.mkdir(parents=True, exist_ok=True)
    fake = script_dir / 'uam-plant'
    fake.write_text(f'#!{sys.executable}\nimport os, sys\n'
                    'print(os.getpid(), os.getpgrp(), *sys.argv[1:], flush=True)\n')
    fake.chmod(0o755)
    return lib / 'plant'


@pytest.mark.cli
@pytest.mark.parametrize('layout', ['pip', 'colcon'])
def test_launcher_execs_console_script_in_place(layout, tmp_path, procs):
    """The shim hands over with exec: same pid, same group, arguments intact."""
    root = tmp_path / 'prefix'
    scripts = root / 'bin' if layout == 'pip' else root / 'lib' / PKG
    launcher = _fake_install(root, scripts)
    p = procs.start('shim', [launcher, '--help', 'a b'])
    assert procs.wait(p, timeout=30) == 0, procs.describe()
    pid, pgid, *args = procs.stdout(p).strip().split(maxsplit=2)
    assert int(pid) == p.pid and int(pgid) == p.pid
    assert args == ['--help a b']


@pytest.mark.cli
def test_launcher_reports_missing_console_script(tmp_path, ros_env):
    lib = tmp_path / 'lib' / PKG
    lib.mkdir(parents=True)
    shutil.copy2(REPO / 'resource' / 'ros2run' / 'plant', lib / 'plant')
    r = run([lib / 'plant'], ros_env)
    assert r.returncode == 127 and 'uam-plant' in r.stderr


@pytest.mark.cli
def test_reexec_keeps_pid(procs, ros_env):
    """The wheels' .pth hook re-executes Python with os.execve: the pid stays."""
    env = {k: v for k, v in ros_env.items()
           if k not in ('_ROS_WHEELS_BOOTSTRAP_COMPLETE', 'LD_LIBRARY_PATH')}
    code = ('import os, sys; print(os.getpid(), os.getpgrp(), '
            'os.environ.get("_ROS_WHEELS_BOOTSTRAP_COMPLETE"), flush=True)')
    p = procs.start('py', [sys.executable, '-c', code], env=env)
    assert procs.wait(p, timeout=30) == 0, procs.describe()
    pid, pgid, flag = procs.stdout(p).split()
    assert (int(pid), int(pgid)) == (p.pid, p.pid)
    if importlib.util.find_spec('ros_wheels_bootstrapper') is not None:
        assert flag == '1', 'the re-exec did not happen: test would not show anything'


@pytest.mark.cli
def test_process_group_escalates_and_finds_leftovers(tmp_path, ros_env):
    ignore_int = ('import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); '
                  'print("ready", flush=True); time.sleep(60)')
    # A child that starts a grandchild in a session of its own, then exits at once:
    # neither its pid nor its group reaches the grandchild, only the tag does.
    escape = ('import subprocess, sys; subprocess.Popen([sys.executable, "-c", '
              '"import time; time.sleep(60)"], start_new_session=True); print("ready", flush=True)')
    group = ProcessGroup(tmp_path, env=ros_env, sigint_grace=1.0, sigterm_grace=2.0)
    with pytest.raises(LeftoverProcessError, match='outlived'):
        with group:
            group.start('stubborn', [sys.executable, '-c', ignore_int])
            group.start('escaper', [sys.executable, '-c', escape])
            group.wait_for_output('stubborn', 'ready', timeout=30, stream='stdout')
            group.wait_for_output('escaper', 'ready', timeout=30, stream='stdout')
            assert group.wait('escaper', timeout=30) == 0
            deadline = time.monotonic() + 10
            while len(tagged_pids(group.tag)) < 2 and time.monotonic() < deadline:
                time.sleep(0.05)
    assert group.ended_by['stubborn'] == signal.SIGTERM
    assert group.procs['stubborn'].returncode == -signal.SIGTERM
    assert tagged_pids(group.tag) == []


@pytest.mark.cli
def test_children_die_with_their_test_process(tmp_path, ros_env):
    """pdeathsig: a test run that is killed outright leaves no child behind."""
    code = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from rosproc import ProcessGroup
        group = ProcessGroup({str(tmp_path)!r})
        p = group.start('sleeper', [sys.executable, '-c', 'import time; time.sleep(60)'])
        print(p.pid, flush=True)
        time.sleep(60)
    """)
    runner = subprocess.Popen([sys.executable, '-c', code], env=ros_env, text=True,
                              stdout=subprocess.PIPE, stdin=subprocess.DEVNULL)
    try:
        child = int(runner.stdout.readline())
        assert _alive(child)
    finally:
        runner.kill()
        runner.wait()
        runner.stdout.close()
    deadline = time.monotonic() + 10
    while _alive(child) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not _alive(child), f'child {child} survived the SIGKILL of its parent'


def _alive(pid: int) -> bool:
    try:
        with open(f'/proc/{pid}/stat', 'rb') as f:
            stat = f.read()
    except OSError:
        return False
    return stat[stat.rindex(b')') + 2:][:1] not in (b'Z', b'X')


@pytest.mark.cli
def test_process_group_sigint_ends_python_cleanly(tmp_path, ros_env):
    group = ProcessGroup(tmp_path, env=ros_env)
    with group:
        # "ready" inside the try: a SIGINT right after it must still be caught.
        group.start('sleeper', [sys.executable, '-c',
                                'import time\ntry:\n    print("ready", flush=True)\n'
                                '    time.sleep(60)\nexcept KeyboardInterrupt:\n'
                                '    print("bye", flush=True)\n'])
        group.wait_for_output('sleeper', 'ready', timeout=30, stream='stdout')
    assert group.ended_by['sleeper'] == signal.SIGINT
    assert group.procs['sleeper'].returncode == 0
    assert 'bye' in group.stdout('sleeper')


# -- layering: the robot side never builds on the simulated world ---------------------

def _imports(path):
    """Every module name imported anywhere in a file (top level or inside functions)."""
    import ast
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module


@pytest.mark.unit
def test_uam_control_imports_nothing_from_uam_sim():
    # uam_control is what would run on the robot (config, arm model, kinematics, planning,
    # fractional operators, observers, controllers, metrics, its nodes and tools); uam_sim
    # (plant, disturbances, safety, simulate, the plant node) builds on it, never the reverse.
    files = sorted((REPO / 'uam_control').rglob('*.py'))
    assert len(files) > 20
    bad = {str(f.relative_to(REPO)): m for f in files for m in _imports(f)
           if m == 'uam_sim' or m.startswith('uam_sim.')}
    assert not bad, f'uam_control must not import uam_sim: {bad}'


@pytest.mark.unit
def test_uam_control_core_loads_no_uam_sim_module(ros_env, tmp_path):
    # the same at run time, through every import chain of the core modules
    mods = [m for m in CORE_MODULES if m.startswith('uam_control.')]
    code = textwrap.dedent(f"""
        import importlib, sys
        for m in {mods!r}:
            importlib.import_module(m)
        bad = sorted(m for m in sys.modules if m == 'uam_sim' or m.startswith('uam_sim.'))
        assert not bad, bad
    """)
    r = run([sys.executable, '-c', code], ros_env, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
