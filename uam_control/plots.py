"""The paper's figures (Ding et al. 2024, figures 3-20) drawn from SimResults.

Figures are built as :class:`matplotlib.figure.Figure` objects without pyplot
(no global figure state, nothing to leak between calls) and written as PNG.
The Agg backend is selected at import unless pyplot is already in use (then
the caller's backend is left alone: switching it would close their figures).

Axes convention: body frame, x forward, z down. Plots of the x-z plane invert
the z axis so that down is drawn down.
"""
from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

if "matplotlib.pyplot" not in sys.modules:
    matplotlib.use("Agg")

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from . import metrics, registry

__all__ = [
    "COLORS", "LABELS", "DPI", "controller_style",
    "plot_workspace", "plot_disturbance", "make_case_figures", "plot_case",
    "save_figure",
]

DPI = 120
#: One colour per controller, the same in every figure (the registry's: uam_control.registry).
COLORS = {n: registry.color(n) for n in registry.names()}
LABELS = dict(metrics.CONTROLLER_LABELS)
_EXTRA_COLORS = ("#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")
_ORDER = tuple(metrics.CONTROLLERS) + tuple(n for n in registry.names() if n not in metrics.CONTROLLERS)
_FIGSIZE = (6.4, 4.0)
_AXES = ("x", "z")

# Figure numbers of the paper per case and quantity.
_FIG_NUMBERS = {
    "case1": {"x": 5, "z": 6, "ux": 7, "uz": 8, "fex": 9, "fez": 10},
    "case2": {"joints": 11, "path": 12, "x": 13, "z": 14, "std": 15, "rmse": 16,
              "ux": 17, "uz": 18, "fex": 19, "fez": 20},
}


def controller_style(name: str, index: int = 0) -> dict[str, Any]:
    """Colour and legend label of a controller (unknown names get spare colours)."""
    color = COLORS.get(name, _EXTRA_COLORS[index % len(_EXTRA_COLORS)])
    return {"color": color, "label": LABELS.get(name, name)}


def _ordered(results: Mapping[str, Any]) -> list[tuple[str, Any]]:
    """Results in the paper's controller order, unknown controllers after."""
    if not results:
        raise ValueError("no results to plot")
    known = [(k, results[k]) for k in _ORDER if k in results]
    return known + [(k, v) for k, v in results.items() if k not in _ORDER]


def save_figure(fig: Figure, out: str | Path, dpi: int = DPI) -> Path:
    """Write ``fig`` as PNG (parent folders created) and return the path."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi, format="png")
    return out


def _finite_2col(a: Any, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] == 0:
        raise ValueError(f"{name} must have shape (M, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


# --------------------------------------------------------------------------- figure 3, 4


def plot_workspace(points: Any, out: str | Path, *, path: Any = None, targets: Any = None,
                   base: Any = None) -> Path:
    """Monte Carlo workspace of the end effector in the x-z plane (figure 3).

    Parameters
    ----------
    points : (M, 2) m
        End-effector positions ``[x, z]`` for random joint angles.
    out : path
        PNG file to write.
    path : (K, 2) m, optional
        A planned end-effector path (case 2) drawn as a line.
    targets : (T, 2) m, optional
        Target points (e.g. the case 1 step and the case 2 start and end).
    base : (2,) m, optional
        Position of the arm base (joint 1) in the body frame.

    Returns
    -------
    Path
        The file written. The z axis is inverted (z down is drawn down) and
        the aspect ratio is equal.
    """
    pts = _finite_2col(points, "points")
    fig = Figure(figsize=(5.6, 5.0))
    ax = fig.add_subplot()
    ax.scatter(pts[:, 0], pts[:, 1], s=4, color="0.45", alpha=0.6, lw=0,
               label=f"Monte Carlo samples ({len(pts)})")
    if path is not None:
        p = _finite_2col(path, "path")
        ax.plot(p[:, 0], p[:, 1], color="k", lw=2, label="planned path")
    if targets is not None:
        tg = _finite_2col(targets, "targets")
        ax.plot(tg[:, 0], tg[:, 1], ls="none", marker="*", ms=12, color="#ff7f0e", mec="k",
                label="targets")
    if base is not None:
        b = np.asarray(base, dtype=float).reshape(-1)
        if b.shape != (2,) or not np.all(np.isfinite(b)):
            raise ValueError(f"base must be a finite (2,) point, got {np.asarray(base).shape}")
        ax.plot(b[0], b[1], ls="none", marker="s", ms=8, color="k", label="arm base")
    ax.set_aspect("equal", adjustable="datalim")
    ax.invert_yaxis()
    ax.set_xlabel("x (forward) [m]")
    ax.set_ylabel("z (down) [m]")
    ax.set_title("Workspace of the aerial manipulator (Monte Carlo)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return save_figure(fig, out)


def plot_disturbance(result: Any, out: str | Path) -> Path:
    """Lumped disturbance forces applied at the gripper (figure 4).

    Parameters
    ----------
    result : SimResult
        Uses ``t`` (N,) s and ``disturbance`` (N, 2) N.
    out : path
        PNG file to write.

    Returns
    -------
    Path
    """
    t = np.asarray(result.t, dtype=float)
    d = np.asarray(result.disturbance, dtype=float)
    if d.shape != (len(t), 2):
        raise ValueError(f"result.disturbance must have shape ({len(t)}, 2), got {d.shape}")
    fig = Figure(figsize=(6.4, 4.8))
    axs = fig.subplots(2, 1, sharex=True)
    for i, (ax, name) in enumerate(zip(axs, _AXES)):
        ax.plot(t, d[:, i], color="k", lw=0.8, label=f"$d_{name}$")
        ax.set_ylabel(f"$d_{name}$ [N]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axs[-1].set_xlabel("t [s]")
    axs[0].set_title("Lumped disturbances")
    fig.tight_layout()
    return save_figure(fig, out)


# --------------------------------------------------------------------------- insets


def _window_values(lines: Sequence[tuple[np.ndarray, np.ndarray]], t0: float, t1: float) -> np.ndarray:
    vals = [y[(t >= t0) & (t <= t1)] for t, y in lines]
    vals = [v for v in vals if v.size]
    return np.concatenate(vals) if vals else np.empty(0)


_CORNERS = {"lower right": (0.55, 0.08), "upper right": (0.55, 0.56),
            "lower left": (0.10, 0.08), "upper left": (0.10, 0.56)}
_INSET_W, _INSET_H = 0.42, 0.36


def _corner_ranking(ax, lines: Sequence[dict[str, Any]]) -> list[str]:
    """Corners of ``ax`` sorted by how few plotted points an inset box there would cover."""
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    pts = []
    for ln in lines:
        t, y = ln["t"], ln["y"]
        step = max(1, len(t) // 400)
        pts.append(np.column_stack([(t[::step] - x0) / (x1 - x0), (y[::step] - y0) / (y1 - y0)]))
    pts = np.concatenate(pts)

    def crowd(c: str) -> int:
        cx, cy = _CORNERS[c]
        inside = ((pts[:, 0] >= cx) & (pts[:, 0] <= cx + _INSET_W)
                  & (pts[:, 1] >= cy) & (pts[:, 1] <= cy + _INSET_H))
        return int(np.count_nonzero(inside))

    return sorted(_CORNERS, key=crowd)


def _add_inset(ax, lines: Sequence[dict[str, Any]], t0: float, t1: float,
               min_zoom: float = 1.0, around: tuple[float, float] | None = None) -> str | None:
    """Zoomed copy of ``lines`` on ``[t0, t1]`` in the emptiest corner of ``ax``.

    ``lines`` are dicts with ``t``, ``y`` and plot keyword arguments. The
    vertical range fits the data in the window, or only the data within
    ``around = (centre, half_width)`` when given (a view of the approach to a
    final value). Returns the corner used, or None (no inset) when the zoom
    would not be informative: fewer than 5 samples, flat data, or a vertical
    magnification below ``min_zoom``.
    """
    data = [(ln["t"], ln["y"]) for ln in lines]
    win = _window_values(data, t0, t1)
    if around is not None:
        win = win[np.abs(win - around[0]) <= around[1]]
    full = np.concatenate([y for _, y in data])
    if win.size < 5:
        return None
    lo, hi = float(win.min()), float(win.max())
    span_full = float(full.max() - full.min())
    span = hi - lo
    if span <= 1e-12 * max(1.0, abs(hi)) or span_full <= 0 or span_full / span < min_zoom:
        return None
    pad = 0.08 * span
    corner = _corner_ranking(ax, lines)[0]
    ins = ax.inset_axes([*_CORNERS[corner], _INSET_W, _INSET_H])
    for ln in lines:
        kw = {k: v for k, v in ln.items() if k not in ("t", "y", "label", "gid")}
        ins.plot(ln["t"], ln["y"], **kw)
    ins.set_xlim(t0, t1)
    ins.set_ylim(lo - pad, hi + pad)
    ins.tick_params(labelsize=6)
    ins.grid(True, alpha=0.3)
    ins.set_gid("inset")
    ax.indicate_inset_zoom(ins, edgecolor="0.4")
    return corner


def _legend(fig: Figure, ax, handles: list | None = None, labels: list | None = None) -> None:
    """One legend row below the axes, so it never hides data or the inset."""
    if handles is None:
        handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=min(len(handles), 5), fontsize=7,
               frameon=False)


def _settle_window(t: np.ndarray, ys: Sequence[np.ndarray], y0: float, yf: float) -> tuple[float, float]:
    """Time window of the approach to the final value of a step response.

    From 5 % of the run before the first response enters the +/-10 % band of
    the step, to 25 % of the run after the last one does (or the end).
    """
    dur = t[-1] - t[0]
    step = abs(yf - y0)
    enters = []
    for y in ys:
        inside = np.flatnonzero(np.abs(y - yf) <= 0.1 * step) if step > 0 else np.empty(0, int)
        if inside.size:
            enters.append(t[inside[0]])
    if not enters:
        return t[0] + 0.6 * dur, t[-1]
    a = max(t[0], min(enters) - 0.05 * dur)
    return a, min(t[-1], max(enters) + 0.25 * dur)


# --------------------------------------------------------------------------- case figures


def _fig_name(case: str, key: str) -> str:
    if case == "hover":  # not the paper's: no figure numbers
        return f"{case}_{key}"
    nums = _FIG_NUMBERS.get(case, _FIG_NUMBERS["case1"])
    if key not in nums:  # a case-2-only figure asked for another case
        nums = _FIG_NUMBERS["case2"]
    return f"{case}_fig{nums[key]:02d}_{key}"


def _check(result: Any, name: str) -> None:
    t = np.asarray(result.t)
    n = len(t)
    for f in ("X", "Xd", "Xr", "u", "F_e"):
        a = np.asarray(getattr(result, f))
        if a.shape != (n, 2):
            raise ValueError(f"{name}: result.{f} must have shape ({n}, 2), got {a.shape}")


def _response_figure(items, case: str, i: int) -> Figure:
    ax_name = _AXES[i]
    fig = Figure(figsize=_FIGSIZE, layout="constrained")
    ax = fig.add_subplot()
    first = items[0][1]
    t_ref = np.asarray(first.t)
    xd = np.asarray(first.Xd)[:, i]
    lines = [dict(t=t_ref, y=xd, color="k", ls="--", lw=1.2, label="$X_d$ (planned)")]
    for j, (name, r) in enumerate(items):
        st = controller_style(name, j)
        lines.append(dict(t=np.asarray(r.t), y=np.asarray(r.Xr)[:, i], color=st["color"],
                          ls=":", lw=1.0, label="_nolegend_", gid=f"{name}:Xr"))
        lines.append(dict(t=np.asarray(r.t), y=np.asarray(r.X)[:, i], color=st["color"],
                          lw=1.4, label=st["label"], gid=f"{name}:X"))
    for ln in lines:
        ax.plot(ln["t"], ln["y"], **{k: v for k, v in ln.items() if k not in ("t", "y")})
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"$x_{{e{ax_name}}}$ [m]")
    ax.set_title(f"Response of $x_{{e{ax_name}}}$ ({case})")
    ax.grid(True, alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    handles.append(Line2D([], [], color="0.3", ls=":", lw=1.0))
    labels.append("$X_r$ (impedance ref., dotted)")
    if case in ("case2", "hover"):
        dur = t_ref[-1] - t_ref[0]
        if _add_inset(ax, lines, t_ref[0], t_ref[0] + 0.15 * dur, min_zoom=2.0) is None:
            _add_inset(ax, lines, t_ref[-1] - 0.25 * dur, t_ref[-1], min_zoom=2.0)
    else:
        y0, yf = float(np.asarray(first.X)[0, i]), float(xd[-1])
        a, b = _settle_window(t_ref, [np.asarray(r.X)[:, i] for _, r in items], y0, yf)
        _add_inset(ax, lines, a, b, min_zoom=2.0, around=(yf, 0.1 * abs(yf - y0)))
    if case == "hover":  # micrometres about the start point: plain tick labels, no offset
        for a in [ax, *ax.child_axes]:   # the inset too
            a.ticklabel_format(axis="y", useOffset=False)
    _legend(fig, ax, handles, labels)
    return fig


def _signal_figure(items, case: str, field: str, i: int, ylabel: str, title: str) -> Figure:
    fig = Figure(figsize=_FIGSIZE, layout="constrained")
    ax = fig.add_subplot()
    lines = []
    for j, (name, r) in enumerate(items):
        st = controller_style(name, j)
        lines.append(dict(t=np.asarray(r.t), y=np.asarray(getattr(r, field))[:, i],
                          color=st["color"], lw=1.0, label=st["label"], gid=f"{name}:{field}"))
    for ln in lines:
        ax.plot(ln["t"], ln["y"], **{k: v for k, v in ln.items() if k not in ("t", "y")})
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(f"{title} ({case})")
    ax.grid(True, alpha=0.3)
    t = lines[0]["t"]
    _add_inset(ax, lines, t[0], t[0] + 0.15 * (t[-1] - t[0]))
    _legend(fig, ax)
    return fig


def _joint_figure(result: Any) -> Figure:
    t = np.asarray(result.t, dtype=float)
    q = np.asarray(result.q_ref, dtype=float)
    if q.ndim != 2 or q.shape[0] != len(t) or len(t) < 3:
        raise ValueError(f"result.q_ref must have shape ({len(t)}, n_joints), N >= 3, got {q.shape}")
    qd = np.gradient(q, t, axis=0, edge_order=2)
    qdd = np.gradient(qd, t, axis=0, edge_order=2)
    fig = Figure(figsize=(6.4, 6.4))
    axs = fig.subplots(3, 1, sharex=True)
    colors = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd")
    for ax, data, lab in zip(axs, (q, qd, qdd), ("q [rad]", r"$\dot q$ [rad/s]", r"$\ddot q$ [rad/s$^2$]")):
        for k in range(q.shape[1]):
            ax.plot(t, data[:, k], color=colors[k % len(colors)], lw=1.2, label=f"joint {k + 1}")
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.3)
    axs[0].legend(loc="best", fontsize=7)
    axs[0].set_title("Planned joint trajectory (quintic)")
    axs[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def _path_figure(items, case: str) -> Figure:
    fig = Figure(figsize=(5.6, 5.0))
    ax = fig.add_subplot()
    xd = np.asarray(items[0][1].Xd)
    ax.plot(xd[:, 0], xd[:, 1], color="k", ls="--", lw=1.2, label="$X_d$ (planned)")
    ax.plot(xd[0, 0], xd[0, 1], ls="none", marker="o", color="k", label="start")
    ax.plot(xd[-1, 0], xd[-1, 1], ls="none", marker="*", ms=11, color="k", label="end")
    for j, (name, r) in enumerate(items):
        st = controller_style(name, j)
        X = np.asarray(r.X)
        ax.plot(X[:, 0], X[:, 1], color=st["color"], lw=1.2, label=st["label"], gid=f"{name}:path")
    ax.set_aspect("equal", adjustable="datalim")
    ax.invert_yaxis()
    ax.set_xlabel("x (forward) [m]")
    ax.set_ylabel("z (down) [m]")
    ax.set_title(f"End-effector trajectory in the x-z plane ({case})")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=7)
    fig.tight_layout()
    return fig


def _bar_figure(items, case: str, which: str) -> Figure:
    fn = {"std": metrics.std, "rmse": metrics.rmse}[which]
    fig = Figure(figsize=_FIGSIZE)
    ax = fig.add_subplot()
    n = len(items)
    width = 0.8 / n
    groups = np.arange(len(_AXES))
    for j, (name, r) in enumerate(items):
        st = controller_style(name, j)
        vals = np.asarray(fn(np.asarray(r.Xr) - np.asarray(r.X))) * 1e3  # mm
        bars = ax.bar(groups + (j - (n - 1) / 2) * width, vals, width, color=st["color"],
                      label=st["label"], gid=f"{name}:{which}")
        ax.bar_label(bars, fmt="%.3g", fontsize=7)
    ax.set_xticks(groups, [f"{a} axis" for a in _AXES])
    ax.set_ylabel(f"{which.upper()} of $X_r - X$ [mm]")
    ax.set_title(f"{which.upper()} of the tracking error ({case})")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(loc="best", fontsize=7)
    fig.tight_layout()
    return fig


def make_case_figures(results: Mapping[str, Any], case: str) -> dict[str, Figure]:
    """Build the figures of one case, all given controllers overlaid.

    Parameters
    ----------
    results : mapping controller -> SimResult
        Any subset of ``fontsm_dob``, ``pd_leso``, ``fontsm`` (other names are
        drawn too, with spare colours). Cartesian signals (N, 2) on ``[x, z]``.
    case : str
        ``'case1'`` (figures 5-10) or ``'case2'`` (figures 11-20); ``'hover'``
        gets case 2's set but the joint and path figures, named without a
        paper figure number (``hover_x``); other names get the case 1 set.

    Returns
    -------
    dict[str, Figure]
        File stem (e.g. ``'case1_fig05_x'``) -> figure, in figure order.
        Lines of controller data carry ``gid='<controller>:<field>'`` and the
        legend label of the controller. ``Xd`` is taken from the first result.

    Notes
    -----
    Insets: step responses (case 1) zoom on the approach to the final value
    (the +/-10 % band of the step, from 5 % of the run before the first
    controller enters it to 25 % of the run after the last one does), only
    when that magnifies the vertical scale at least 2x. Tracking responses
    (case 2), control forces and contact forces zoom on the first 15 % of the
    run, the start-up transient where sliding-mode switching shows (paper,
    section 4.2); for the tracking responses only if that magnifies the
    vertical scale 2x, else the last 25 % of the run (the steady tracking
    error) under the same condition. Flat or too-short
    windows get none. The legend sits in one row below the axes.
    """
    items = _ordered(results)
    for name, r in items:
        _check(r, name)
    figs: dict[str, Figure] = {}
    if case == "case2":
        figs[_fig_name(case, "joints")] = _joint_figure(items[0][1])
        figs[_fig_name(case, "path")] = _path_figure(items, case)
    figs[_fig_name(case, "x")] = _response_figure(items, case, 0)
    figs[_fig_name(case, "z")] = _response_figure(items, case, 1)
    if case in ("case2", "hover"):
        figs[_fig_name(case, "std")] = _bar_figure(items, case, "std")
        figs[_fig_name(case, "rmse")] = _bar_figure(items, case, "rmse")
    for i, a in enumerate(_AXES):
        figs[_fig_name(case, f"u{a}")] = _signal_figure(
            items, case, "u", i, f"$u_{a}$ [N]", f"Control force $u_{a}$")
    for i, a in enumerate(_AXES):
        figs[_fig_name(case, f"fe{a}")] = _signal_figure(
            items, case, "F_e", i, f"$F_{{e{a}}}$ [N]", f"Contact force $F_{{e{a}}}$")
    return dict(sorted(figs.items()))


def plot_case(results: Mapping[str, Any], out_dir: str | Path, case: str) -> list[Path]:
    """Write the figures of one case as PNG files.

    Parameters
    ----------
    results : mapping controller -> SimResult
        See :func:`make_case_figures`.
    out_dir : path
        Folder (created if missing).
    case : str
        ``'case1'`` or ``'case2'``.

    Returns
    -------
    list of Path
        Files written, e.g. ``case1_fig05_x.png``, in figure order.
    """
    out_dir = Path(out_dir)
    return [save_figure(fig, out_dir / f"{stem}.png") for stem, fig in make_case_figures(results, case).items()]
