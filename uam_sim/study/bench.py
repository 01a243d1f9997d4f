"""The benchmark: every controller on one published protocol, and its leaderboard.

``uam-bench [SPEC] --out DIR`` (default SPEC: config/bench_robustness.yaml; no ROS) runs the
protocol as a study (:func:`uam_sim.study.cli.run_study`: Dask, cached and resumable), times
each controller's step, and writes ``DIR/leaderboard.md``, ``.csv`` and ``.html``, the figure
``DIR/leaderboard/sweeps.png`` and the kept data ``DIR/leaderboard/runs.csv.gz`` and
``summary.json``. ``--doc docs/leaderboard.md`` also writes the published page and its kept
data (docs/leaderboard/); ``--from-data docs/leaderboard`` recomputes the page from the kept
data alone, running nothing. A user's plugin enters with ``--controllers NAME ...`` (the
spec's controllers and theirs) on their machine; the folder it writes is what they send.

What a run scores (:func:`uam_sim.batch.run_metrics`): the tracking error e = X_r - X as the
mean of its x and z RMSE (``error``, m) and its peak; the contact-force error against the
impedance (``fe_err_peak``); the effort as the total variation of the commanded joint torques
(``tau_tv``); saturation; and failure (a run that diverged, or saturated for more than the
spec's ``saturation_failure`` of its ticks or 0.5 s on end).

How a table ranks (:func:`ranked`): per scenario and case, by the median error over the seeds,
a failed run counting as an infinite error (so a controller that fails half its runs has an
infinite median and ranks below every one that does not); the median's 95 % interval is a
percentile bootstrap over the seeds (:data:`BOOTSTRAP` resamples, seed 0); failure shares
carry Wilson intervals. Where two controllers' intervals overlap, their order is not settled,
and the table says so in its ``settled`` column.

Margins (:func:`margins`): along each one-parameter sweep (a model parameter's factor, the
command delay), the range around the sweep's nominal cell in which every cell has no failed
run and a median error at most :data:`DEGRADE` times the nominal cell's.

Compute cost (:func:`step_cost`): each controller's Python step (the call a controller node
makes per tick: input checks, the compiled step, the copy of tau) timed per call over a Case 2
run's own inputs; P50, P99 and the calls over 1 ms (the period) on the machine that ran the
benchmark (named in the summary).
"""
from __future__ import annotations

import argparse
import csv
import html
import io
import math
import os
import platform
import signal
import sys
import time
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from uam_control import registry
from uam_control.config import config_dir, load_config
from uam_sim.batch import STATUS_OK
from uam_sim.study import report as study_report
from uam_sim.study.spec import Study, StudyError, load_study

#: A margin ends where a cell's median error exceeds DEGRADE x the sweep's nominal cell's.
DEGRADE = 2.0
#: Bootstrap resamples of a median's interval.
BOOTSTRAP = 4000
#: Ticks timed per controller by :func:`step_cost`.
COST_TICKS = 5000
DEFAULT_SPEC = "bench_robustness.yaml"
DATA = "leaderboard"
#: Sweeps whose margins are reported: group -> (axis, what, unit).
_MARGIN_AXES = {"delay": ("ticks", "command delay", "ticks")}


def _error(r: Mapping) -> float:
    """A run's error (m): the mean of its x and z RMSE; +inf for a failed run."""
    if r["status"] != STATUS_OK:
        return math.inf
    return 0.5 * (float(r["rmse_x"]) + float(r["rmse_z"]))


def _num(r: Mapping, *keys) -> float:
    """The mean of ``keys`` of a run that finished; NaN otherwise."""
    if r["status"] != STATUS_OK:
        return math.nan
    vals = [r.get(k, "") for k in keys]
    if any(v == "" or v is None for v in vals):
        return math.nan
    return float(np.mean([float(v) for v in vals]))


def median_ci(x: np.ndarray, rng: np.random.Generator) -> tuple[float, float, float]:
    """Median of ``x`` (inf allowed) and its 95 % percentile-bootstrap interval."""
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return math.nan, math.nan, math.nan
    idx = rng.integers(0, x.size, size=(BOOTSTRAP, x.size))
    meds = np.median(x[idx], axis=1)
    lo = np.quantile(meds, 0.025, method="lower")
    hi = np.quantile(meds, 0.975, method="higher")
    return float(np.median(x)), float(lo), float(hi)


def _cells(rows: Sequence[Mapping]) -> dict:
    """(scenario, case) -> controller -> [rows], in the rows' order."""
    out: dict = {}
    for r in rows:
        out.setdefault((r["scenario"], r["case"]), {}).setdefault(r["controller"], []).append(r)
    return out


def ranked(rows: Sequence[Mapping], controllers: Sequence[str]) -> list[dict]:
    """The rows of one cell (a scenario and a case), one line per controller, best first."""
    by: dict = {}
    for r in rows:
        by.setdefault(r["controller"], []).append(r)
    rng = np.random.default_rng(0)
    out = []
    for c in controllers:
        rs = sorted(by.get(c, []), key=lambda r: int(r["seed"]))
        if not rs:
            continue
        err = np.array([_error(r) for r in rs])
        med, lo, hi = median_ci(err, rng)
        n, k = len(rs), int(np.sum(~np.isfinite(err)))
        wl, wh = study_report.wilson(k, n)

        def med_of(*keys):
            v = np.array([_num(r, *keys) for r in rs])
            v = v[np.isfinite(v)]
            return float(np.median(v)) if v.size else math.nan
        out.append({"controller": c, "label": registry.label(c) if c in registry.names() else c,
                    "n": n, "failed": k, "failed_lo": wl, "failed_hi": wh,
                    "error": med, "error_lo": lo, "error_hi": hi,
                    "peak": med_of("err_peak_x", "err_peak_z"),
                    "fe_err": med_of("fe_err_peak_x", "fe_err_peak_z"),
                    "effort": med_of("tau_tv"), "saturation": med_of("sat_frac"),
                    # on the whole aircraft: the gripper in the world against the world's plan
                    "world": med_of("world_rmse_x", "world_rmse_z")})
    out.sort(key=lambda d: (d["error"], d["failed"], d["controller"]))
    for i, d in enumerate(out):
        d["rank"] = i + 1
        nxt = out[i + 1] if i + 1 < len(out) else None
        # settled: this line's interval lies wholly below the next one's
        d["settled"] = bool(nxt is not None and d["error_hi"] < nxt["error_lo"])
    return out


def margins(rows: Sequence[Mapping], summary_scenarios: Sequence[Mapping],
            controllers: Sequence[str]) -> list[dict]:
    """Per controller and one-parameter sweep: the range around the nominal cell that holds
    (no failed run, median error <= DEGRADE x the nominal cell's)."""
    sweeps: dict = {}
    for sc in summary_scenarios:
        axes = sc.get("axes") or {}
        if len(axes) != 1:
            continue
        (axis, label), = axes.items()
        group = sc["group"]
        if group in _MARGIN_AXES:
            value = float(label)
            nominal = 0.0
        elif axis == "factor":
            value = float(label)
            nominal = 1.0
        else:
            continue
        sweeps.setdefault(group, {"axis": axis, "nominal": nominal, "cells": {}})["cells"][sc["name"]] = value
    by_cell = _cells(rows)
    out = []
    for group, sw in sweeps.items():
        cells = sorted(sw["cells"].items(), key=lambda kv: kv[1])
        case = next((cs for (scn, cs) in by_cell if scn == cells[0][0]), None)
        for c in controllers:
            med = {}
            for name, v in cells:
                rs = by_cell.get((name, case), {}).get(c, [])
                if rs:
                    med[v] = float(np.median([_error(r) for r in rs]))
            if sw["nominal"] not in med:
                continue
            ref = med[sw["nominal"]]
            ok = {v: (math.isfinite(m) and m <= DEGRADE * ref) for v, m in med.items()}
            values = sorted(med)
            i0 = values.index(sw["nominal"])
            lo = hi = sw["nominal"]
            for v in reversed(values[:i0]):
                if not ok[v]:
                    break
                lo = v
            for v in values[i0 + 1:]:
                if not ok[v]:
                    break
                hi = v
            out.append({"group": group, "controller": c, "nominal": sw["nominal"],
                        "nominal_error": ref, "low": lo, "high": hi,
                        "range_low": values[0], "range_high": values[-1],
                        "holds_at_nominal": ok[sw["nominal"]]})
    return out


def step_cost(controllers: Sequence[str], profile: str = "tuned", ticks: int = COST_TICKS) -> dict:
    """Per controller: the node's per-tick call timed over a Case 2 run's inputs (us)."""
    from uam_control.controllers import Reference, make_controller
    from uam_sim.simulate import simulate
    cfg = load_config(profile=profile)
    r = simulate(cfg, case="case2", controller=controllers[0])
    n = min(ticks, len(r.t))
    Xd_d = np.gradient(r.Xd, r.dt, axis=0)
    Xdd_d = np.gradient(Xd_d, r.dt, axis=0)
    out = {}
    for c in controllers:
        ctrl = make_controller(cfg, c)
        ctrl.reset()
        phi = r.phi_hat if ctrl.uses_observer else None
        dt_ns = np.empty(n)
        for k in range(n):
            ref = Reference(r.Xd[k], Xd_d[k], Xdd_d[k], r.q_ref[k])
            t0 = time.perf_counter_ns()
            ctrl.step(r.q[k], r.qdot[k], r.F_e[k], ref, phi_hat=None if phi is None else phi[k])
            dt_ns[k] = time.perf_counter_ns() - t0
        us = dt_ns / 1e3
        out[c] = {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
                  "max_us": float(us.max()), "over_1ms": int(np.sum(us > 1000.0)), "ticks": int(n)}
    return out


def machine() -> dict:
    load = os.getloadavg() if hasattr(os, "getloadavg") else (math.nan,) * 3
    return {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(), "load_average": [round(x, 2) for x in load],
            "date": time.strftime("%Y-%m-%d", time.gmtime())}


# ----------------------------------------------------------------------------- the board

def leaderboard(st: Study, rows: Sequence[Mapping], info: Mapping, cost: Mapping) -> dict:
    """Everything the leaderboard states, from the kept rows, the run info and the cost."""
    rows = study_report.kept_rows(rows)
    scen = [{"name": sc.name, "group": sc.group, "axes": dict(sc.axes)} for sc in st.scenarios]
    plain = [sc for sc in st.scenarios if sc.group not in st.sweeps]
    by_cell = _cells(rows)
    tables = []
    for sc in plain:
        name = sc.name
        for case in sc.cases or st.cases:   # a scenario may name its own cases
            cell = [r for c in by_cell.get((name, case), {}).values() for r in c]
            if cell:
                tables.append({"scenario": name, "case": case, "rows": ranked(cell, st.controllers)})
    # each sweep as a whole: every cell's runs pooled (the sweep's own seeds)
    for group in st.sweeps:
        names = {sc.name for sc in st.scenarios if sc.group == group}
        cases = sorted({cs for (n, cs) in by_cell if n in names})
        for case in cases:
            pooled = [r for (n, cs), by in by_cell.items() if n in names and cs == case
                      for rs in by.values() for r in rs]
            tables.append({"scenario": f"{group} (all cells)", "case": case,
                           "rows": ranked(pooled, st.controllers)})
    failed = [r for r in rows if r["status"] != STATUS_OK]
    return {"benchmark": st.name, "description": st.description, "spec": _spec_name(st.source),
            "profile": st.profile, "controllers": list(st.controllers), "cases": list(st.cases),
            "seeds": [min(st.seeds), max(st.seeds), len(st.seeds)], "scenarios": scen,
            "runs": len(rows), "failed": len(failed),
            "degrade": DEGRADE, "bootstrap": BOOTSTRAP,
            "tables": tables, "margins": margins(rows, scen, st.controllers),
            "cost": dict(cost), "info": dict(info),
            "data": {"runs": study_report.KEPT_RUNS, "digits": study_report.KEPT_DIGITS}}


def _spec_name(source: str) -> str:
    """A shipped spec as config/NAME (wherever the package is installed), any other as given."""
    p = Path(source)
    try:
        if p.resolve().parent == config_dir().resolve():
            return f"config/{p.name}"
    except OSError:
        pass
    return source


def _g(v, unit=1.0, fmt="{:.3g}") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "failed"
    x = v / unit
    return f"{x:.0f}" if abs(x) >= 1000 and fmt == "{:.3g}" else fmt.format(x)


def _has_world(t: Mapping) -> bool:
    """A table of runs on the whole aircraft (their world-frame error is known)."""
    return any(math.isfinite(d.get("world", math.nan)) for d in t["rows"])


def _table_head(t: Mapping) -> list[str]:
    return TABLE_HEAD + (["world error (um)"] if _has_world(t) else [])


def _table_rows(t: Mapping) -> list[list[str]]:
    out = []
    world = _has_world(t)
    for d in t["rows"]:
        out.append([str(d["rank"]), d["label"],
                    f"{_g(d['error'], 1e-6)} [{_g(d['error_lo'], 1e-6)}, {_g(d['error_hi'], 1e-6)}]",
                    "yes" if d["settled"] else "no",
                    _g(d["peak"], 1e-6), _g(d["fe_err"]), _g(d["effort"]), _g(d["saturation"] * 100
                                                                         if d["saturation"] == d["saturation"]
                                                                         else math.nan, 1.0, "{:.2f}"),
                    f"{d['failed']}/{d['n']} [{d['failed_lo'] * 100:.0f}-{d['failed_hi'] * 100:.0f} %]"]
                   + ([_g(d["world"], 1e-6)] if world else []))
    return out


TABLE_HEAD = ["rank", "controller", "error, median [95 % CI] (um)", "settled", "peak error (um)",
              "force error (N)", "effort TV (N m)", "saturation (%)", "failed [95 % CI]"]


def _margin_text(m: Mapping) -> str:
    if not m["holds_at_nominal"]:
        return "fails at nominal"
    if m["group"] in _MARGIN_AXES:
        top = m["high"]
        more = "+" if top == m["range_high"] else ""
        return f"{top:g}{more}"
    lo = (m["low"] - 1.0) * 100
    hi = (m["high"] - 1.0) * 100
    a = f"{lo:+.1f} %" + (" (range end)" if m["low"] == m["range_low"] else "")
    b = f"{hi:+.1f} %" + (" (range end)" if m["high"] == m["range_high"] else "")
    return f"{a} / {b}"


def markdown(board: Mapping, data: str) -> str:
    L = [f"# Leaderboard: {board['benchmark']}", ""]
    L.append(board["description"].strip())
    L.append("")
    info = board["info"]
    mach = info.get("machine", {})
    L.append(f"Made by `uam-bench` from {board['runs']} runs ({board['failed']} failed) of "
             f"`{board['spec']}`, profile `{board['profile']}`, code version "
             f"`{info.get('code_version', '?')}`; the kept data is `{data}/` "
             f"(`uam-bench --from-data {data}` recomputes this page from it). Seeds "
             f"{board['seeds'][0]}-{board['seeds'][1]} (disjoint from the tuning's and the "
             f"published studies').")
    L.append("")
    L.append("How to read it: the error is the mean of the x and z RMSE of X_r - X in um, its "
             f"median over the seeds with a 95 % percentile-bootstrap interval ({board['bootstrap']} "
             "resamples); a failed run counts as an infinite error, so a controller that fails "
             "in half its runs or more shows `failed` and ranks below every one that does not. "
             "`settled` says whether the line's interval lies wholly below the next line's: where "
             "it does not, the two are not told apart by this many seeds. Peak error, force error "
             "(the peak deviation of the contact force from the impedance's), effort (total "
             "variation of the joint torques over the run) and saturation (share of ticks at "
             "95 % of a torque limit) are medians over the runs that finished. Failure shares "
             "carry 95 % Wilson intervals. On the whole aircraft (the scenarios of engine uam: "
             "the quadrotor, its flight controller and the wind) the error is still the arm's "
             "own, in its frame B; the `world error` column adds the gripper's path in the world "
             "against the world's plan (the mean of its x and z RMSE, um): the base's motion is "
             "in it, which a body-frame reference leaves to the vehicle and a world-frame one "
             "(`_world` scenarios: the plan mapped into B at each tick's odometry) asks the arm "
             "to take out.")
    L.append("")
    L.append("## Top of each table")
    L.append("")
    L.append("| scenario | case | first | second | third |")
    L.append("|---|---|---|---|---|")
    for t in board["tables"]:
        top = [f"{d['label']} ({_g(d['error'], 1e-6)})" for d in t["rows"][:3]]
        L.append(f"| {t['scenario']} | {t['case']} | " + " | ".join(top + [""] * (3 - len(top))) + " |")
    L.append("")
    for t in board["tables"]:
        L.append(f"## {t['scenario']}, {t['case']}")
        L.append("")
        head = _table_head(t)
        L.append("| " + " | ".join(head) + " |")
        L.append("|" + "---|" * len(head))
        for row in _table_rows(t):
            L.append("| " + " | ".join(row) + " |")
        L.append("")
    L.append("## Margins")
    L.append("")
    L.append(f"Along each one-parameter sweep (Case 2): the range around the nominal cell in which "
             f"every cell has no failed run and a median error at most {board['degrade']:g}x the "
             "nominal cell's. A model parameter's margin is the true value's offset from the "
             "nominal one that the controller tolerates, low side / high side ('range end': the "
             "sweep's end was reached); the delay's is the longest command delay, in ticks of "
             "1 ms ('+': the sweep's longest).")
    L.append("")
    groups = []
    for m in board["margins"]:
        if m["group"] not in groups:
            groups.append(m["group"])
    ctrls = [c for c in board["controllers"]]
    labels = {d["controller"]: d["label"] for t in board["tables"] for d in t["rows"]}
    L.append("| sweep | " + " | ".join(labels.get(c, c) for c in ctrls) + " |")
    L.append("|---|" + "---|" * len(ctrls))
    for g in groups:
        by = {m["controller"]: m for m in board["margins"] if m["group"] == g}
        L.append(f"| {g} | " + " | ".join(_margin_text(by[c]) if c in by else "-" for c in ctrls) + " |")
    L.append("")
    L.append(f"![error along the sweeps]({Path(data).name}/sweeps.png)")
    L.append("")
    L.append("## Compute cost per tick")
    L.append("")
    L.append(f"The controller node's per-tick call (`ctrl.step()`: input checks, the compiled step, "
             f"the copy of tau), timed call by call over {COST_TICKS} ticks of a Case 2 run's own "
             f"inputs, in one process on {mach.get('cpus', '?')} CPUs ({mach.get('processor', '?')}), "
             f"load average {mach.get('load_average', '?')} at the start, {mach.get('date', '?')}. "
             "A machine's figure, not the controller's: compare within one table.")
    L.append("")
    L.append("| controller | P50 (us) | P99 (us) | max (us) | calls over 1 ms |")
    L.append("|---|---|---|---|---|")
    for c in ctrls:
        k = board["cost"].get(c)
        if k:
            L.append(f"| {labels.get(c, c)} | {k['p50_us']:.1f} | {k['p99_us']:.1f} | {k['max_us']:.0f} | "
                     f"{k['over_1ms']} of {k['ticks']} |")
    L.append("")
    return "\n".join(L)


def csv_text(board: Mapping) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["scenario", "case", "rank", "controller", "error_m", "error_lo_m", "error_hi_m",
                "settled", "peak_m", "fe_err_N", "effort_Nm", "saturation", "failed", "n",
                "failed_lo", "failed_hi", "p50_us", "p99_us", "world_m"])
    for t in board["tables"]:
        for d in t["rows"]:
            k = board["cost"].get(d["controller"], {})
            w.writerow([t["scenario"], t["case"], d["rank"], d["controller"]]
                       + [f"{d[x]:.6g}" for x in ("error", "error_lo", "error_hi")]
                       + [int(d["settled"])]
                       + [f"{d[x]:.6g}" for x in ("peak", "fe_err", "effort", "saturation")]
                       + [d["failed"], d["n"], f"{d['failed_lo']:.4f}", f"{d['failed_hi']:.4f}",
                          f"{k.get('p50_us', math.nan):.2f}", f"{k.get('p99_us', math.nan):.2f}",
                          f"{d.get('world', math.nan):.6g}"])
    return buf.getvalue()


def html_text(board: Mapping, data: str) -> str:
    """A self-contained HTML page of the tables (no script, no outside resource)."""
    parts = ["<!DOCTYPE html><html><head><meta charset='utf-8'>",
             f"<title>Leaderboard: {html.escape(board['benchmark'])}</title>",
             "<style>body{font-family:sans-serif;max-width:70em;margin:auto}"
             "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:2px 6px}"
             "td{text-align:right}td:nth-child(2){text-align:left}</style></head><body>",
             f"<h1>Leaderboard: {html.escape(board['benchmark'])}</h1>",
             f"<p>{html.escape(board['description'].strip())}</p>",
             f"<p>{board['runs']} runs ({board['failed']} failed); kept data: {html.escape(data)}/</p>"]
    for t in board["tables"]:
        parts.append(f"<h2>{html.escape(t['scenario'])}, {html.escape(t['case'])}</h2><table><tr>"
                     + "".join(f"<th>{html.escape(h)}</th>" for h in _table_head(t)) + "</tr>")
        for row in _table_rows(t):
            parts.append("<tr>" + "".join(f"<td>{html.escape(x)}</td>" for x in row) + "</tr>")
        parts.append("</table>")
    parts.append("<h2>Margins</h2><table><tr><th>sweep</th><th>controller</th><th>margin</th></tr>")
    for m in board["margins"]:
        parts.append(f"<tr><td>{html.escape(m['group'])}</td><td>{html.escape(m['controller'])}</td>"
                     f"<td>{html.escape(_margin_text(m))}</td></tr>")
    parts.append("</table></body></html>\n")
    return "\n".join(parts)


def sweeps_figure(rows: Sequence[Mapping], board: Mapping, path: Path) -> None:
    """Median error along every one-parameter sweep, one panel per sweep, failures marked."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    groups: dict = {}
    for sc in board["scenarios"]:
        axes = sc.get("axes") or {}
        if len(axes) == 1 and (sc["group"] in _MARGIN_AXES or "factor" in axes):
            groups.setdefault(sc["group"], []).append((float(next(iter(axes.values()))), sc["name"]))
    if not groups:
        return
    by_cell = _cells(rows)
    n = len(groups)
    cols = min(4, n)
    fig, axs = plt.subplots((n + cols - 1) // cols, cols, figsize=(3.6 * cols, 2.8 * ((n + cols - 1) // cols)),
                            squeeze=False)
    for ax, (g, cells) in zip(axs.flat, groups.items()):
        cells.sort()
        for c in board["controllers"]:
            xs, ys, fx = [], [], []
            for v, name in cells:
                case = next((cs for (scn, cs) in by_cell if scn == name), None)
                rs = by_cell.get((name, case), {}).get(c, [])
                if not rs:
                    continue
                m = float(np.median([_error(r) for r in rs]))
                if math.isfinite(m):
                    xs.append(v)
                    ys.append(m * 1e6)
                else:
                    fx.append(v)
            color = registry.color(c) if c in registry.names() else None
            label = registry.label(c) if c in registry.names() else c
            ax.plot(xs, ys, "o-", ms=2.5, lw=1, color=color, label=label)
            if fx:
                ax.plot(fx, [ax.get_ylim()[1]] * len(fx) if ys else [1.0] * len(fx), "x", color=color)
        ax.set_yscale("log")
        ax.set_title(g, fontsize=9)
        ax.set_xlabel("delay (ticks)" if g in _MARGIN_AXES else "true / nominal", fontsize=8)
        ax.set_ylabel("median error (um)", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axs.flat)[n:]:
        ax.set_visible(False)
    axs.flat[0].legend(fontsize=6)
    fig.suptitle("Median error along each sweep (x: every run of the cell failed)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_board(st: Study, rows: Sequence[Mapping], info: Mapping, cost: Mapping,
                out: Path | None, doc: Path | None) -> dict:
    """The kept data, the leaderboard's md/csv/html and its figure in ``out``; with ``doc``,
    the page and its kept data beside it (docs/leaderboard.md -> docs/leaderboard/)."""
    kept = study_report.kept_rows(rows)
    board = leaderboard(st, kept, info, cost)
    summary = {"study": st.name, "info": dict(info), "cost": dict(cost), "board": board}
    targets = []
    if out is not None:
        targets.append((out / DATA, out / "leaderboard.md", f"{DATA}"))
    if doc is not None:
        targets.append((doc.parent / doc.stem, doc, study_report.doc_data(doc)))
    for folder, page, data in targets:
        study_report.write_kept(kept, summary, folder)
        page.parent.mkdir(parents=True, exist_ok=True)
        page.write_text(markdown(board, data))
        page.with_suffix(".csv").write_text(csv_text(board))
        page.with_suffix(".html").write_text(html_text(board, data))
        sweeps_figure(kept, board, folder / "sweeps.png")
    return board


def _spec_with(spec: str | None, controllers: Sequence[str] | None, known_only: bool = True) -> Study:
    """The spec with ``controllers`` added; with ``known_only`` each must be registered here
    (not so for a page recomputed from data: its controllers need not be installed)."""
    path = Path(spec) if spec else config_dir() / DEFAULT_SPEC
    st = load_study(path)
    if controllers and not known_only:
        st.controllers = tuple(dict.fromkeys(list(st.controllers) + list(controllers)))
    elif controllers:
        known = registry.names()
        for c in controllers:
            if c not in known:
                refused = registry.refused()
                why = next((v for k, v in refused.items() if k == c), None)
                raise StudyError(f"--controllers: unknown controller {c!r}"
                                 + (f" ({why})" if why else f" (known: {', '.join(known)})"))
        st.controllers = tuple(dict.fromkeys(list(st.controllers) + list(controllers)))
    return st


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uam-bench", description=__doc__.split("\n\n")[0])
    p.add_argument("spec", nargs="?", default=None,
                   help=f"benchmark spec (a study spec; default: the shipped config/{DEFAULT_SPEC})")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder and its cache (default results/bench)")
    p.add_argument("--controllers", nargs="+", metavar="NAME", default=None,
                   help="controllers to add to the spec's (a plugin: its registry name)")
    p.add_argument("--from-data", type=Path, default=None, metavar="DIR",
                   help="recompute the leaderboard from kept data (DIR/runs.csv.gz, "
                        "DIR/summary.json), running nothing")
    p.add_argument("--doc", type=Path, default=None, metavar="FILE",
                   help="also write the page FILE (e.g. docs/leaderboard.md) and its kept data")
    p.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="tcp://HOST:PORT of a running Dask scheduler, or 'serial' (default: a LocalCluster)")
    p.add_argument("--workers", type=int, default=None, metavar="N")
    p.add_argument("--check", action="store_true", help="validate the spec, count the runs, exit")
    p.add_argument("--quiet", action="store_true")
    return p


def _terminate(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv=None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    signal.signal(signal.SIGTERM, _terminate)
    try:
        st = _spec_with(args.spec, args.controllers, known_only=args.from_data is None)
        if args.from_data is not None:
            rows, kept = study_report.read_kept(args.from_data)
            if kept.get("study") != st.name:
                raise StudyError(f"--from-data {args.from_data}: the data of {kept.get('study')!r}, "
                                 f"not of {st.name!r}")
            board = write_board(st, rows, kept["info"], kept["cost"], args.out, args.doc)
            if args.out is None and args.doc is None:
                sys.stdout.write(markdown(board, str(args.from_data)))
            return 0
        from uam_sim.study.engine import study_runs
        if args.check:
            print(f"{st.source or args.spec}: OK, {len(st.scenarios)} cells, {len(study_runs(st))} runs, "
                  f"controllers {', '.join(st.controllers)}")
            return 0
        from uam_sim.study.cli import run_study
        out = args.out or Path("results") / "bench"
        info_machine = machine()
        if not args.quiet:
            print(f"uam-bench: {len(study_runs(st))} runs of {len(st.controllers)} controllers -> {out}",
                  file=sys.stderr)
        res = run_study(st, out, scheduler=args.scheduler, workers=args.workers, quiet=args.quiet,
                        report=False)
        if not args.quiet:
            print("uam-bench: timing each controller's step", file=sys.stderr)
        cost = step_cost(st.controllers, st.profile)
        info = dict(res["info"], machine=info_machine)
        board = write_board(st, res["rows"], info, cost, out, args.doc)
    except StudyError as exc:
        print(f"uam-bench: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("uam-bench: interrupted (finished runs are in the cache; run again to resume)",
              file=sys.stderr)
        return 130
    print(f"uam-bench: {board['runs']} runs ({board['failed']} failed) in {info['wall_s']:.0f} s -> "
          f"{out / 'leaderboard.md'}" + (f", {args.doc}" if args.doc else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
