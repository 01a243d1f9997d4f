"""The package's layers, as import-linter contracts (.importlinter): the core imports no ROS,
uam_control never imports uam_sim, only the ros packages import rclpy, no import cycles between
the modules of a package, the study package imports one way. Checked on the installed copy
(the one the suite tests), by the real ``lint-imports``."""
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
    assert 'Contracts: 5 kept, 0 broken.' in text, text[-4000:]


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
