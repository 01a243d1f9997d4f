"""Seeded lumped disturbance (the paper's Fig. 4 "random function").

Two signals, each a sum of sinusoids with random frequencies, phases and weights drawn once
from ``numpy.random.default_rng(seed)``:

* ``force(t)``: a force [x, z] (N) acting on the gripper (wind, rotor downwash, unmodelled
  contact effects);
* ``base_accel(t)``: the acceleration [x, z] (m/s^2) of the hovering quadrotor. In the body
  frame it acts on every link like a change of gravity, ``g_eff = g - base_accel``.

The realisation is a deterministic, smooth function of time, so RK4 stages can evaluate it
anywhere and every controller sees the same disturbance for the same seed.
"""
from __future__ import annotations

import numpy as np

from uam_control.config import DisturbanceParams


class Disturbance:
    """A fixed realisation of the lumped disturbance.

    Each of the four channels (force x, force z, base acceleration x, z) is
    ``sum_j w_j sin(2 pi f_j t + p_j)`` with ``f_j`` log-uniform in
    [frequency_min, frequency_max], ``p_j`` uniform, ``w_j`` uniform in [0.2, 1] and then
    scaled so that the channel's RMS over a long time equals the configured amplitude
    (RMS of a sum of incommensurate sinusoids = sqrt(sum w_j^2 / 2)).
    """

    def __init__(self, params: DisturbanceParams):
        self.params = params
        rng = np.random.default_rng(params.seed)
        n = params.components
        lo, hi = np.log(params.frequency_min), np.log(params.frequency_max)
        self.freq = np.exp(rng.uniform(lo, hi, size=(4, n)))          # Hz
        self.phase = rng.uniform(0.0, 2 * np.pi, size=(4, n))
        w = rng.uniform(0.2, 1.0, size=(4, n))
        rms = np.sqrt(0.5 * np.sum(w ** 2, axis=1))
        target = np.array(list(params.force_amplitude) + list(params.base_accel_amplitude))
        self.weight = w * (target / rms)[:, None]
        self._omega = 2 * np.pi * self.freq

    @property
    def omega(self) -> np.ndarray:
        """Angular frequencies 2 pi f (rad/s) of the components, (4, n)."""
        return self._omega

    def evaluate(self, t: float) -> np.ndarray:
        """(4,): [F_x, F_z, a_x, a_z] at time t."""
        return np.sum(self.weight * np.sin(self._omega * t + self.phase), axis=1)

    def force(self, t: float) -> np.ndarray:
        return self.evaluate(t)[:2]

    def base_accel(self, t: float) -> np.ndarray:
        return self.evaluate(t)[2:]

    def series(self, t: np.ndarray) -> np.ndarray:
        """(N, 4) for an array of times."""
        t = np.asarray(t, dtype=float)
        arg = self._omega[None] * t[:, None, None] + self.phase[None]
        return np.sum(self.weight[None] * np.sin(arg), axis=2)
