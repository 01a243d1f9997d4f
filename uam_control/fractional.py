"""Fractional-order operators for the FONTSM sliding surface (numpy/scipy only).

The sliding surface of the controller is ``s = e' + k D^(r-1) sig(e)^beta``
with ``0 < r < 1``; ``D^(r-1)`` is the Riemann-Liouville fractional *integral*
of order ``mu = 1 - r``,

    I^mu g(t) = 1/Gamma(mu) * integral_0^t (t - tau)^(mu - 1) g(tau) dtau,

and its time derivative ``d/dt I^mu g`` is the Riemann-Liouville derivative of
order ``r``.  The Caputo derivative of order ``r`` is
``D^r_C g = d/dt I^mu (g - g(0)) = D^r_RL g - g(0) t^(-r) / Gamma(1 - r)``.

Discretisation (shared by every operator here)
----------------------------------------------
Samples ``g_k = g(t_k)``, ``t_k = k dt`` (``k = 0`` is ``t = 0``).  ``g`` is
taken piecewise linear between samples and that interpolant is integrated
*exactly* against the kernel (product-trapezoid rule)::

    I_n = dt^mu / Gamma(mu + 2) * (a_n g_0 + sum_{j=1..n} c_{n-j} g_j)
    a_n = (n - 1)^(mu+1) - (n - 1 - mu) n^mu          (a_0 = 0)
    c_0 = 1,  c_m = (m+1)^(mu+1) - 2 m^(mu+1) + (m-1)^(mu+1)

The weights are evaluated with cancellation-free series for large ``m``, ``n``
(all series terms are positive), so they keep full relative precision for
hour-long runs.

Error of the product trapezoid itself: because constants and linear
functions are interpolated exactly, for ``g`` in C^2

    |I_n - I^mu g(t_n)| <= dt^2 / 8 * max|g''| * t_n^mu / Gamma(1 + mu),

i.e. O(dt^2) *uniformly*, including near ``t = 0`` when ``g(0) != 0`` (the
constant part is exact, so there is no O(dt^(1+mu)) start-up error for the
integral; such start-up errors appear for the Grunwald-Letnikov scheme, not
here).  For non-smooth ``g`` such as ``t^p`` with ``0 < p < 1`` (interpolation
error ~dt^p on the first interval) the error is about ``C dt^(1+p) t^(mu-1)``
for ``t >> dt`` and of the size of the value itself, O(dt^(p+mu)), in the
first few samples.  The backward-difference derivatives (see
:meth:`FractionalIntegral.derivative_rl`) are first order in ``dt`` at
``t_k`` and second order at ``t_k - dt/2``.

The streaming operator :class:`FractionalIntegral` keeps the last
``window_steps`` intervals with exact weights and carries the older history
with a sum-of-exponentials approximation of the kernel; the reference
:func:`full_memory_integral` / :class:`FullMemoryIntegral` use the exact
weights over the whole history.
"""
from __future__ import annotations

import math
import warnings
from functools import lru_cache
from numbers import Real

import numpy as np

from uam_control import kernels as kn

__all__ = [
    "FractionalIntegral",
    "FullMemoryIntegral",
    "full_memory_integral",
    "integral_of_power",
    "sig",
]

#: Index from which the weights use the cancellation-free series (exact formulas below).
_SERIES_FROM = 4


# ----------------------------------------------------------------------------
# small helpers
# ----------------------------------------------------------------------------
def sig(x, beta):
    """Signed power ``sig(x)^beta = |x|^beta * sign(x)``, elementwise.

    Parameters
    ----------
    x : array_like
        Input of any shape (for the controller: tracking error, m).
    beta : float or array_like
        Exponent, broadcast against ``x`` (the paper uses ``0 < beta < 1``).

    Returns
    -------
    ndarray or float
        Same shape as the broadcast of ``x`` and ``beta``; a Python float
        for scalar inputs.  ``sig(0, beta) = 0`` for every ``beta`` (also
        ``beta <= 0``), the function is odd, and negative ``x`` never produces
        NaN (``x ** beta`` is never evaluated on a negative base).
    """
    xa = np.asarray(x, dtype=float)
    ba = np.asarray(beta, dtype=float)
    mag = np.abs(xa)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(mag > 0.0, np.sign(xa) * np.power(np.where(mag > 0.0, mag, 1.0), ba), 0.0)
    if out.ndim == 0:
        return float(out)
    return out


def integral_of_power(p, order, t):
    """Closed form ``I^order t^p = Gamma(p+1) / Gamma(p+1+order) * t^(p+order)``.

    Parameters
    ----------
    p : float
        Power, ``p > -1`` (``p = 0`` gives ``I^order 1 = t^order / Gamma(1+order)``).
    order : float
        Order of the Riemann-Liouville integral, ``order > 0``.
    t : array_like
        Times, s, ``t >= 0``.

    Returns
    -------
    ndarray or float
        Same shape as ``t`` (float for scalar ``t``); units of ``g`` times s^order.
    """
    p = float(p)
    order = float(order)
    if not p > -1.0:
        raise ValueError(f"p = {p!r} is out of range; allowed p > -1")
    if not order > 0.0:
        raise ValueError(f"order = {order!r} is out of range; allowed order > 0")
    ta = np.asarray(t, dtype=float)
    coef = math.exp(math.lgamma(p + 1.0) - math.lgamma(p + 1.0 + order))
    out = coef * np.power(ta, p + order)
    if out.ndim == 0:
        return float(out)
    return out


# ----------------------------------------------------------------------------
# validation
# ----------------------------------------------------------------------------
def _real(name, value):
    if isinstance(value, bool) or not isinstance(value, (Real, np.floating, np.integer)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    return float(value)


def _check_order(order):
    mu = _real("order", order)
    if not (math.isfinite(mu) and 0.0 < mu < 1.0):
        raise ValueError(f"order = {order!r} is out of range; allowed 0 < order < 1 (finite)")
    return mu


def _check_dt(dt):
    d = _real("dt", dt)
    if not (math.isfinite(d) and d > 0.0):
        raise ValueError(f"dt = {dt!r} s is out of range; allowed 0 < dt < inf")
    return d


def _check_channels(channels):
    if isinstance(channels, bool) or not isinstance(channels, (int, np.integer)):
        raise TypeError(f"channels must be an int, got {type(channels).__name__}")
    if channels < 1:
        raise ValueError(f"channels = {channels!r} is out of range; allowed channels >= 1")
    return int(channels)


# ----------------------------------------------------------------------------
# exact product-trapezoid weights (cancellation-free)
# ----------------------------------------------------------------------------
def _binomials(p, n):
    """Generalised binomial coefficients binom(p, j), j = 0..n-1."""
    b = np.empty(n)
    b[0] = 1.0
    for j in range(1, n):
        b[j] = b[j - 1] * (p - j + 1) / j
    return b


def _weights_c(mu, m):
    """Interior weights ``c_m`` (second difference of m^(mu+1)), ``c_0 = 1``.

    Parameters
    ----------
    mu : float
    m : ndarray of int, m >= 0

    Returns
    -------
    ndarray, same shape as ``m``
    """
    p = mu + 1.0
    m = np.asarray(m, dtype=np.int64)
    out = np.empty(m.shape, dtype=float)
    small = m < _SERIES_FROM
    ms = m[small].astype(float)
    with np.errstate(invalid="ignore"):
        direct = np.power(ms + 1.0, p) - 2.0 * np.power(ms, p) + np.power(np.abs(ms - 1.0), p)
    out[small] = np.where(ms == 0, 1.0, direct)
    big = ~small
    if np.any(big):
        mb = m[big].astype(float)
        b = _binomials(p, 40)[2::2]  # binom(p, 2k), k = 1..19, all > 0 for 1 < p < 2
        x2 = 1.0 / (mb * mb)
        acc = np.zeros_like(mb)
        for bk in b[::-1]:  # Horner in x^2
            acc = (acc + bk) * x2
        out[big] = 2.0 * np.power(mb, p) * acc
    return out


def _weights_a(mu, n):
    """First-sample weights ``a_n = (n-1)^(mu+1) - (n-1-mu) n^mu``, ``a_0 = 0``.

    Parameters
    ----------
    mu : float
    n : ndarray of int, n >= 0

    Returns
    -------
    ndarray, same shape as ``n``
    """
    p = mu + 1.0
    n = np.asarray(n, dtype=np.int64)
    out = np.empty(n.shape, dtype=float)
    small = n < _SERIES_FROM
    ns = n[small].astype(float)
    direct = np.power(np.maximum(ns - 1.0, 0.0), p) - (ns - 1.0 - mu) * np.power(ns, mu)
    out[small] = np.where(ns == 0, 0.0, direct)
    big = ~small
    if np.any(big):
        nb = n[big].astype(float)
        b = _binomials(p, 40)
        # a_n = n^p * sum_{j>=2} binom(p, j) (-1/n)^j ; every term is >= 0 for 1 < p < 2
        signed = b * (-1.0) ** np.arange(40)
        x = 1.0 / nb
        acc = np.zeros_like(nb)
        for bj in signed[:1:-1]:  # j = 39..2, Horner in x
            acc = (acc + bj) * x
        out[big] = np.power(nb, p) * acc * x
    return out


# ----------------------------------------------------------------------------
# sum-of-exponentials approximation of the kernel
# ----------------------------------------------------------------------------
@lru_cache(maxsize=64)
def _soe_kernel(mu, t_min, t_max, tol):
    """Exponential sum ``sum_k w_k exp(-s_k t)`` for ``t^(mu-1) / Gamma(mu)``.

    Built from ``t^(mu-1)/Gamma(mu) = sin(pi mu)/pi * int_0^inf s^(-mu) e^(-s t) ds``
    with the substitution ``s = exp(x - e^(-x)) / t_max`` (double-exponential
    decay of the integrand at small ``s``) and the trapezoid rule in ``x``
    with step ``h``; ``h`` is reduced until the relative error, measured on
    4000 log-spaced points of ``[t_min, t_max]``, is at most ``tol / 2``.
    Terms whose largest relative contribution on that interval is below
    ``tol * 1e-4`` are dropped (the check is made after dropping them).

    Returns
    -------
    s : ndarray (K,), 1/s
        Exponents, ascending.
    w : ndarray (K,), s^(mu-1)
        Positive weights.
    max_rel_err : float
        The verified maximum relative error on the grid.
    """
    d = t_min / t_max
    kfac = math.sin(math.pi * mu) / math.pi
    tt = np.geomspace(d, 1.0, 4000)
    exact = np.power(tt, mu - 1.0) / math.gamma(mu)
    x_hi = math.log(50.0 / d + 1.0) + 3.0  # s' * d >= ~50: exp(-50) negligible even at t = t_min
    h = 0.6
    for _ in range(40):
        x = np.arange(math.floor(-10.0 / h), math.ceil(x_hi / h) + 1) * h
        phi = x - np.exp(-x)
        s = np.exp(phi)
        w = kfac * h * np.exp((1.0 - mu) * phi) * (1.0 + np.exp(-x))
        contrib = w[:, None] * np.exp(-s[:, None] * tt[None, :]) / exact[None, :]
        keep = contrib.max(axis=1) > tol * 1e-4
        approx = contrib[keep].sum(axis=0)
        err = float(np.max(np.abs(approx - 1.0)))
        if err <= 0.5 * tol:
            s_phys = s[keep] / t_max
            w_phys = w[keep] * t_max ** (mu - 1.0)
            return s_phys, w_phys, err
        h *= 0.92
    raise ValueError(f"tol = {tol!r} cannot be reached in double precision; allowed 1e-13 <= tol <= 0.1")


def _phi1(z):
    """``(1 - exp(-z)) / z`` for ``z >= 0`` (stable)."""
    z = np.asarray(z, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(z > 0, -np.expm1(-z) / z, 1.0)


def _beta_coef(z):
    """``(z - 1 + exp(-z)) / z^2 = int_0^1 e^(-z v) (1 - v) dv`` for ``z >= 0`` (stable)."""
    z = np.asarray(z, dtype=float)
    out = np.empty_like(z)
    small = z < 0.5
    zs = z[small]
    acc = np.zeros_like(zs)
    for k in range(24, -1, -1):  # sum_k (-z)^k / (k+2)!
        acc = acc * (-zs) + 1.0 / math.factorial(k + 2)
    out[small] = acc
    zb = z[~small]
    out[~small] = (zb + np.expm1(-zb)) / (zb * zb)
    return out


# ----------------------------------------------------------------------------
# operators
# ----------------------------------------------------------------------------
class _FractionalBase:
    """Common bookkeeping: counter, value / previous, derivatives."""

    def __init__(self, order, dt, channels):
        self.order = _check_order(order)
        self.dt = _check_dt(dt)
        self.channels = _check_channels(channels)
        mu = self.order
        self._scale = self.dt ** mu / math.gamma(mu + 2.0)
        self._cap_scale = self.dt ** mu / math.gamma(mu + 1.0) / self.dt  # for derivative_caputo
        self._zero = np.zeros(self.channels)
        self._shape = (self.channels,)

    @property
    def cap_scale(self) -> float:
        """dt^mu / (Gamma(1 + mu) dt): the Caputo correction's scale (``kernels.frac_derivative``)."""
        return self._cap_scale

    # --- state -------------------------------------------------------------
    def _reset_common(self):
        self._k = -1
        self._g0 = np.zeros(self.channels)
        self._value = np.zeros(self.channels)
        self._previous = np.zeros(self.channels)
        self._previous2 = np.zeros(self.channels)

    def _reshape(self, g, x):
        if x.size != self.channels:
            raise ValueError(f"g has shape {np.shape(g)}; expected ({self.channels},) (channels = {self.channels})")
        return x.reshape(self.channels)

    def _as_sample(self, g):
        x = np.asarray(g, dtype=float)
        if x.shape != self._shape:
            x = self._reshape(g, x)
        if not np.isfinite(x).all():
            raise ValueError(f"g = {g!r} is not finite; the operator state was left unchanged")
        return x

    @property
    def steps(self):
        """int : number of samples taken since the last reset (``k + 1``)."""
        return self._k + 1

    @property
    def time(self):
        """float : time of the last sample ``t_k = k dt``, s (-dt before the first)."""
        return self._k * self.dt

    @property
    def value(self):
        """ndarray (channels,) : last result ``I_k`` (zeros before the first step)."""
        return self._value.copy()

    @property
    def previous(self):
        """ndarray (channels,) : the result before it, ``I_{k-1}`` (zeros if k < 1)."""
        return self._previous.copy()

    def _derivative(self, caputo, order):
        if order not in (1, 2):
            raise ValueError(f"order = {order!r}: must be 1 (backward difference) or 2 (BDF2)")
        if self._k < 1:
            return self._zero.copy()
        return np.array([kn.frac_derivative(self._value[c], self._previous[c], self._previous2[c],
                                            self._g0[c], self.order, self.dt, self._cap_scale, self._k,
                                            caputo, order) for c in range(self.channels)])

    def derivative_rl(self, order=1):
        """The RL derivative of order ``1 - order`` at t_k, from the integral's samples.

        Parameters
        ----------
        order : 1 or 2
            1: the backward difference ``(I_k - I_{k-1}) / dt``; 2: the second-order backward
            difference ``(3 I_k - 4 I_{k-1} + I_{k-2}) / (2 dt)`` (from k = 2; first order at
            k = 1). The compiled :func:`uam_control.kernels.frac_derivative`.

        Returns
        -------
        ndarray (channels,)
            Units of ``g`` per s^(1-order).  Returns zeros at ``k = 0`` (and
            before the first step): no difference exists there (the exact RL
            derivative of a function with ``g(0) != 0`` is singular at 0).

        Notes
        -----
        The backward difference is the exact mean of ``d/dt I^mu g`` over
        ``[t_{k-1}, t_k]`` (for the piecewise-linear ``g``): a first-order
        approximation of the derivative at ``t_k`` (error about
        ``dt/2 * |d^2/dt^2 I^mu g|``) and second-order at ``t_k - dt/2``. The
        BDF2 difference is second order at ``t_k`` itself for smooth ``I^mu g``
        (error about ``dt^2/3 * |d^3/dt^3 I^mu g|``).
        """
        return self._derivative(False, order)

    def derivative_caputo(self, order=1):
        """Caputo derivative of order ``1 - order``: the difference of ``I^mu (g - g_0)``.

        Equals :meth:`derivative_rl` minus the same difference applied exactly to
        ``I^mu g_0 = g_0 t^mu / Gamma(1 + mu)``; for ``order = 1`` that is
        ``g_0 (t_k^mu - t_{k-1}^mu) / (Gamma(1 + mu) dt)``.

        Returns
        -------
        ndarray (channels,)
            Units of ``g`` per s^(1-order); zeros at ``k = 0`` (and before
            the first step).  Same approximation properties as
            :meth:`derivative_rl` (the constant part is removed exactly).
        """
        return self._derivative(True, order)


class FractionalIntegral(_FractionalBase):
    """Streaming Riemann-Liouville integral ``I^order`` with constant cost and memory.

    Product-trapezoid rule (see the module docstring): the last
    ``window_steps`` intervals ``[t_{n-L}, t_n]`` use the exact weights;
    the older history ``[0, t_{n-L}]`` uses a sum of ``K`` exponentials
    ``sum_k w_k exp(-s_k t)`` approximating the kernel
    ``t^(mu-1)/Gamma(mu)`` on ``[L dt, horizon]`` with relative error
    ``<= tol`` (see :attr:`kernel_error`; about 55-60 terms for the
    defaults and ``0.1 <= order <= 0.9``).  Each exponential's state is
    advanced exactly for the piecewise-linear ``g``,
    ``H_k(m) = e^(-z) H_k(m-1) + dt [alpha(z) g_{m-1} + beta(z) g_m]``,
    ``z = s_k dt``, ``alpha(z) = (1 - (1+z) e^(-z))/z^2``,
    ``beta(z) = (z - 1 + e^(-z))/z^2``; it is stored shifted,
    ``H_k - dt beta g_m``, so one sample per step enters
    (coefficient ``dt ((1 - e^(-z))/z)^2``).  States and the window samples
    form one vector advanced in place by the compiled
    :func:`uam_control.kernels.frac_step` (O(K + L) per step and channel),
    cost and memory independent of time.

    The kernel approximation comes from the trapezoid rule in ``x`` applied
    to ``t^(mu-1)/Gamma(mu) = sin(pi mu)/pi int_0^inf s^(-mu) e^(-s t) ds``
    with ``s = exp(x - e^(-x)) / horizon``; its step is reduced until the
    relative error is ``<= tol/2`` on 4000 log-spaced points of
    ``[L dt, horizon]`` (the error oscillates slowly in ``log t``, so the
    grid resolves it; the tests re-check ``<= tol`` on 2e5 points).

    Error bound
    -----------
    For ``t_n <= horizon``, with ``PT[|g|](t_n)`` the full-memory product
    trapezoid of the absolute samples ``|g_j|`` (:func:`full_memory_integral`),

        |I_n(streaming) - I_n(full memory)| <= tol * PT[|g|](t_n) + rounding,

    because the kernel error is at most ``tol`` times the kernel pointwise on
    ``[L dt, horizon]`` and the interpolant of ``g`` is bounded in absolute
    value by the interpolant of ``|g|``.  (Rounding in the recursion is about
    1e-16 per step relative to ``|I|``; after 3.6e6 steps it stays far below
    ``tol = 1e-9``.)  Add the product-trapezoid error itself (O(dt^2), module
    docstring) for the distance to the exact ``I^mu g``.  Beyond ``horizon``
    the bound no longer holds (slow exponentials are sparse there); a
    ``RuntimeWarning`` is issued once when ``t_n`` first exceeds it.  The
    derivatives divide by ``dt``; their streaming-vs-full difference is at
    most ``2 tol PT[|g|] / dt`` and in practice far smaller (the kernel error
    is smooth in time).

    Parameters
    ----------
    order : float
        ``mu``, 0 < order < 1 (the controller uses ``mu = 1 - r``).
    dt : float
        Sample period, s, > 0.
    channels : int, optional
        Number of independent signals (2 for the x and z axes).
    horizon : float, optional
        Longest run, s, for which the error bound holds (default 4 h).
    tol : float, optional
        Relative error of the exponential-sum kernel, 1e-13 <= tol <= 0.1.
    window_steps : int, optional
        Number ``L`` of most recent intervals integrated with exact weights
        (1 <= L <= 1000, ``L dt < horizon``).

    Attributes
    ----------
    n_terms : int
        Number ``K`` of exponentials.
    kernel_error : float
        Max relative kernel error measured at construction (<= tol / 2).
    exponents, weights : ndarray (K,)
        ``s_k`` (1/s) and ``w_k`` (s^(mu-1)), read-only copies.
    """

    def __init__(self, order: float, dt: float, *, channels: int = 1, horizon: float = 3600.0 * 4,
                 tol: float = 1e-9, window_steps: int = 16):
        super().__init__(order, dt, channels)
        mu, dt = self.order, self.dt
        if isinstance(window_steps, bool) or not isinstance(window_steps, (int, np.integer)) \
                or not 1 <= window_steps <= 1000:
            raise ValueError(f"window_steps = {window_steps!r} is out of range; allowed integer 1..1000")
        L = int(window_steps)
        hz = _real("horizon", horizon)
        if not (math.isfinite(hz) and hz > L * dt):
            raise ValueError(
                f"horizon = {horizon!r} s is out of range; allowed window_steps*dt = {L * dt!r} < horizon < inf")
        tl = _real("tol", tol)
        if not (1e-13 <= tl <= 0.1):
            raise ValueError(f"tol = {tol!r} is out of range; allowed 1e-13 <= tol <= 0.1")
        self.horizon, self.tol, self.window_steps = hz, tl, L

        s, w, kerr = _soe_kernel(mu, L * dt, hz, tl)
        self.kernel_error = kerr
        self.n_terms = K = int(s.size)
        self._s, self._w = s, w
        z = s * dt
        E = np.exp(-z)
        F = dt * _phi1(z) ** 2          # = E*B + A: shifted recursion, one input per step
        B = dt * _beta_coef(z)          # weight of the newest sample g_m in H_k(m)
        ch = w * np.exp(-s * (L * dt))  # H_k(n-L) -> kernel at lags >= L dt

        # State X (K + L + 1, channels): rows 0..K-1 the shifted exponential states
        # Hs_k(m) = H_k(m) - B_k g_m at m = n - L, rows K..K+L the samples g_{n-L}..g_n.
        # One step (uam_control.kernels.frac_step): Hs_k <- E_k Hs_k + F_k g_{n-L}, the delay
        # line shifts by one, the newest row := g_{n+1} (a matrix diagonal in E on the state
        # rows, F on the column of the oldest sample, a shift on the delay line).
        N = K + L + 1
        self._E, self._F, self._B = E.copy(), F.copy(), B.copy()

        # output weights over X (units of g * s^mu)
        sc = self._scale
        cw = _weights_c(mu, np.arange(L + 1))
        aw = _weights_a(mu, np.arange(L + 1))
        wss = np.zeros(N)                       # steady state, n >= L
        wss[:K] = ch
        wss[K] = aw[L] * sc + float(ch @ B)     # oldest window sample (+ shifted-state term)
        wss[K + 1:] = cw[L - 1::-1] * sc        # c_{L-1} .. c_0
        self._wss = wss
        wst = np.zeros((L, N))                  # start-up, n < L: g_j sits in row K + L - n + j
        for n in range(1, L):
            r0 = K + L - n
            wst[n, r0] = aw[n] * sc
            wst[n, r0 + 1:] = cw[n - 1::-1] * sc
        self._wst = wst

        self._K, self._L = K, L
        self._X = np.zeros((N, self.channels))
        self._horizon_steps = int(math.floor(hz / dt + 1e-9))
        self.reset()

    @property
    def exponents(self):
        """ndarray (K,) : exponents ``s_k``, 1/s (copy)."""
        return self._s.copy()

    @property
    def weights(self):
        """ndarray (K,) : weights ``w_k``, s^(mu-1) (copy)."""
        return self._w.copy()

    def reset(self):
        """Forget all samples (state to zero; the next sample is ``t = 0``)."""
        self._reset_common()
        self._X.fill(0.0)
        self._warned = False

    def step(self, g):
        """Append the sample ``g_k`` and return ``I^mu g (t_k)``.

        Parameters
        ----------
        g : float or array_like (channels,)
            Sample at ``t_k = k dt`` (``k = 0`` is the first call after
            construction or :meth:`reset`).

        Returns
        -------
        ndarray (channels,)
            ``I_k``, units of ``g`` times s^mu (a fresh array).

        Raises
        ------
        ValueError
            Wrong shape, or a non-finite sample / result; the state is then
            left unchanged (the step is not taken).
        """
        x = np.array(g, dtype=float)
        if x.shape != self._shape:
            x = self._reshape(g, x)
        n = self._k + 1
        if n == 0:
            g0 = x.copy()
        else:
            g0 = self._g0
        saved = self._X.copy()
        out = np.empty(self.channels)
        kn.frac_step(self._X, self._E, self._F, self._B, self._wss, self._wst, self._L, n, x, g0, out)
        if not all(map(math.isfinite, out.tolist())):
            self._X[:] = saved
            raise ValueError(f"g = {g!r} gives a non-finite result; the step was not taken")
        if n >= self._L and n > self._horizon_steps and not self._warned:
            self._warn_horizon(n)
        self._g0 = g0
        self._previous2 = self._previous
        self._previous = self._value
        self._value = out
        self._k = n
        return out.copy()

    def kernel_arrays(self, n_terms: int):
        """(E, F, B, wss, wst) of the compiled step, with the exponential part padded at the
        front to ``n_terms >= self.n_terms`` terms of weight zero (operators of different
        orders then share one state layout; the padding rows stay exactly zero)."""
        pad = int(n_terms) - self._K
        if pad < 0:
            raise ValueError(f"n_terms = {n_terms} < {self._K} terms of this operator")
        z = np.zeros(pad)
        E, F, B = (np.concatenate([z, a]) for a in (self._E, self._F, self._B))
        wss = np.concatenate([z, self._wss])
        wst = np.concatenate([np.zeros((self._L, pad)), self._wst], axis=1)
        return E, F, B, wss, np.ascontiguousarray(wst)

    def _warn_horizon(self, n):
        self._warned = True
        warnings.warn(
            f"FractionalIntegral: t = {n * self.dt:.6g} s exceeds horizon = {self.horizon:.6g} s; "
            "the stated error bound no longer holds", RuntimeWarning, stacklevel=3)

    def memory_nbytes(self):
        """Bytes held by this operator's arrays (state and coefficients); constant in time.

        Returns
        -------
        int
        """
        arrs = (self._X, self._E, self._F, self._B, self._wss, self._wst, self._s, self._w,
                self._g0, self._value, self._previous, self._zero)
        return int(sum(a.nbytes for a in arrs))


class FullMemoryIntegral(_FractionalBase):
    """Reference streaming ``I^order`` with the exact product-trapezoid weights.

    O(n) work per step and O(n) memory (the whole history is kept); same API
    as :class:`FractionalIntegral`.  Use it as the reference and the
    benchmark baseline, not in the controller.

    Parameters
    ----------
    order : float
        0 < order < 1.
    dt : float
        Sample period, s, > 0.
    channels : int, optional
        Number of independent signals.
    """

    def __init__(self, order: float, dt: float, *, channels: int = 1):
        super().__init__(order, dt, channels)
        self.reset()

    def reset(self):
        """Forget all samples."""
        self._reset_common()
        self._cap = 1024
        self._g = np.zeros((self._cap, self.channels))
        self._weights(self._cap)

    def _weights(self, cap):
        m = np.arange(cap)
        self._c = _weights_c(self.order, m)[::-1].copy()  # reversed: _c[cap-1-m] = c_m
        self._a = _weights_a(self.order, m)

    def _grow(self):
        cap = 2 * self._cap
        g = np.zeros((cap, self.channels))
        g[:self._cap] = self._g
        self._g = g
        self._weights(cap)
        self._cap = cap

    def step(self, g):
        """Append ``g_k`` and return ``I^mu g (t_k)`` (ndarray (channels,)); see :class:`FractionalIntegral`."""
        x = self._as_sample(g)
        n = self._k + 1
        if n >= self._cap:
            self._grow()
        self._g[n] = x
        if n == 0:
            out = np.zeros(self.channels)
            self._g0 = x.copy()
        else:
            # sum_{j=1..n} c_{n-j} g_j ; reversed weights make it a contiguous dot
            cr = self._c[self._cap - n:]
            out = cr @ self._g[1:n + 1]
            out += self._a[n] * self._g[0]
            out *= self._scale
        self._previous2 = self._previous
        self._previous = self._value
        self._value = out
        self._k = n
        return out.copy()

    def memory_nbytes(self):
        """Bytes held (grows with the number of steps)."""
        return int(self._g.nbytes + self._c.nbytes + self._a.nbytes + 4 * self._value.nbytes)


def full_memory_integral(g, order, dt):
    """Product-trapezoid ``I^order g`` at every sample of a whole series (reference).

    Exact weights over the full history, evaluated as one *linear* FFT
    convolution (zero-padded, ``scipy.signal.fftconvolve``), O(n log n).

    Parameters
    ----------
    g : array_like (n,) or (n, channels)
        Samples at ``t_k = k dt``, ``k = 0..n-1``.
    order : float
        0 < order < 1.
    dt : float
        Sample period, s.

    Returns
    -------
    ndarray, same shape as ``g``
        ``I_k`` for every k (``I_0 = 0``), units of ``g`` times s^order.
    """
    mu = _check_order(order)
    dt = _check_dt(dt)
    ga = np.asarray(g, dtype=float)
    if ga.ndim not in (1, 2) or ga.shape[0] == 0:
        raise ValueError(f"g has shape {ga.shape}; expected (n,) or (n, channels) with n >= 1")
    one_d = ga.ndim == 1
    G = ga[:, None] if one_d else ga
    n = G.shape[0]
    out = np.zeros_like(G)
    if n > 1:
        c = _weights_c(mu, np.arange(n - 1))
        a = _weights_a(mu, np.arange(1, n))
        if n < 64:
            conv = np.array([[c[:i + 1][::-1] @ G[1:i + 2, ch] for ch in range(G.shape[1])] for i in range(n - 1)])
        else:
            # imported here: scipy.signal costs about 0.8 s to import, and every node
            # imports this module (the controllers need only the streaming operator)
            from scipy.signal import fftconvolve
            conv = fftconvolve(c[:, None], G[1:], mode="full", axes=0)[:n - 1]
        out[1:] = (conv + a[:, None] * G[0][None, :]) * (dt ** mu / math.gamma(mu + 2.0))
    return out[:, 0] if one_d else out
