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
import dataclasses
from dataclasses import asdict, dataclass, field
from typing import Any, Iterable, Sequence

import numpy as np

from uam_control import base_motion, metrics
from uam_control.config import ConfigError, load_config
from uam_sim import kernels as kn
from uam_sim.plant import Plant
from uam_sim.simulate import FAILURES, result_from_record, run_kernel, setup_run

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
    engine : the plant's dynamics (uam_sim.plant.ENGINES): 'builtin' runs the compiled loop;
        'mujoco' runs :func:`uam_sim.simulate.simulate_ticks`, 'uam' (the whole aircraft)
        :func:`uam_sim.simulate.simulate_coupled` (compiled around MuJoCo, the same bits).
    """

    case: str
    controller: str
    seed: int
    profile: str = "tuned"
    overrides: tuple = field(default_factory=tuple)
    duration: float | None = None
    engine: str = "builtin"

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
        if self.engine == "builtin":      # as before the engine was a field: the same cache keys
            del d["engine"]
        return d


def run_metrics(result, cfg) -> dict[str, float]:
    """The study's metrics of one run (floats; SI units).

    rmse_x, rmse_z, std_x, std_z : m, of the inner-loop tracking error Xr - X (figs. 15-16);
    u_tv_x, u_tv_z : N, total variation of the Cartesian control force u over the run;
    fe_peak : N, the largest contact-force magnitude |F_e|;
    fe_err_peak_x, fe_err_peak_z : N, peak deviation of the contact force from the force the
        desired impedance assigns to the achieved motion, K_x (X_d - X) + B_x (Xd_d - Xd)
        (the static and damping part of eq. 12 evaluated on the achieved state);
    sat_frac : the largest per-joint share of ticks with |tau| >= 0.95 tau_max;
    err_peak_x, err_peak_z : m, the largest |Xr - X|;
    tau_tv : N m, total variation of the commanded joint torques over the run, summed over
        the joints (the benchmark's effort);
    world_rmse_x, world_rmse_z, world_err_peak : m, on the whole aircraft only (engine uam):
        the RMSE and the largest distance of the gripper's path in the world frame from the
        world's plan X_d (what the task in the environment sees: the base's motion included,
        and the compliance the impedance asks for).
    """
    e = result.Xr - result.X
    out = {
        "rmse_x": float(metrics.rmse(e)[0]), "rmse_z": float(metrics.rmse(e)[1]),
        "std_x": float(metrics.std(e)[0]), "std_z": float(metrics.std(e)[1]),
    }
    peak = metrics.max_abs(e)
    out["err_peak_x"], out["err_peak_z"] = float(peak[0]), float(peak[1])
    out["tau_tv"] = float(np.sum(metrics.total_variation(result.tau)))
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
    meta = getattr(result, "meta", None) or {}
    if "vehicle" in meta and "plan_world" in meta:
        # on the whole aircraft: the gripper in the world against the world's plan
        veh = meta["vehicle"]
        gw = base_motion.gripper_in_world(result.X, veh["position"], veh["quaternion"],
                                          base_motion.mount_vector(meta["arm_mount"]))
        ew = gw - np.asarray(meta["plan_world"])
        out["world_rmse_x"], out["world_rmse_z"] = (float(v) for v in metrics.rmse(ew))
        out["world_err_peak"] = float(np.max(np.hypot(ew[:, 0], ew[:, 1])))
    return out


#: A run whose commanded torque stays at the limit this long is a failure, not a result.
SUSTAINED_SATURATION = 0.5   # s


def _longest_saturation(tau, tau_max, dt, level=0.95) -> tuple[float, int]:
    """(longest stretch of consecutive saturated ticks in s, its joint)."""
    sat = np.abs(tau) >= level * np.asarray(tau_max)
    best, joint = 0, 0
    for j in range(sat.shape[1]):
        col = np.concatenate([[0], sat[:, j].astype(np.int8), [0]])
        d = np.diff(col)
        starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
        if starts.size:
            n = int((ends - starts).max())
            if n > best:
                best, joint = n, j
    return best * dt, joint


class _Template:
    """Everything of a run that does not depend on its seed (:func:`uam_sim.simulate.setup_run`:
    the configuration, the plan and its sampled reference, the controller and the observer,
    reset before each run)."""

    def __init__(self, spec: RunSpec):
        cfg = spec.config()
        base_motion.check_frame(cfg, spec.engine)
        self.run_setup = setup_run(cfg, spec.case, spec.controller, spec.duration)
        self.rec = None

    def run(self, spec: RunSpec) -> dict:
        rs = self.run_setup
        cfg = dataclasses.replace(rs.cfg, disturbance=dataclasses.replace(rs.cfg.disturbance, seed=spec.seed))
        if spec.engine != "builtin":
            from uam_sim.simulate import RunDiverged, simulate_coupled, simulate_ticks
            try:
                if spec.engine == "uam":
                    res = simulate_coupled(cfg, case=spec.case, controller=spec.controller,
                                           duration=spec.duration)
                else:
                    res = simulate_ticks(cfg, case=spec.case, controller=spec.controller,
                                         duration=spec.duration, engine=spec.engine)
            except (RunDiverged, FloatingPointError) as exc:
                raise _Failed(f"diverged: {exc}") from None
        else:
            plant = Plant(cfg, rs.plan.q_start)
            rs.reset()
            if self.rec is None:
                self.rec = np.zeros((rs.N, kn.REC_SIZE))
            status, tick = run_kernel(rs.ctrl, rs.obs, plant, rs.grid, self.rec)
            if status != 0:
                raise _Failed(f"diverged: {FAILURES[status]} at t = {tick * rs.dt:.3f} s")
            meta = {"case": spec.case, "controller": spec.controller, "dt": rs.dt, "seed": spec.seed,
                    "torque_limit": list(cfg.transmission.torque_limit)}
            res = result_from_record(self.rec, spec.case, spec.controller, rs.dt, meta)
        longest, joint = _longest_saturation(res.tau, cfg.transmission.torque_limit, rs.dt)
        m = run_metrics(res, cfg)
        m["saturated_longest"] = longest
        if not all(math.isfinite(v) for v in m.values()):
            raise _Failed("diverged: a metric is not finite")
        if longest >= SUSTAINED_SATURATION:
            raise _Failed(f"sustained saturation: joint {joint + 1} at its torque limit for {longest:.3f} s",
                          metrics=m)
        return m


class _Failed(Exception):
    def __init__(self, reason, metrics=None):
        super().__init__(reason)
        self.metrics = metrics or {}


def run_many(specs: Iterable[RunSpec] | Sequence[RunSpec]) -> list[dict]:
    """Run every spec, in order, in this process, on the compiled closed loop.

    Returns one dict per spec: ``{"spec": spec.as_dict(), "status": "ok" | "failed",
    "reason": str, "metrics": {...} (:func:`run_metrics`, plus ``saturated_longest`` in s),
    "wall": s}``. A configuration refused by validation, a diverged run (singular pose,
    non-finite state or command) and sustained saturation (the command at 95 % of a torque
    limit for :data:`SUSTAINED_SATURATION` s or longer) are ``failed`` with their reason
    (the metrics of a saturated run are kept); nothing raises. Specs that differ only in
    their seed share their set-up (configuration, plan, reference), computed once.
    """
    import time
    templates: dict = {}
    out = []
    for spec in specs:
        t0 = time.perf_counter()
        res = {"spec": spec.as_dict(), "status": STATUS_OK, "reason": "", "metrics": {}}
        key = (spec.profile, spec.overrides, spec.case, spec.controller, spec.duration, spec.engine)
        try:
            tpl = templates.get(key)
            if tpl is None:
                tpl = templates[key] = _Template(spec)
            res["metrics"] = tpl.run(spec)
        except _Failed as exc:
            res.update(status=STATUS_FAILED, reason=str(exc), metrics=exc.metrics)
        except (ConfigError, ValueError) as exc:
            res.update(status=STATUS_FAILED, reason=f"{type(exc).__name__}: {exc}")
        res["wall"] = time.perf_counter() - t0
        out.append(res)
    return out


def run_one(spec: RunSpec) -> dict:
    """:func:`run_many` of one spec."""
    return run_many([spec])[0]
