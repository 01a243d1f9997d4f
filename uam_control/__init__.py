"""uam_impedance's control side: the controllers, the observer, the planner and the ROS nodes.

Importing the package first sets numpy's CPU dispatch for the process (and every process it
starts): numpy's AVX-512 kernels of exp, log, power, tan and others round differently, in
the last bit, from its AVX2 ones and from the C library, and the sliding-mode loop grows a
last-bit difference past the digits the published runs keep. With them off, a run gives the same
numbers on every x86-64 CPU with AVX2, AVX-512 or not, as the published data was made
(docs/decisions.md section 42). ``NPY_DISABLE_CPU_FEATURES`` set beforehand is kept as
given; :func:`numpy_dispatch_problem` says when the kernels are on anyway.
"""
import os as _os
import sys as _sys

#: numpy's (2.x) dispatch targets of its AVX-512 kernels, turned off
NUMPY_DISABLED_FEATURES = 'X86_V4 AVX512_ICL AVX512_SPR'

if 'numpy' not in _sys.modules:
    _os.environ.setdefault('NPY_DISABLE_CPU_FEATURES', NUMPY_DISABLED_FEATURES)


def numpy_dispatch_problem() -> str:
    """'' when numpy runs without its AVX-512 kernels (or the CPU has none), else a sentence
    saying why results may differ from the published ones and what to do."""
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features
    except ImportError:      # numpy 1.x: other names, and the published data is numpy 2's
        return ''
    on = [f for f in NUMPY_DISABLED_FEATURES.split() if features.get(f)]
    if not on:
        return ''
    return (f"numpy's AVX-512 kernels are on ({', '.join(on)}: numpy was imported before "
            f"uam_control, or NPY_DISABLE_CPU_FEATURES says otherwise); results may differ "
            f"from the published ones beyond the last bit (docs/decisions.md section 42). "
            f"Start Python with NPY_DISABLE_CPU_FEATURES='{NUMPY_DISABLED_FEATURES}' or "
            f"import uam_control before numpy.")
