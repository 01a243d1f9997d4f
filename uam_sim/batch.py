"""Many independent runs in one call: the study engine's unit of work (no ROS, no files).

A run is a :class:`RunSpec`: case, controller, disturbance seed, a gain profile and dotted
config overrides (any key of ``config/uam.yaml``, for example
``("disturbance.force_amplitude", (2.0, 2.0))``). :func:`run_many` runs a list of them and
returns, per run, a plain dict of metrics (:func:`run_metrics`) and a status. Inputs and
outputs are small, picklable and hashable, so a Dask task can take a batch of specs and the
study can cache each result under a hash of its spec.

A run that diverges (a non-finite state or command) or that is refused by the configuration
is returned with ``status = "failed"`` and its reason; it never raises.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Iterable, Sequence

import numpy as np

from uam_control import metrics
from uam_control.config import ConfigError, load_config

STATUS_OK = "ok"
STATUS_FAILED = "failed"


def _freeze(v: Any) -> Any:
    if isinstance(v, (list, tuple, np.ndarray)):
        return tuple(_freeze(x) for x in v)
    if isinstance(v, np.generic):
        return v.item()
    return v


@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run.

    Attributes
    ----------
    case : 'case1' or 'case2'
    controller : 'fontsm_dob', 'fontsm' or 'pd_leso'
    seed : int >= 0, the disturbance realisation (``disturbance.seed``); the sensing noise of
        a run is seeded from it as well.
    profile : gain profile laid over the defaults ('tuned', 'paper', or a params-file path).
    overrides : ((dotted key, value), ...), applied last (tuples, so the spec is hashable).
    duration : s, overrides the case duration when given.
    """

    case: str
    controller: str
    seed: int
    profile: str = "tuned"
    overrides: tuple = field(default_factory=tuple)
    duration: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "overrides", tuple((str(k), _freeze(v)) for k, v in self.overrides))
        object.__setattr__(self, "seed", int(self.seed))

    def config(self):
        """The validated Config of this run (ConfigError on a bad value)."""
        from uam_control.config import PROFILES
        over = dict(self.overrides)
        over["disturbance.seed"] = self.seed
        if self.profile in PROFILES:
            return load_config(profile=self.profile, overrides=over)
        return load_config(self.profile, profile=None, overrides=over)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["overrides"] = [list(kv) for kv in self.overrides]
        return d


def run_metrics(result, cfg) -> dict[str, float]:
    """The study's metrics of one run (floats; SI units).

    rmse_x, rmse_z, std_x, std_z : m, of the inner-loop tracking error Xr - X (figs. 15-16);
    u_tv_x, u_tv_z : N, total variation of the Cartesian control force u over the run;
    fe_peak : N, the largest contact-force magnitude |F_e|;
    fe_err_peak_x, fe_err_peak_z : N, peak deviation of the contact force from the force the
        desired impedance assigns to the achieved motion, K_x (X_d - X) + B_x (Xd_d - Xd)
        (the static and damping part of eq. 12 evaluated on the achieved state);
    sat_frac : the largest per-joint share of ticks with |tau| >= 0.95 tau_max.
    """
    e = result.Xr - result.X
    out = {
        "rmse_x": float(metrics.rmse(e)[0]), "rmse_z": float(metrics.rmse(e)[1]),
        "std_x": float(metrics.std(e)[0]), "std_z": float(metrics.std(e)[1]),
    }
    tv = metrics.total_variation(result.u)
    out["u_tv_x"], out["u_tv_z"] = float(tv[0]), float(tv[1])
    out["fe_peak"] = float(np.max(np.hypot(result.F_e[:, 0], result.F_e[:, 1])))
    imp = cfg.impedance
    dt = result.dt
    Xd_dot = np.gradient(result.Xd, dt, axis=0)
    f_imp = np.asarray(imp.stiffness) * (result.Xd - result.X) + np.asarray(imp.damping) * (Xd_dot - result.Xdot)
    ferr = np.max(np.abs(result.F_e - f_imp), axis=0)
    out["fe_err_peak_x"], out["fe_err_peak_z"] = float(ferr[0]), float(ferr[1])
    out["sat_frac"] = float(np.max(metrics.saturation_fraction(result.tau, cfg.transmission.torque_limit)))
    return out


def run_one(spec: RunSpec) -> dict:
    """Run one spec; returns ``{"spec": spec.as_dict(), "status", "reason", "metrics", "wall"}``."""
    import time

    from uam_sim.simulate import simulate
    t0 = time.perf_counter()
    out = {"spec": spec.as_dict(), "status": STATUS_OK, "reason": "", "metrics": {}}
    try:
        cfg = spec.config()
        res = simulate(cfg, case=spec.case, controller=spec.controller, duration=spec.duration)
        m = run_metrics(res, cfg)
        if not all(math.isfinite(v) for v in m.values()):
            raise FloatingPointError("a metric is not finite")
        out["metrics"] = m
    except (ConfigError, ValueError, FloatingPointError) as exc:
        out["status"] = STATUS_FAILED
        out["reason"] = f"{type(exc).__name__}: {exc}"
    out["wall"] = time.perf_counter() - t0
    return out


def run_many(specs: Iterable[RunSpec] | Sequence[RunSpec]) -> list[dict]:
    """Run every spec in order, in this process; one result dict per spec (see :func:`run_one`)."""
    return [run_one(s) for s in specs]
