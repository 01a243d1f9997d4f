"""Wind for the coupled engine: a mean wind plus Dryden turbulence, from its own seeded stream.

Dryden model, low-altitude forms (below 1000 ft) of MIL-F-8785C §3.7.2-3.7.3 and
MIL-HDBK-1797 Appendix A (the forms of the ``wind`` section, feet converted here)::

    sigma_w = 0.1 W_20,   sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4
    L_w = h,              L_u = L_v = h / (0.177 + 0.000823 h)^1.2          (h, L in ft)

    H_u(s) = sigma_u sqrt(2 L_u / (pi V)) / (1 + (L_u / V) s)
    H_v(s) = sigma_v sqrt(L_v / (pi V)) (1 + sqrt(3) (L_v / V) s) / (1 + (L_v / V) s)^2
    H_w(s) = the same form as H_v with sigma_w, L_w

driven by unit white noise (one-sided spectral density 1 per rad/s), so that each output has
the variance sigma^2 (its spectrum integrates to sigma^2 over 0 < omega < inf). V is the
speed of the frozen turbulence past the vehicle (Taylor's hypothesis): the mean wind's speed,
at least ``wind.airspeed_min`` (a hovering vehicle has no airspeed of its own). u is along the
mean wind's horizontal direction (world x if there is none), v across it, w vertical (+z down).

Sampled at the control period dt: white noise of variance pi/dt (one-sided density pi/dt *
dt/pi = 1 per rad/s) through the filters discretised by the bilinear transform (scipy.signal),
run in blocks with their state carried over (:meth:`DrydenWind.at`). The noise is
``numpy.random.default_rng([disturbance.seed, STREAM_WIND])``, the stream scheme of
:mod:`uam_sim.realism`, so switching turbulence on changes no other draw of a run.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import signal

from uam_control.config import Config
from uam_sim.realism import NOISE_BLOCK, stream

#: The wind's random stream (uam_sim.realism: model 1, sensing 2, actuation 3).
STREAM_WIND = 4
FT = 0.3048     # m


def dryden_low_altitude(speed_20ft: float, altitude: float) -> tuple[np.ndarray, np.ndarray]:
    """(sigma (3,) m/s, L (3,) m) of u, v, w: the low-altitude intensities and scale lengths
    at ``altitude`` (m) for the wind speed ``speed_20ft`` (m/s) at 20 ft."""
    h = altitude / FT
    f = 0.177 + 0.000823 * h
    sw = 0.1 * speed_20ft
    su = sw / f ** 0.4
    Lw = h * FT
    Lu = h / f ** 1.2 * FT
    return np.array([su, su, sw]), np.array([Lu, Lu, Lw])


def dryden_filters(sigma, L, V: float, dt: float):
    """The three discrete filters (b, a) of u, v, w at period ``dt`` (bilinear transform)."""
    out = []
    for i in range(3):
        T = L[i] / V
        if i == 0:
            num = [sigma[i] * math.sqrt(2.0 * L[i] / (math.pi * V))]
            den = [T, 1.0]
        else:
            k = sigma[i] * math.sqrt(L[i] / (math.pi * V))
            num = [k * math.sqrt(3.0) * T, k]
            den = [T * T, 2.0 * T, 1.0]
        b, a, _ = signal.cont2discrete((num, den), dt, method='bilinear')
        out.append((np.ravel(b), np.ravel(a)))
    return out


class DrydenWind:
    """The wind of one run (world frame, m/s) at each control tick: ``at(k)`` (3,).

    ``mean`` (3,) is ``wind.mean``; the gusts (u, v, w) are rotated into the world frame along
    the mean wind. With ``wind.speed_20ft = 0`` the gusts are zero and nothing is drawn.
    Ticks must be asked for in order from 0 (each block of NOISE_BLOCK ticks is drawn once);
    ``reset()`` goes back to tick 0 with the same draws.
    """

    def __init__(self, cfg: Config):
        w = cfg.wind
        self.cfg = cfg
        self.dt = cfg.simulation.dt
        self.mean = np.array(w.mean, dtype=float)
        self.sigma, self.L = dryden_low_altitude(w.speed_20ft, w.altitude)
        horiz = math.hypot(self.mean[0], self.mean[1])
        self.V = max(float(np.linalg.norm(self.mean)), w.airspeed_min)
        ux, uy = (self.mean[0] / horiz, self.mean[1] / horiz) if horiz > 0 else (1.0, 0.0)
        #: columns: the world directions of u, v, w
        self.axes = np.array([[ux, -uy, 0.0], [uy, ux, 0.0], [0.0, 0.0, 1.0]])
        self.turbulent = w.speed_20ft > 0
        self.filters = dryden_filters(self.sigma, self.L, self.V, self.dt) if self.turbulent else None
        self.reset()

    def reset(self) -> None:
        self._rng = stream(self.cfg, STREAM_WIND)
        self._zi = [np.zeros(max(len(a), len(b)) - 1) for b, a in self.filters] if self.turbulent else None
        self._block = np.tile(self.mean, (NOISE_BLOCK, 1))
        self._start = 0
        self._filled = -1

    def _fill(self, start: int) -> None:
        n = NOISE_BLOCK
        white = self._rng.standard_normal((3, n)) * math.sqrt(math.pi / self.dt)
        g = np.empty((3, n))
        for i, (b, a) in enumerate(self.filters):
            g[i], self._zi[i] = signal.lfilter(b, a, white[i], zi=self._zi[i])
        self._block = self.mean[None, :] + (self.axes @ g).T
        self._start = start

    def at(self, k: int) -> np.ndarray:
        """The wind velocity (3,) of tick ``k`` (held over the tick)."""
        if not self.turbulent:
            return self.mean
        while k >= self._start + NOISE_BLOCK or self._filled < 0:
            nxt = 0 if self._filled < 0 else self._start + NOISE_BLOCK
            if k < nxt:
                raise ValueError(f"wind asked for tick {k} after tick {nxt}: ticks go in order")
            self._fill(nxt)
            self._filled = nxt
        if k < self._start:
            raise ValueError(f"wind asked for tick {k} after tick {self._start}: ticks go in order")
        return self._block[k - self._start]

    def series(self, n: int) -> np.ndarray:
        """The wind of ticks 0 .. n-1 (n, 3), drawn afresh from tick 0 (then ``reset()``)."""
        self.reset()
        if not self.turbulent:
            return np.tile(self.mean, (n, 1))
        out = np.empty((n, 3))
        for start in range(0, n, NOISE_BLOCK):
            self._fill(start)
            self._filled = start
            m = min(NOISE_BLOCK, n - start)
            out[start:start + m] = self._block[:m]
        self.reset()
        return out
