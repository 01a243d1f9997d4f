"""Session set-up shared by every test.

* ROS isolation, set in ``os.environ`` before any test (so in-process rclpy
  tests and every subprocess get it): DDS discovery on this machine only
  (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, no static peers) and a
  ROS_DOMAIN_ID of this session's own, 1 + pid % 101 (1..101, never 0, the
  default every other ROS process on the machine uses); ``UAM_TEST_DOMAIN_ID``
  overrides it. ``AMENT_PREFIX_PATH`` ends with ``sys.prefix`` (the venv, where the
  wheels put the message definitions and, after ``pip install .``, our
  package), and ROS logs go to pytest's temporary folder.
* The code under test is the installed copy (see pytest.ini): the repo root is
  taken off sys.path; an installed copy that differs from the tree stops the
  run with a message (``make test`` reinstalls; ``UAM_TEST_ALLOW_STALE=1``
  runs anyway); with nothing installed, the tree itself is used.
* Fixtures: ``ros_env`` (environment dict for subprocesses), ``procs`` (a
  :class:`rosproc.ProcessGroup` that ends every child at teardown),
  ``repo_root``.
"""
from __future__ import annotations

import filecmp
import importlib.util
import os
import sys
from pathlib import Path

import pytest

TEST_DIR = Path(__file__).resolve().parent
REPO = TEST_DIR.parent
PACKAGES = ('uam_control', 'uam_sim')

# The helper modules test/rosproc.py (processes) and sessions.py (recordings rewritten), and
# nothing else, come from test/ (intruder.py is a program the tests start).
if str(TEST_DIR) not in sys.path:
    sys.path.insert(0, str(TEST_DIR))

from rosproc import ProcessGroup  # noqa: E402


def _is_repo_root(entry: str) -> bool:
    try:
        return Path(entry or os.getcwd()).resolve() == REPO
    except OSError:
        return False


# `python -m pytest` from the repo root puts the root (as '' or a path) first
# on sys.path, which would shadow the installed packages with the tree.
sys.path[:] = [p for p in sys.path if not _is_repo_root(p)]


def _locate() -> tuple[str, Path | None]:
    """Which copy of the packages will be imported, and from which folder.

    'installed' (site-packages), 'tree' (an editable install or PYTHONPATH
    pointing at the repo: nothing can be stale) or 'missing'.
    """
    spec = importlib.util.find_spec('uam_control')
    if spec is None or not spec.submodule_search_locations:
        return 'missing', None
    where = Path(list(spec.submodule_search_locations)[0]).resolve()
    return ('tree' if where.parent == REPO else 'installed'), where.parent


def _stale_files(site: Path) -> list[str]:
    """Relative paths that differ between the tree and the installed copy."""
    differ = []

    def compare(src_dir: Path, inst_dir: Path, pattern: str):
        src = {p.relative_to(src_dir) for p in src_dir.rglob(pattern)
               if '__pycache__' not in p.parts}
        inst = {p.relative_to(inst_dir) for p in inst_dir.rglob(pattern)
                if '__pycache__' not in p.parts} if inst_dir.is_dir() else set()
        for rel in sorted(src ^ inst):
            differ.append(f'{src_dir.name}/{rel} ({"not installed" if rel in src else "deleted in tree"})')
        for rel in sorted(src & inst):
            if not filecmp.cmp(src_dir / rel, inst_dir / rel, shallow=False):
                differ.append(f'{src_dir.name}/{rel}')

    for pkg in PACKAGES:
        compare(REPO / pkg, site / pkg, '*.py')
    # site = <prefix>/lib/pythonX.Y/site-packages; the data files are in <prefix>/share.
    share = site.parents[2] / 'share' / 'uam_impedance'
    if share.is_dir():
        compare(REPO / 'config', share / 'config', '*.yaml')
    return differ


CODE_UNDER_TEST, CODE_DIR = _locate()
if CODE_UNDER_TEST == 'missing':
    # Nothing installed (e.g. a developer venv before `make test`): test the tree.
    sys.path.insert(0, str(REPO))
    CODE_UNDER_TEST, CODE_DIR = 'tree-fallback', REPO

# Before numpy: the package sets numpy's CPU dispatch (uam_control/__init__.py), for this
# process and the ones the tests start, as for any user's.
import uam_control  # noqa: E402


def _session_domain_id() -> str:
    override = os.environ.get('UAM_TEST_DOMAIN_ID')
    if override:
        if not override.isdigit() or not 0 <= int(override) <= 232:
            raise pytest.UsageError(f'UAM_TEST_DOMAIN_ID={override!r}: need an integer in 0..232')
        return override
    return str(1 + os.getpid() % 101)


def _add_path(var: str, entry: str, *, first: bool) -> None:
    parts = [p for p in os.environ.get(var, '').split(os.pathsep) if p]
    if entry not in parts:
        os.environ[var] = os.pathsep.join([entry] + parts if first else parts + [entry])


def pytest_addoption(parser):
    if importlib.util.find_spec('pytest_timeout') is None:
        # pytest.ini sets `timeout`; without the plugin (a test extra) the header says so
        # instead of a warning in every run.
        parser.addini('timeout', 'per-test timeout in s (ignored: pytest-timeout is not installed)')


def pytest_configure(config):
    if CODE_UNDER_TEST == 'installed' and not os.environ.get('UAM_TEST_ALLOW_STALE'):
        stale = _stale_files(CODE_DIR)
        if stale:
            listed = '\n  '.join(stale[:20]) + ('\n  ...' if len(stale) > 20 else '')
            raise pytest.UsageError(
                f'the installed uam_impedance in {CODE_DIR} differs from the tree in '
                f'{len(stale)} file(s):\n  {listed}\n'
                "Run `make test` (it reinstalls), or `pip install --no-deps --force-reinstall .`, "
                'or set UAM_TEST_ALLOW_STALE=1 to test the installed copy anyway.')

    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.pop('ROS_STATIC_PEERS', None)
    os.environ.pop('ROS_LOCALHOST_ONLY', None)  # deprecated in Jazzy; would override the range
    os.environ['ROS_DOMAIN_ID'] = _session_domain_id()
    # Appended: under `colcon test` the colcon install prefix must stay first.
    _add_path('AMENT_PREFIX_PATH', sys.prefix, first=False)
    if CODE_UNDER_TEST == 'tree-fallback':
        # Subprocesses (nodes, tools) must see the same copy as this process.
        _add_path('PYTHONPATH', str(REPO), first=True)


def pytest_report_header(config):
    what = {'installed': 'the installed copy', 'tree': 'the source tree (editable or PYTHONPATH)',
            'tree-fallback': 'the source tree (NOT INSTALLED: run `make test` to test the install)'}
    return [f'uam_impedance under test: {what[CODE_UNDER_TEST]} in {CODE_DIR}',
            f'ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID")} '
            f'ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")}'
            + ('' if importlib.util.find_spec('pytest_timeout')
               else '  (pytest-timeout missing: no per-test timeout)')]


@pytest.fixture(scope='session', autouse=True)
def _ros_log_dir(tmp_path_factory):
    """ROS (rcl) logs of this session under pytest's temporary folder, not ~/.ros."""
    if 'ROS_LOG_DIR' not in os.environ:
        os.environ['ROS_LOG_DIR'] = str(tmp_path_factory.mktemp('ros_log'))
    yield


@pytest.fixture(scope='session')
def repo_root() -> Path:
    """The source tree (for tests that read shipped files or build the package)."""
    return REPO


@pytest.fixture
def ros_env() -> dict[str, str]:
    """A fresh copy of the environment for ROS subprocesses of this session.

    The session's isolation variables (above), unbuffered Python output (so the
    logs in tmp_path are complete when read), and this venv's bin/ first on PATH
    (so ``uam-case`` and the node console scripts resolve by name).
    """
    env = dict(os.environ)
    env['PYTHONUNBUFFERED'] = '1'
    env['RCUTILS_LOGGING_BUFFERED_STREAM'] = '0'
    bindir = str(Path(sys.executable).parent)
    env['PATH'] = os.pathsep.join([bindir] + [p for p in env.get('PATH', '').split(os.pathsep)
                                              if p and p != bindir])
    return env


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    setattr(item, f'_uam_report_{report.when}', report)


@pytest.fixture
def procs(request, tmp_path, ros_env):
    """Start processes with ``procs.start(name, argv, env=None, cwd=None)``.

    Every child is ended at teardown (SIGINT, SIGTERM, SIGKILL to its pid and
    process group); a process that outlives it fails the test. When the test
    failed, the tail of each child's output is printed with the report.
    """
    group = ProcessGroup(tmp_path / 'procs', env=ros_env)
    try:
        yield group
    finally:
        try:
            group.close()
        finally:
            call = getattr(request.node, '_uam_report_call', None)
            if group.procs and (call is None or call.failed):
                print(group.describe())
