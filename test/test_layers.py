"""The package's layers, as import-linter contracts (.importlinter): the core imports no ROS,
uam_control never imports uam_sim, only the ros packages import rclpy, no import cycles between
the modules of a package, the study package imports one way, the configuration and the
registry load no kernel. Checked on the installed copy (the one the suite tests), by the real
``lint-imports``; and that a node's module imports neither numba nor scipy (its kernels load
beside discovery, uam_control.ros.node.CoreBuilder)."""
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit
REPO = Path(__file__).resolve().parent.parent


def _lint(config: Path, cwd: Path):
    exe = shutil.which('lint-imports', path=str(Path(sys.executable).parent))
    assert exe, 'lint-imports not installed (import-linter is a test extra)'
    return subprocess.run([exe, str(config)], cwd=cwd, capture_output=True, text=True, timeout=300)


def test_every_layer_contract_is_kept():
    out = _lint(REPO / '.importlinter', REPO.parent)
    text = out.stdout + out.stderr
    assert out.returncode == 0, text[-4000:]
    assert 'Contracts: 6 kept, 0 broken.' in text, text[-4000:]


def test_a_broken_layer_is_caught(tmp_path):
    # the same contracts on a copy of the packages where the core imports the plant: the
    # check must fail and name the import (it is not a check that passes whatever the code)
    import uam_control
    import uam_sim
    for pkg in (uam_control, uam_sim):
        src = Path(pkg.__file__).parent
        shutil.copytree(src, tmp_path / src.name, ignore=shutil.ignore_patterns('__pycache__', '*.nb*'))
    metrics = tmp_path / 'uam_control' / 'metrics.py'
    metrics.write_text(metrics.read_text() + '\nimport uam_sim.plant  # noqa\n')
    cfg = tmp_path / '.importlinter'
    cfg.write_text((REPO / '.importlinter').read_text())
    env_path = str(tmp_path)
    exe = shutil.which('lint-imports', path=str(Path(sys.executable).parent))
    out = subprocess.run([exe, str(cfg)], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                         env={'PYTHONPATH': env_path, 'PATH': str(Path(sys.executable).parent)})
    text = out.stdout + out.stderr
    assert out.returncode != 0, text[-3000:]
    assert 'uam_control does not import uam_sim BROKEN' in text, text[-3000:]
    assert 'uam_control.metrics -> uam_sim.plant' in text, text[-3000:]


@pytest.mark.parametrize('module', ['uam_control.ros.planner_node', 'uam_control.ros.controller_node',
                                    'uam_control.ros.observer_node', 'uam_sim.ros.plant_node',
                                    'uam_sim.ros.composed'])
def test_a_node_module_loads_no_kernel(module):
    # what a node process imports before rclpy.init and its topics: no numba, no scipy (0.4-0.6 s
    # of a node's start on this machine), and the registry read without them
    code = (f'import sys, {module}\n'
            'from uam_control import registry\n'
            'assert len(registry.names()) >= 6, registry.names()\n'
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('numba', 'scipy', 'llvmlite')"
            " or m in ('uam_control.kernels', 'uam_control.jit', 'uam_sim.kernels')))\n")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == '[]', out.stdout[:2000]


def test_the_launcher_offers_the_engines_the_plant_has():
    """uam_control may not import uam_sim (a contract above), so the launcher's --engine choices
    are a copy of uam_sim.ENGINES: the two must not drift apart."""
    from uam_control.tools.run.options import ENGINES as offered
    from uam_sim import ENGINES as built
    assert offered == built
