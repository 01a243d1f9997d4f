"""Bad configuration: every entry point refuses to start with one clean message.

``uam-case``, a node started alone and ``python -m uam_sim.report`` get a bad params file
(a fractional order outside (0, 1), beta 0, a negative gain, a wrong array length, an
unreachable goal, a malformed YAML file, a missing file) or a bad choice on the command
line; each exits non-zero with a message on stderr that names the parameter (or the
file or the value), the value and what is allowed, and no Python traceback. Nothing is
started by uam-case: the configuration, the planner's IK included, is checked first.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

LAUNCHER = [sys.executable, '-m', 'uam_control.tools.launcher']
REPORT = [sys.executable, '-m', 'uam_sim.report']
CONTROLLER_NODE = [sys.executable, '-m', 'uam_control.ros.controller_node']
PLANNER_NODE = [sys.executable, '-m', 'uam_control.ros.planner_node']

#: name -> (params file body under ros__parameters, what the message must contain)
BAD_FILES = {
    'fractional_order': ('controller: {fontsm_dob: {r: [1.5, 0.5]}}',
                         ('controller.fontsm_dob.r', '1.5', 'open interval (0, 1)')),
    'beta_zero': ('controller: {fontsm_dob: {beta: [0.0, 0.5]}}',
                  ('controller.fontsm_dob.beta', '0.0', 'open interval (0, 1)')),
    'negative_gain': ('controller: {fontsm: {k: [-1, 30]}}',
                      ('controller.fontsm.k', '-1', '> 0')),
    'array_length': ('arm: {link_lengths: [0.12, 0.12]}',
                     ('arm.link_lengths', '[0.12, 0.12]', 'must have 3 elements, got 2')),
    'negative_seed': ('disturbance: {seed: -3}',
                      ('disturbance.seed', '-3', 'an integer >= 0')),
    'unreachable_goal': ('case2: {goal: [1.5, 0.0]}',
                         ('case2.goal', '[1.5, 0.0]', "beyond the arm's reach",
                          'reachable distances: 0.0000 to 0.4600 m')),
}


def _params_file(tmp_path: Path, name: str) -> Path:
    path = tmp_path / f'{name}.yaml'
    if name == 'malformed':
        path.write_text('/**:\n  ros__parameters:\n    controller: {fontsm: [k: 1\n')
    else:
        path.write_text('/**:\n  ros__parameters:\n    ' + BAD_FILES[name][0] + '\n')
    return path


def _run(argv, env, timeout=90.0) -> subprocess.CompletedProcess:
    return subprocess.run(argv, env=env, stdin=subprocess.DEVNULL, capture_output=True,
                          text=True, timeout=timeout)


def _lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.strip()]


def _assert_clean(p: subprocess.CompletedProcess, code, expected, *, one_line=True):
    err = p.stderr
    assert 'Traceback' not in err, err
    assert p.returncode == code, (p.returncode, err)
    if one_line:
        assert len(_lines(err)) == 1, err
    for text in expected:
        assert text in err, (text, err)


# ----------------------------------------------------------------------------- uam-case

@pytest.mark.cli
@pytest.mark.parametrize('name', sorted(BAD_FILES))
def test_uam_case_refuses_a_bad_params_file(tmp_path, ros_env, name):
    out = tmp_path / 'out'
    p = _run(LAUNCHER + ['--case', 'case2', '--controller', 'fontsm_dob', '--duration', '0.2',
                         '--params-file', str(_params_file(tmp_path, name)), '--out', str(out)],
             ros_env)
    _assert_clean(p, 2, BAD_FILES[name][1])
    assert p.stderr.startswith('uam-case: ') and 'started' not in p.stderr
    assert not out.exists()      # nothing started, nothing written


@pytest.mark.cli
def test_uam_case_refuses_a_malformed_or_missing_params_file(tmp_path, ros_env):
    bad = _params_file(tmp_path, 'malformed')
    p = _run(LAUNCHER + ['--case', 'case2', '--controller', 'pd_leso', '--params-file', str(bad),
                         '--out', str(tmp_path / 'out')], ros_env)
    _assert_clean(p, 2, (str(bad), 'not valid YAML'))
    missing = tmp_path / 'nowhere' / 'x.yaml'
    p = _run(LAUNCHER + ['--case', 'case2', '--controller', 'pd_leso', '--params-file', str(missing),
                         '--out', str(tmp_path / 'out')], ros_env)
    _assert_clean(p, 2, (str(missing), 'no such file'))
    assert not (tmp_path / 'out').exists()


@pytest.mark.cli
@pytest.mark.parametrize('args, expected', [
    (['--controller', 'pid'], ('--controller', "invalid choice: 'pid'", 'fontsm_dob', 'fontsm',
                               'pd_leso')),
    (['--case', 'case9'], ('--case', "invalid choice: 'case9'", 'case1', 'case2')),
])
def test_uam_case_refuses_an_unknown_choice(tmp_path, ros_env, args, expected):
    p = _run(LAUNCHER + args + ['--out', str(tmp_path / 'out')], ros_env)
    # argparse: the usage, then one error line naming the value and the choices
    _assert_clean(p, 2, (), one_line=False)
    errors = [ln for ln in _lines(p.stderr) if not ln.startswith(('usage:', ' '))]
    assert len(errors) == 1 and errors[0].startswith('uam-case: error: argument '), p.stderr
    for text in expected:
        assert text in errors[0], (text, p.stderr)
    assert not (tmp_path / 'out').exists()


# ----------------------------------------------------------------------------- a node alone

@pytest.mark.cli
@pytest.mark.ros
@pytest.mark.parametrize('name', ['fractional_order', 'beta_zero', 'negative_gain', 'array_length'])
def test_a_node_alone_refuses_a_bad_params_file(tmp_path, ros_env, name):
    p = _run(CONTROLLER_NODE + ['--ros-args', '--params-file', str(_params_file(tmp_path, name))],
             ros_env)
    _assert_clean(p, 1, BAD_FILES[name][1])
    assert p.stderr.startswith('controller: ')


@pytest.mark.cli
@pytest.mark.ros
def test_a_node_alone_refuses_a_bad_value_of_an_rclpy_parameter(ros_env):
    """use_sim_time is declared by rclpy, not by our validation: a wrong type is still one
    line, not rclpy's traceback."""
    p = _run(CONTROLLER_NODE + ['--ros-args', '-p', 'use_sim_time:=maybe'], ros_env)
    _assert_clean(p, 1, ('controller: invalid parameter', "'use_sim_time'", "'maybe'", 'BOOL'))


@pytest.mark.cli
@pytest.mark.ros
def test_the_planner_alone_refuses_an_unreachable_goal(tmp_path, ros_env):
    p = _run(PLANNER_NODE + ['--ros-args', '--params-file', str(_params_file(tmp_path, 'unreachable_goal')),
                             '-p', 'case:=case2'], ros_env)
    _assert_clean(p, 1, BAD_FILES['unreachable_goal'][1])
    assert p.stderr.startswith('planner: ')


@pytest.mark.cli
@pytest.mark.ros
def test_a_node_alone_refuses_a_malformed_or_missing_params_file(tmp_path, ros_env):
    bad = _params_file(tmp_path, 'malformed')
    p = _run(CONTROLLER_NODE + ['--ros-args', '--params-file', str(bad)], ros_env)
    _assert_clean(p, 1, ('controller: invalid ROS arguments', str(bad), "Couldn't parse params file"))
    missing = tmp_path / 'nowhere.yaml'
    p = _run(CONTROLLER_NODE + ['--ros-args', '--params-file', str(missing)], ros_env)
    _assert_clean(p, 1, ('controller: invalid ROS arguments', str(missing)))


# ----------------------------------------------------------------------------- uam_sim.report

@pytest.mark.cli
@pytest.mark.parametrize('name, expected', [
    ('fractional_order', BAD_FILES['fractional_order'][1]),
    ('unreachable_goal', BAD_FILES['unreachable_goal'][1]),
    ('malformed', ('not valid YAML',)),
])
def test_report_refuses_a_bad_params_file(tmp_path, ros_env, name, expected):
    bad = _params_file(tmp_path, name)
    out = tmp_path / 'out'
    p = _run(REPORT + ['--params-file', str(bad), '--out', str(out)], ros_env)
    _assert_clean(p, 2, expected)
    assert p.stderr.startswith('uam report: ') and not out.exists()


@pytest.mark.cli
def test_report_refuses_a_missing_params_file(tmp_path, ros_env):
    missing = tmp_path / 'nowhere.yaml'
    p = _run(REPORT + ['--params-file', str(missing), '--out', str(tmp_path / 'out')], ros_env)
    _assert_clean(p, 2, (str(missing), 'does not exist'))
