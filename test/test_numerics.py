"""The same numbers on every x86-64 CPU: importing uam_control (or uam_sim) before numpy turns
numpy's AVX-512 kernels off (uam_control/__init__.py), so numpy's exp, log, power and tan
give the C library's numbers, as its AVX2 kernels do and as the published data was made;
numpy imported first is named, by uam_control.numpy_dispatch_problem and by simulate()."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

CHECK = '''
import json, math, os, sys
first = sys.argv[1]
if first == 'numpy':
    import numpy
import {package}
import numpy as np
import uam_control
rng = np.random.default_rng(7)
x = rng.uniform(-10.0, 10.0, 20000)
p = np.abs(x) + 1e-9
differ = {{
    'exp': int(np.count_nonzero(np.exp(x / 20) != np.array([math.exp(v / 20) for v in x]))),
    'log': int(np.count_nonzero(np.log(p) != np.array([math.log(v) for v in p]))),
    'power': int(np.count_nonzero(np.power(p, 1.7) != np.array([v ** 1.7 for v in p]))),
    'tan': int(np.count_nonzero(np.tan(x) != np.array([math.tan(v) for v in x]))),
}}
from numpy._core._multiarray_umath import __cpu_features__ as f
print(json.dumps({{'differ': differ, 'problem': uam_control.numpy_dispatch_problem(),
                  'avx512': bool(f.get('AVX512F')),
                  'env': os.environ.get('NPY_DISABLE_CPU_FEATURES')}}))
'''


def _check(package: str, first: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k != 'NPY_DISABLE_CPU_FEATURES'}
    p = subprocess.run([sys.executable, '-c', CHECK.format(package=package), first], env=env,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.splitlines()[-1])


@pytest.mark.unit
@pytest.mark.parametrize('package', ['uam_control', 'uam_sim'])
def test_imported_before_numpy_numpy_gives_the_c_librarys_numbers(package):
    import uam_control
    got = _check(package, package)
    assert got['env'] == uam_control.NUMPY_DISABLED_FEATURES
    assert got['problem'] == ''
    assert got['differ'] == {'exp': 0, 'log': 0, 'power': 0, 'tan': 0}, got


@pytest.mark.unit
def test_numpy_imported_first_is_named():
    got = _check('uam_control', 'numpy')
    if not got['avx512']:
        pytest.skip('this CPU has no AVX-512: numpy has no other kernels to run')
    assert 'AVX-512 kernels are on' in got['problem'] and 'NPY_DISABLE_CPU_FEATURES' in got['problem']
    assert sum(got['differ'].values()) > 0, got     # what the setting is for


@pytest.mark.unit
def test_the_scripts_that_compare_trees_turn_off_the_same_kernels():
    """bench/check_bit_identical.py and tune_gains.py import numpy before any tree's
    uam_control (an older tree does not set it): they set the variable themselves, to the
    package's value."""
    from pathlib import Path

    import uam_control
    bench = Path(__file__).resolve().parent.parent / 'bench'
    for name in ('check_bit_identical.py', 'tune_gains.py'):
        text = (bench / name).read_text()
        line = f"os.environ.setdefault('NPY_DISABLE_CPU_FEATURES', '{uam_control.NUMPY_DISABLED_FEATURES}')"
        assert line in text, name
        assert text.index(line) < text.index('\nimport numpy'), name
