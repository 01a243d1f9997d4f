"""The compiled kernels' on-disk cache (uam_control/jit.py): shared safely by processes that
start together, used by the next process, and never stale across kernel files.

Each test gives numba an empty cache of its own (NUMBA_CACHE_DIR, which numba's own
locator honours before ours) and runs short in-process simulations in fresh interpreters.
numba's dispatcher statistics say whether a process loaded a kernel from the cache
(``stats.cache_hits``) or compiled it (``stats.cache_misses``).
"""
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytestmark = [pytest.mark.unit, pytest.mark.slow]

PROG = textwrap.dedent("""
    import hashlib, json, sys
    import numpy as np
    from uam_control.config import load_config
    from uam_sim import kernels
    from uam_sim.simulate import closed_loop_of, simulate
    r = simulate(load_config(), case='case2', controller='fontsm_dob', duration=0.05)
    h = hashlib.sha256(b''.join(np.ascontiguousarray(getattr(r, f)).tobytes() for f in r.ARRAY_FIELDS))
    st = closed_loop_of('fontsm_dob').stats
    print(json.dumps({'hash': h.hexdigest(), 'hits': sum(st.cache_hits.values()),
                      'misses': sum(st.cache_misses.values()), 'file': kernels.__file__}))
""")


def _start(env, cwd):
    return subprocess.Popen([sys.executable, '-c', PROG], env=env, cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _finish(p, timeout=600):
    try:
        out, err = p.communicate(timeout=timeout)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, err[-3000:]
    return json.loads(out.strip().splitlines()[-1])


def test_the_package_locators_are_in_place():
    from uam_control import jit, kernels
    assert jit.LOCATORS_INSTALLED
    loc = kernels.frame_begin._cache._impl._locator
    assert type(loc).__module__ == 'uam_control.jit', type(loc)
    assert loc.get_source_stamp() == jit._sources_stamp()


def test_processes_started_together_share_one_cache(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / 'cache'))
    procs = [_start(env, tmp_path) for _ in range(3)]
    try:
        first = [_finish(p) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    # all compiled (the cache was empty), wrote it concurrently, and agree bit for bit
    assert all(r['misses'] >= 1 for r in first)
    assert len({r['hash'] for r in first}) == 1
    assert list((tmp_path / 'cache').rglob('*closed_loop*.nbi'))
    # the next process loads from that cache instead of compiling, and computes the same
    again = _finish(_start(env, tmp_path))
    assert again['hits'] >= 1 and again['misses'] == 0
    assert again['hash'] == first[0]['hash']


def test_a_change_in_another_kernel_file_recompiles(tmp_path):
    # closed_loop lives in uam_sim/kernels.py and inlines the observer and the frame of
    # uam_control/kernels.py: numba alone keys a cached kernel on its own file, so changing
    # only the other one would load stale machine code. A copy of the package with one
    # comment added to uam_control/kernels.py must compile closed_loop afresh.
    import uam_control
    import uam_sim
    site = tmp_path / 'site'
    for pkg in (uam_control, uam_sim):
        src = Path(pkg.__file__).parent
        shutil.copytree(src, site / src.name, ignore=shutil.ignore_patterns('__pycache__'))
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / 'cache'),
               PYTHONPATH=str(site) + os.pathsep + os.environ.get('PYTHONPATH', ''))
    base = _finish(_start(env, tmp_path))
    assert base['file'].startswith(str(site)) and base['misses'] >= 1
    warm = _finish(_start(env, tmp_path))
    assert warm['hits'] >= 1 and warm['misses'] == 0
    k = site / 'uam_control' / 'kernels.py'
    k.write_text(k.read_text() + '\n# a change in the robot-side kernels\n')
    changed = _finish(_start(env, tmp_path))
    assert changed['misses'] >= 1 and changed['hits'] == 0
    assert changed['hash'] == base['hash']
