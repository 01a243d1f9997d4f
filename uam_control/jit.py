"""The one way this package compiles numerics: :func:`kernel`, numba's ``njit`` with a cache.

Every per-tick equation (arm terms, plant, observer, fractional operator, control laws) is a
numba ``@kernel`` function, compiled to machine code on first use and kept on disk
(``cache=True``), so later processes load it in milliseconds instead of compiling again.
numba writes cache files through a temporary name and ``os.replace``, so many processes
starting at once (the test suite, a Dask cluster) can share one cache safely: the worst case
is that two of them compile the same function and one copy wins.

numba keys a cached function on the source of its own file only, so a kernel that calls
kernels of another file (the plant calls the arm terms) would keep stale machine code when
only the other file changes. The locators below key every kernel of this package on the
sources of *all* its kernel files instead (:data:`KERNEL_SOURCES`): change any of them and
every kernel is compiled afresh.

Compiled code follows IEEE arithmetic exactly as written (no ``fastmath``: no reassociation,
no fused multiply-add contraction), so one kernel gives the same bits whether it is called
from Python (a node) or inlined into another kernel (the in-process loop).
"""
from __future__ import annotations

import functools
import hashlib
import os
import warnings
from pathlib import Path

import numba
import numba.extending
from numba.core import caching, cgutils, types

_HERE = Path(__file__).resolve().parent
#: Files whose kernels call one another; the cache of each is keyed on all of them.
KERNEL_SOURCES = (
    _HERE / "jit.py",
    _HERE / "kernels.py",
    _HERE.parent / "uam_sim" / "kernels.py",
    _HERE / "controllers" / "base.py",
    _HERE / "controllers" / "fontsm.py",
    _HERE / "controllers" / "pd_leso.py",
    _HERE / "controllers" / "computed_torque.py",
    _HERE / "controllers" / "super_twisting.py",
    _HERE.parent / "uam_sim" / "simulate.py",    # the records closed_loop takes
    _HERE.parent / "uam_sim" / "world.py",
    _HERE.parent / "uam_sim" / "mujoco_callback.py",
    _HERE.parent / "uam_sim" / "flight.py",      # the coupled engine's autopilot
    _HERE.parent / "uam_sim" / "uam_callback.py",  # its arm outputs, inlined into its loop
    _HERE.parent / "uam_sim" / "uam_loop.py",    # the coupled engine's compiled loop
)
_ROOT = str(_HERE.parent)


@functools.lru_cache(maxsize=1)
def _sources_stamp() -> str:
    h = hashlib.sha256()
    for p in KERNEL_SOURCES:
        try:
            h.update(p.read_bytes())
        except OSError:  # pragma: no cover - an install without uam_sim
            h.update(b"-")
    return h.hexdigest()


class _PackageStampMixin:
    """Cache stamp = hash of every kernel source of the package, for this package's files."""

    def get_source_stamp(self):
        return _sources_stamp()

    @classmethod
    def from_function(cls, py_func, py_file):
        if not os.path.abspath(py_file).startswith(_ROOT):
            return None
        return super().from_function(py_func, py_file)


class _UserDirLocator(_PackageStampMixin, caching.UserProvidedCacheLocator):
    """The directory a user chose with NUMBA_CACHE_DIR (numba's own rule: it wins)."""


class _InTreeLocator(_PackageStampMixin, caching.InTreeCacheLocator):
    """Next to the sources (``__pycache__``), where that is writable (a venv install)."""


class _UserWideLocator(_PackageStampMixin, caching.UserWideCacheLocator):
    """The user's cache directory, where the install is read-only (a system prefix)."""


def _install_locators() -> bool:
    """Put the package's locators first. numba has no public hook for a per-package locator;
    if its internals change, caching falls back to numba's own (per-file) keys."""
    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)  # numba >= 0.61 / older
    try:
        classes = impl._locator_classes
        if _InTreeLocator not in classes:
            # first, in numba's order: a NUMBA_CACHE_DIR the user set, next to the sources,
            # the user's cache directory (numba's own locators stay behind for other code)
            classes[0:0] = [_UserDirLocator, _InTreeLocator, _UserWideLocator]
        return True
    except AttributeError:  # pragma: no cover - a numba without these internals
        warnings.warn("uam_control.jit: numba's cache locators are not where expected; kernels are cached "
                      "per file (a change in one kernel file may leave stale code of another: clear "
                      "__pycache__/*.nbi)", RuntimeWarning, stacklevel=2)
        return False


LOCATORS_INSTALLED = _install_locators()


def kernel(fn=None, **options):
    """``numba.njit(cache=True, error_model='numpy')``: a compiled, cached kernel.

    ``error_model='numpy'``: a division by zero gives inf/nan as in numpy instead of raising,
    so every kernel reports bad values through its own finiteness checks.
    """
    opts = {"cache": True, "error_model": "numpy", "nogil": True}
    opts.update(options)
    if fn is None:
        return lambda f: numba.njit(**opts)(f)
    return numba.njit(**opts)(fn)


# ----------------------------------------------------------------------------- borrowed views
# Every array that numba code stores in a variable is reference-counted: a call of NRT_incref
# when it is stored and of NRT_decref when it dies, and numba keeps these calls out of line
# (its pruning pass must recognise them), so each one also costs the caller its floating-point
# registers. A kernel that takes records (tuples of arrays) makes one pair per array of every
# record at each call it receives: measured, 13-14 % of the closed loop's time. A loop that
# owns its arguments for the whole run needs none of them: :func:`borrowed` gives it views
# that own nothing (their reference count is never touched), for everything it calls.


def _without_owner(context, builder, ty, val):
    """``val`` (numba type ``ty``) with the owner (meminfo) of every array in it set to none."""
    if isinstance(ty, types.Array):
        ary = context.make_array(ty)(context, builder, value=val)
        ary.meminfo = cgutils.get_null_value(ary.meminfo.type)
        return ary._getvalue()
    if isinstance(ty, types.BaseTuple):
        for i, t in enumerate(ty.types):
            val = builder.insert_value(val, _without_owner(context, builder, t,
                                                           builder.extract_value(val, i)), i)
    return val


@numba.extending.intrinsic
def borrowed(typingctx, x):
    """``x`` (an array, or a tuple of arrays and scalars, nested) as views of the same memory
    that own nothing: no reference count is kept for them, here or in any kernel they are
    passed to. The memory must outlive every use of the views: borrow a kernel's arguments
    (the caller holds them for the whole call), or arrays of its own that :func:`alive` keeps
    past the last use of their views."""
    def codegen(context, builder, sig, args):
        return _without_owner(context, builder, sig.args[0], args[0])
    return x(x), codegen


@numba.extending.intrinsic
def alive(typingctx, x):
    """A use of ``x`` that does nothing: the owners of views made by :func:`borrowed` live
    (numba frees an array after its last use) up to this point."""
    def codegen(context, builder, sig, args):
        return context.get_dummy_value()
    return types.none(x), codegen
