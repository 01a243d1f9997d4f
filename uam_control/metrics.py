"""Performance metrics of one closed-loop run, as pure functions on numpy arrays.

Every function takes arrays with the time axis first and one column per axis
(or joint) and reduces over time: an input of shape ``(N,)`` gives a 0-d
result, ``(N, k)`` gives ``(k,)``. Inputs are validated: wrong shapes,
mismatched lengths, empty series and NaN or infinite samples raise
``ValueError``. No ROS, no plotting.

The paper (Ding et al., Fractal Fract. 2024, 8, 579, section 4.2, figures
15-16) compares the controllers by the STD and RMSE of the tracking error;
:data:`PAPER_CASE2_REDUCTIONS` holds its relative numbers and
:func:`reduction_table` computes ours for the same entries.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from uam_control import registry

__all__ = [
    "rmse", "std", "iae", "max_abs",
    "overshoot", "settling_time", "rise_time",
    "total_variation", "total_variation_rate", "saturation_fraction",
    "reduction_percent", "case_metrics",
    "PAPER_CASE2_REDUCTIONS", "CONTROLLERS", "reduction_table",
    "format_reduction_markdown", "metrics_markdown",
]

#: Task-space axis names of the 2-column Cartesian signals.
TASK_AXES = ("x", "z")
#: The paper's comparison (FONTSM-DOB against its two baselines), in the order it lists them:
#: the controllers of its reduction table (:func:`reduction_table`). Every other place that
#: names controllers asks the registry (uam_control.registry).
CONTROLLERS = ("fontsm_dob", "pd_leso", "fontsm")


class _Labels(Mapping):
    """``CONTROLLER_LABELS[name]``: the registry's label of every registered controller."""

    def __getitem__(self, name):
        if name not in registry.names():
            raise KeyError(name)
        return registry.label(name)

    def get(self, name, default=None):
        return registry.label(name) if name in registry.names() else default

    def __iter__(self):
        return iter(registry.names())

    def __len__(self):
        return len(registry.names())


CONTROLLER_LABELS = _Labels()

# --------------------------------------------------------------------------- validation


def _series(a: Any, name: str) -> np.ndarray:
    """``a`` as a float array (N,) or (N, k) with N >= 1, all finite."""
    arr = np.asarray(a, dtype=float)
    if arr.ndim not in (1, 2):
        raise ValueError(f"{name} must be 1-D (N,) or 2-D (N, k), got shape {arr.shape}")
    if arr.shape[0] == 0:
        raise ValueError(f"{name} is empty (no samples)")
    if arr.ndim == 2 and arr.shape[1] == 0:
        raise ValueError(f"{name} has no columns, shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def _time(t: Any, n: int, name: str = "t") -> np.ndarray:
    """``t`` as a strictly increasing finite (n,) array."""
    arr = np.asarray(t, dtype=float)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D (N,), got shape {arr.shape}")
    if arr.shape[0] != n:
        raise ValueError(f"{name} has {arr.shape[0]} samples, the signal has {n}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    if n > 1 and not np.all(np.diff(arr) > 0):
        raise ValueError(f"{name} must be strictly increasing")
    return arr


def _per_axis(v: Any, y: np.ndarray, name: str) -> np.ndarray:
    """Broadcast a scalar or per-axis value to the axis shape ``y.shape[1:]``."""
    arr = np.asarray(v, dtype=float)
    try:
        arr = np.broadcast_to(arr, y.shape[1:])
    except ValueError:
        raise ValueError(
            f"{name} must be a scalar or have shape {y.shape[1:]}, got {arr.shape}"
        ) from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr.astype(float)


# --------------------------------------------------------------------------- error statistics


def rmse(e: Any) -> np.ndarray:
    """Root mean square of an error signal per axis.

    Parameters
    ----------
    e : (N,) or (N, k) array
        Error samples (e.g. m), time axis first.

    Returns
    -------
    (k,) array (0-d for 1-D input)
        ``sqrt(mean(e**2))`` per axis, same unit as ``e``.
    """
    e = _series(e, "e")
    return np.sqrt(np.mean(e * e, axis=0))


def std(e: Any) -> np.ndarray:
    """Population standard deviation of an error signal per axis.

    Parameters
    ----------
    e : (N,) or (N, k) array
        Error samples, time axis first.

    Returns
    -------
    (k,) array
        ``sqrt(mean((e - mean(e))**2))``, same unit as ``e``.

    Notes
    -----
    ``ddof=0`` (population), not the sample estimator: the paper's "STD of the
    tracking error" describes the recorded signal itself, and with ddof=0 the
    identity ``rmse**2 = std**2 + mean**2`` holds exactly. At 1 kHz over 5 s
    (N = 5001) the two conventions differ by 1e-4 relative.
    """
    e = _series(e, "e")
    return np.std(e, axis=0, ddof=0)


def iae(t: Any, e: Any) -> np.ndarray:
    """Integral of the absolute error, by the trapezoid rule.

    Parameters
    ----------
    t : (N,) s
        Strictly increasing sample times.
    e : (N,) or (N, k) array
        Error samples.

    Returns
    -------
    (k,) array
        ``integral |e| dt`` (unit of ``e`` times s); 0 for a single sample.

    Notes
    -----
    The trapezoid is applied to ``|e|`` sample by sample, so an interval in
    which ``e`` changes sign is slightly over-estimated (by at most
    ``dt * max|e| / 2`` per sign change).
    """
    e = _series(e, "e")
    t = _time(t, e.shape[0])
    a = np.abs(e)
    if e.shape[0] < 2:
        return np.zeros(e.shape[1:])
    dt = np.diff(t).reshape((-1,) + (1,) * (e.ndim - 1))
    return np.sum(0.5 * (a[1:] + a[:-1]) * dt, axis=0)


def max_abs(e: Any) -> np.ndarray:
    """Largest absolute value per axis.

    Parameters
    ----------
    e : (N,) or (N, k) array

    Returns
    -------
    (k,) array
        ``max |e|`` over time.
    """
    e = _series(e, "e")
    return np.max(np.abs(e), axis=0)


# --------------------------------------------------------------------------- step response


def overshoot(t: Any, y: Any, y0: Any, y_final: Any) -> np.ndarray:
    """Percent overshoot of a step response per axis.

    Parameters
    ----------
    t : (N,) s
        Sample times (validated only; overshoot does not depend on timing).
    y : (N,) or (N, k) array
        Response.
    y0, y_final : scalar or (k,)
        Start and target value of the step.

    Returns
    -------
    (k,) array, percent
        ``100 * max(0, max_t sign(step) * (y - y_final)) / |step|`` with
        ``step = y_final - y0``: how far the response passes the target in the
        direction of the step. 0 when it never passes it.

    Notes
    -----
    For a zero step (``y_final == y0``) overshoot is undefined; the function
    returns 0 for that axis rather than NaN or inf (use :func:`max_abs` of
    ``y - y_final`` for the excursion of a regulation problem).
    """
    y = _series(y, "y")
    _time(t, y.shape[0])
    y0 = _per_axis(y0, y, "y0")
    yf = _per_axis(y_final, y, "y_final")
    step = yf - y0
    direction = np.sign(step)
    peak = np.max(direction * (y - yf), axis=0)
    mag = np.abs(step)
    safe = np.where(mag > 0, mag, 1.0)
    return np.where(mag > 0, 100.0 * np.maximum(peak, 0.0) / safe, 0.0)


def settling_time(t: Any, y: Any, y_final: Any, band: float = 0.02, y0: Any = None) -> np.ndarray:
    """Time after which the response stays within a band around its target.

    Parameters
    ----------
    t : (N,) s
        Strictly increasing sample times.
    y : (N,) or (N, k) array
        Response.
    y_final : scalar or (k,)
        Target value.
    band : float
        Half-width of the band. Relative to the step size ``|y_final - y0|``
        when ``y0`` is given (0.02 = the usual 2 % criterion); an absolute
        tolerance in the unit of ``y`` when ``y0`` is None.
    y0 : scalar or (k,), optional
        Initial value of the step.

    Returns
    -------
    (k,) array, s
        Settling time measured from ``t[0]``: the first instant ``t_s`` such
        that ``|y(t) - y_final| <= tol`` for every sample ``t >= t_s``. The
        crossing into the band is linearly interpolated between the last
        sample outside and the first sample inside. 0 if the response is inside
        from the start, ``inf`` if the last sample is still outside.

    Notes
    -----
    A finite value only says the response stayed inside until the end of the
    record. With ``y0`` given and a zero step the relative band has zero width,
    so only an exact match counts (use ``y0=None`` and an absolute band for a
    regulation problem).
    """
    y = _series(y, "y")
    t = _time(t, y.shape[0])
    band = float(band)
    if not np.isfinite(band) or band < 0:
        raise ValueError(f"band must be finite and >= 0, got {band}")
    yf = _per_axis(y_final, y, "y_final")
    tol = band * np.abs(yf - _per_axis(y0, y, "y0")) if y0 is not None else np.full(yf.shape, band)
    d2 = (y - yf).reshape(y.shape[0], -1)
    tol1 = np.atleast_1d(tol)
    out = np.empty(d2.shape[1])
    for j in range(d2.shape[1]):
        d = d2[:, j]
        outside = np.flatnonzero(np.abs(d) > tol1[j])
        if outside.size == 0:
            out[j] = 0.0
            continue
        k = outside[-1]
        if k == len(d) - 1:
            out[j] = np.inf
            continue
        edge = tol1[j] if d[k] > 0 else -tol1[j]  # the side of the band it crosses
        frac = (d[k] - edge) / (d[k] - d[k + 1]) if d[k] != d[k + 1] else 1.0
        out[j] = t[k] + float(np.clip(frac, 0.0, 1.0)) * (t[k + 1] - t[k]) - t[0]
    return out.reshape(yf.shape)


def _first_crossing(t: np.ndarray, p: np.ndarray, level: float) -> float:
    """Interpolated first time ``p`` reaches ``level`` (p normalised, rising), inf if never."""
    idx = np.flatnonzero(p >= level)
    if idx.size == 0:
        return np.inf
    k = idx[0]
    if k == 0:
        return float(t[0])
    frac = (level - p[k - 1]) / (p[k] - p[k - 1])
    return float(t[k - 1] + frac * (t[k] - t[k - 1]))


def rise_time(t: Any, y: Any, y0: Any, y_final: Any, lo: float = 0.1, hi: float = 0.9) -> np.ndarray:
    """Rise time of a step response, from ``lo`` to ``hi`` of the step, per axis.

    Parameters
    ----------
    t : (N,) s
        Strictly increasing sample times.
    y : (N,) or (N, k) array
        Response.
    y0, y_final : scalar or (k,)
        Start and target value of the step.
    lo, hi : float
        Fractions of the step, ``0 <= lo < hi <= 1`` (10 %-90 % by default).

    Returns
    -------
    (k,) array, s
        ``t_hi - t_lo`` where ``t_f`` is the first (linearly interpolated)
        time the normalised progress ``(y - y0) / (y_final - y0)`` reaches
        ``f``. ``inf`` if the response never reaches ``hi``; 0 for a zero step
        (nothing to rise, kept NaN-free like :func:`overshoot`).
    """
    y = _series(y, "y")
    t = _time(t, y.shape[0])
    lo, hi = float(lo), float(hi)
    if not (0.0 <= lo < hi <= 1.0):
        raise ValueError(f"need 0 <= lo < hi <= 1, got lo={lo}, hi={hi}")
    y0 = _per_axis(y0, y, "y0")
    yf = _per_axis(y_final, y, "y_final")
    step = np.atleast_1d(yf - y0)
    y2 = y.reshape(y.shape[0], -1)
    y02 = np.atleast_1d(y0)
    out = np.empty(y2.shape[1])
    for j in range(y2.shape[1]):
        if step[j] == 0:
            out[j] = 0.0
            continue
        p = (y2[:, j] - y02[j]) / step[j]
        t_hi = _first_crossing(t, p, hi)
        out[j] = np.inf if np.isinf(t_hi) else t_hi - _first_crossing(t, p, lo)
    return out.reshape(yf.shape)


# --------------------------------------------------------------------------- control effort


def total_variation(u: Any) -> np.ndarray:
    """Total variation ``sum_k |u[k+1] - u[k]|`` per axis.

    Parameters
    ----------
    u : (N,) or (N, k) array
        Control signal (e.g. N or N m).

    Returns
    -------
    (k,) array
        Same unit as ``u``; 0 for a single sample. Invariant to a constant
        offset, grows with chattering.
    """
    u = _series(u, "u")
    return np.sum(np.abs(np.diff(u, axis=0)), axis=0)


def total_variation_rate(t: Any, u: Any) -> np.ndarray:
    """Total variation per second, a chattering measure.

    Parameters
    ----------
    t : (N,) s
        Strictly increasing sample times, N >= 2.
    u : (N,) or (N, k) array

    Returns
    -------
    (k,) array
        ``total_variation(u) / (t[-1] - t[0])`` (unit of ``u`` per s). A
        sinusoid of amplitude A and frequency f gives ``4 A f``.
    """
    u = _series(u, "u")
    t = _time(t, u.shape[0])
    if u.shape[0] < 2:
        raise ValueError("total_variation_rate needs at least two samples")
    return total_variation(u) / (t[-1] - t[0])


def saturation_fraction(tau: Any, tau_max: Any, level: float = 0.95) -> np.ndarray:
    """Share of samples at or near the torque limit, per joint.

    Parameters
    ----------
    tau : (N,) or (N, k) N m
        Torque; pass the commanded torque (before the smooth saturation
        ``tau_max tanh(tau / tau_max)``, which never reaches ``tau_max``).
    tau_max : scalar or (k,) N m
        Positive limits; ``inf`` means no limit.
    level : float
        Fraction of the limit counted as saturated, ``0 < level``.

    Returns
    -------
    (k,) array in [0, 1]
        ``mean(|tau| >= level * tau_max)`` over time.
    """
    tau = _series(tau, "tau")
    lim = np.asarray(tau_max, dtype=float)
    try:
        lim = np.broadcast_to(lim, tau.shape[1:])
    except ValueError:
        raise ValueError(f"tau_max must be a scalar or have shape {tau.shape[1:]}, got {lim.shape}") from None
    if np.any(np.isnan(lim)) or np.any(lim <= 0):
        raise ValueError("tau_max must be positive (inf for no limit)")
    level = float(level)
    if not np.isfinite(level) or level <= 0:
        raise ValueError(f"level must be finite and > 0, got {level}")
    return np.mean(np.abs(tau) >= level * lim, axis=0)


def reduction_percent(ours: Any, baseline: Any) -> np.ndarray:
    """Relative reduction ``100 * (1 - ours / baseline)``, in percent.

    Parameters
    ----------
    ours, baseline : scalar or array (broadcastable)
        Non-negative metric values (e.g. RMSE) of the proposed method and of
        the baseline. Positive result = ours is lower.

    Returns
    -------
    array (0-d for scalars)
    """
    a = np.asarray(ours, dtype=float)
    b = np.asarray(baseline, dtype=float)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("reduction_percent: inputs contain NaN or infinite values")
    if np.any(b == 0):
        raise ValueError("reduction_percent: baseline is zero, the reduction is undefined")
    return 100.0 * (1.0 - a / b)


# --------------------------------------------------------------------------- one run


def _axis_dict(prefix: str, values: np.ndarray, names: Sequence[str]) -> dict[str, float]:
    v = np.atleast_1d(values)
    if len(v) != len(names):
        raise ValueError(f"{prefix}: {len(v)} columns, expected {len(names)} ({', '.join(names)})")
    return {f"{prefix}_{n}": float(x) for n, x in zip(names, v)}


def case_metrics(result: Any, *, skip: float = 0.0) -> dict[str, float]:
    """Named per-axis metrics of one run, as a flat dict of plain floats.

    Parameters
    ----------
    result : SimResult
        One run (see :mod:`uam_control.result`); Cartesian signals (N, 2) on
        axes ``[x, z]``, torques (N, 3).
    skip : float, s
        Leading time excluded from the error, effort and force statistics
        (samples with ``t < t[0] + skip`` are dropped). The step-response
        metrics always use the whole record.

    Returns
    -------
    dict[str, float]
        Keys ``<name>_x`` and ``<name>_z`` (joints ``_j1.._j3``):

        - ``rmse``, ``std``, ``iae``, ``max_abs``: tracking error
          ``e = Xr - X`` (m, m, m s, m): the error the inner loop is asked to
          remove, the paper's STD/RMSE of figures 15-16.
        - ``rmse_path``: error to the planned path ``Xd - X`` (m); includes
          the impedance compliance ``Xd - Xr`` caused by contact.
        - ``u_tv_rate`` (N/s), ``u_peak`` (N): total variation per second and
          ``max |u|`` of the Cartesian control force.
        - ``fe_rms`` (N): RMS of the contact force (its RMSE about zero,
          there is no force reference); ``fe_peak`` (N): ``max |F_e|``;
          ``fe_final`` (N): mean of ``F_e`` over the last 0.5 s of the record.
        - ``sat_frac_j1..j3``: :func:`saturation_fraction` of the commanded
          torque ``tau`` at level 0.95, only if ``result.meta['torque_limit']``
          (scalar or length 3, N m) is present.
        - case 1 (``meta['case']`` or ``result.case`` equal to ``'case1'``):
          ``overshoot`` (%), ``rise_time`` (s, 10-90 %), ``settling_time``
          (s, 2 % band) of ``X`` from ``X[0]`` toward ``Xd[-1]``; may be
          ``inf`` (not valid strict JSON: Python's json writes ``Infinity``).
        - ``duration`` (s): length of the analysed window.
    """
    skip = float(skip)
    if not np.isfinite(skip) or skip < 0:
        raise ValueError(f"skip must be finite and >= 0, got {skip}")
    t_all = _time(result.t, np.asarray(result.t).shape[0], "result.t")
    n = t_all.shape[0]
    for name in ("X", "Xd", "Xr", "u", "F_e"):
        arr = np.asarray(getattr(result, name))
        if arr.shape != (n, 2):
            raise ValueError(f"result.{name} must have shape ({n}, 2), got {arr.shape}")
    tau_all = np.asarray(result.tau)
    if tau_all.ndim != 2 or tau_all.shape[0] != n:
        raise ValueError(f"result.tau must have shape ({n}, n_joints), got {tau_all.shape}")

    keep = t_all >= t_all[0] + skip - 1e-12
    if np.count_nonzero(keep) < 2:
        raise ValueError(f"skip={skip} s leaves fewer than two samples")
    t = t_all[keep]
    X = _series(result.X, "result.X")
    Xd = _series(result.Xd, "result.Xd")
    Xr = _series(result.Xr, "result.Xr")
    e = (Xr - X)[keep]
    u = _series(result.u, "result.u")[keep]
    fe = _series(result.F_e, "result.F_e")[keep]

    out: dict[str, float] = {}
    out.update(_axis_dict("rmse", rmse(e), TASK_AXES))
    out.update(_axis_dict("std", std(e), TASK_AXES))
    out.update(_axis_dict("iae", iae(t, e), TASK_AXES))
    out.update(_axis_dict("max_abs", max_abs(e), TASK_AXES))
    out.update(_axis_dict("rmse_path", rmse((Xd - X)[keep]), TASK_AXES))
    out.update(_axis_dict("u_tv_rate", total_variation_rate(t, u), TASK_AXES))
    out.update(_axis_dict("u_peak", max_abs(u), TASK_AXES))
    out.update(_axis_dict("fe_rms", rmse(fe), TASK_AXES))
    out.update(_axis_dict("fe_peak", max_abs(fe), TASK_AXES))
    tail = t >= t[-1] - 0.5 - 1e-12
    out.update(_axis_dict("fe_final", np.mean(fe[tail], axis=0), TASK_AXES))

    limit = result.meta.get("torque_limit") if result.meta else None
    if limit is not None:
        tau = _series(tau_all, "result.tau")[keep]
        joints = tuple(f"j{i + 1}" for i in range(tau.shape[1]))
        out.update(_axis_dict("sat_frac", saturation_fraction(tau, limit), joints))

    case = (result.meta or {}).get("case", getattr(result, "case", None))
    if case == "case1":
        target = Xd[-1]
        out.update(_axis_dict("overshoot", overshoot(t_all, X, X[0], target), TASK_AXES))
        out.update(_axis_dict("rise_time", rise_time(t_all, X, X[0], target), TASK_AXES))
        out.update(_axis_dict("settling_time", settling_time(t_all, X, target, 0.02, y0=X[0]), TASK_AXES))
    out["duration"] = float(t[-1] - t[0])
    return out


# --------------------------------------------------------------------------- paper comparison

#: Paper section 4.2 (figures 15-16): how much lower FONTSM-DOB's tracking-error
#: STD and RMSE are than each baseline's, in percent, per task axis.
#: What the single-run reduction table is not (said under it).
ONE_SEED_NOTE = ('One run per controller, one disturbance realisation: these percentages move from seed '
                 'to seed. The comparison over 100 seeds, with intervals, corrected tests and the '
                 'realistic impairments, is docs/study.md; every controller on the robustness '
                 'protocol is docs/leaderboard.md.')


PAPER_CASE2_REDUCTIONS: tuple[dict[str, Any], ...] = (
    {"axis": "x", "metric": "std", "baseline": "pd_leso", "paper_percent": 41.97},
    {"axis": "x", "metric": "std", "baseline": "fontsm", "paper_percent": 49.67},
    {"axis": "x", "metric": "rmse", "baseline": "pd_leso", "paper_percent": 59.94},
    {"axis": "x", "metric": "rmse", "baseline": "fontsm", "paper_percent": 70.36},
    {"axis": "z", "metric": "std", "baseline": "pd_leso", "paper_percent": 36.28},
    {"axis": "z", "metric": "std", "baseline": "fontsm", "paper_percent": 10.00},
    {"axis": "z", "metric": "rmse", "baseline": "pd_leso", "paper_percent": 53.19},
    {"axis": "z", "metric": "rmse", "baseline": "fontsm", "paper_percent": 32.73},
)


def reduction_table(metrics_by_controller: Mapping[str, Mapping[str, float]]) -> list[dict[str, Any]]:
    """Our counterpart of each entry of :data:`PAPER_CASE2_REDUCTIONS`.

    Parameters
    ----------
    metrics_by_controller : mapping
        ``{'fontsm_dob': m, 'pd_leso': m, 'fontsm': m}`` where each ``m`` is a
        :func:`case_metrics` dict (needs ``std_x, std_z, rmse_x, rmse_z``).

    Returns
    -------
    list of dict
        One row per paper entry, in the paper's order: ``axis``, ``metric``,
        ``baseline``, ``paper_percent``, ``ours_percent``
        (:func:`reduction_percent`), ``ours_value`` and ``baseline_value``
        (the two metric values, m) and ``difference`` (ours - paper, points).
    """
    missing = [c for c in CONTROLLERS if c not in metrics_by_controller]
    if missing:
        raise ValueError(f"reduction_table needs metrics for {', '.join(missing)}")
    rows = []
    for ref in PAPER_CASE2_REDUCTIONS:
        key = f"{ref['metric']}_{ref['axis']}"
        try:
            ours = float(metrics_by_controller["fontsm_dob"][key])
            base = float(metrics_by_controller[ref["baseline"]][key])
        except KeyError as exc:
            raise ValueError(f"reduction_table: metric {key!r} missing ({exc})") from None
        pct = float(reduction_percent(ours, base))
        rows.append(dict(ref, ours_percent=pct, ours_value=ours, baseline_value=base,
                         difference=pct - ref["paper_percent"]))
    return rows


def _md_table(header: Sequence[str], body: Iterable[Sequence[str]], align: Sequence[str]) -> str:
    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join(":---" if a == "l" else "---:" for a in align) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines) + "\n"


def format_reduction_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    """Markdown table of :func:`reduction_table` rows.

    Columns: axis, metric, baseline, paper %, ours % (two decimals).
    """
    body = [(str(r["axis"]), str(r["metric"]).upper(),
             CONTROLLER_LABELS.get(r["baseline"], str(r["baseline"])),
             f"{r['paper_percent']:.2f}", f"{r['ours_percent']:.2f}") for r in rows]
    return _md_table(("axis", "metric", "baseline", "paper %", "ours %"), body,
                     ("l", "l", "l", "r", "r"))


def metrics_markdown(metrics_by_controller: Mapping[str, Mapping[str, float]],
                     keys: Sequence[str] = ("rmse_x", "rmse_z", "std_x", "std_z")) -> str:
    """Markdown table, one row per controller, one column per metric key.

    Values with 4 significant digits; a key a controller lacks shows as ``-``.
    """
    def cell(m: Mapping[str, float], k: str) -> str:
        return f"{float(m[k]):.4g}" if k in m else "-"
    body = [(CONTROLLER_LABELS.get(c, c), *(cell(m, k) for k in keys))
            for c, m in metrics_by_controller.items()]
    return _md_table(("controller", *keys), body, ("l",) + ("r",) * len(keys))
