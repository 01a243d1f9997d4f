"""A study's outputs: runs.csv, summary.json, report.md and its figures (matplotlib, PNG).

Statistics (all from scipy.stats), per scenario and case, for each of the paper's eight
comparisons (x/z, STD/RMSE, FONTSM-DOB against PD-LESO and against FONTSM), on the seeds where
both runs finished (paired by seed):

* the reduction ``1 - gm(dob_i / base_i)``, one minus the geometric mean of the per-seed error
  ratios (a ratio of errors is what the paper's percentages are; the geometric mean is the
  mean of log ratios, so a seed that halves an error and one that doubles it cancel);
* its 95 % interval from ``scipy.stats.bootstrap`` with ``paired=True`` (BCa, 9999
  resamples, fixed generator), or ``nan`` with fewer than 3 pairs;
* ``scipy.stats.wilcoxon`` signed-rank test of the per-seed log ratios (two-sided): p-value;
* the win rate, the share of seeds on which FONTSM-DOB's error is the lower one.
"""
from __future__ import annotations

import csv
import json
import math
import shutil
import warnings
from collections import defaultdict
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from scipy import stats

from uam_control import registry
from uam_control.metrics import CONTROLLER_LABELS, PAPER_CASE2_REDUCTIONS
from uam_sim.study.tune import tune_markdown

OK = "ok"
COMPARE = "fontsm_dob"
BOOT_RESAMPLES = 9999


# ----------------------------------------------------------------------------- csv

def write_csv(rows: Sequence[dict], path: Path) -> None:
    keys: list[str] = []
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    head = ["scenario", "group"] + [k for k in keys if k.startswith("sweep.")] + \
        ["case", "controller", "seed", "status", "reason"]
    tail = ["key", "wall_s"]
    cols = [k for k in head if k in keys] + [k for k in keys if k not in head and k not in tail] + \
        [k for k in tail if k in keys]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, restval="")
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})


def read_csv(path: Path) -> list[dict]:
    out = []
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            for k, v in list(r.items()):
                if k in ("scenario", "group", "case", "controller", "status", "reason", "key") \
                        or k.startswith("sweep."):
                    continue
                if k == "seed":
                    r[k] = int(v)
                elif v != "":
                    r[k] = float(v)
            out.append(r)
    return out


# ----------------------------------------------------------------------------- statistics

def _reduction(a, b, axis=-1):
    return 1.0 - np.exp(np.mean(np.log(a) - np.log(b), axis=axis))


def paired_reduction(dob: np.ndarray, base: np.ndarray) -> dict:
    """Reduction of ``dob`` relative to ``base`` (same seeds, positive errors): estimate,
    95 % paired bootstrap interval, Wilcoxon p-value, win rate, n."""
    dob, base = np.asarray(dob, float), np.asarray(base, float)
    keep = (dob > 0) & (base > 0) & np.isfinite(dob) & np.isfinite(base)
    dob, base = dob[keep], base[keep]
    n = int(dob.size)
    out = {"n": n, "estimate": math.nan, "ci_low": math.nan, "ci_high": math.nan,
           "p_wilcoxon": math.nan, "win_rate": math.nan,
           "mean_dob": float(np.mean(dob)) if n else math.nan,
           "mean_base": float(np.mean(base)) if n else math.nan}
    if n == 0:
        return out
    out["estimate"] = float(_reduction(dob, base))
    out["win_rate"] = float(np.mean(dob < base))
    logr = np.log(dob) - np.log(base)
    if n >= 3 and np.ptp(logr) > 0:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = stats.bootstrap((dob, base), _reduction, paired=True, vectorized=True,
                                  n_resamples=BOOT_RESAMPLES, confidence_level=0.95,
                                  method="BCa", rng=np.random.default_rng(0))
        lo, hi = res.confidence_interval
        if not (math.isfinite(lo) and math.isfinite(hi)):   # BCa degenerate: percentile
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = stats.bootstrap((dob, base), _reduction, paired=True, vectorized=True,
                                      n_resamples=BOOT_RESAMPLES, method="percentile",
                                      rng=np.random.default_rng(0))
            lo, hi = res.confidence_interval
        out["ci_low"], out["ci_high"] = float(lo), float(hi)
    if n >= 2 and np.any(logr != 0):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out["p_wilcoxon"] = float(stats.wilcoxon(logr).pvalue)
    return out


def _cells(rows: Sequence[dict]) -> dict:
    """(scenario, case) -> controller -> seed -> row (finished runs only)."""
    cells: dict = defaultdict(lambda: defaultdict(dict))
    for r in rows:
        if r["status"] == OK:
            cells[(r["scenario"], r["case"])][r["controller"]][r["seed"]] = r
    return cells


def comparisons(rows: Sequence[dict]) -> list[dict]:
    """The eight paper comparisons per scenario and case (see the module docstring)."""
    out = []
    cells = _cells(rows)
    order = []
    for r in rows:
        k = (r["scenario"], r["case"])
        if k not in order:
            order.append(k)
    for key in order:
        by = cells.get(key, {})
        dob = by.get(COMPARE, {})
        for ref in PAPER_CASE2_REDUCTIONS:
            base = by.get(ref["baseline"])
            if base is None or not dob:
                continue
            m = f"{ref['metric']}_{ref['axis']}"
            seeds = sorted(set(dob) & set(base))
            a = np.array([dob[s][m] for s in seeds])
            b = np.array([base[s][m] for s in seeds])
            res = paired_reduction(a, b)
            out.append({"scenario": key[0], "case": key[1], "axis": ref["axis"],
                        "metric": ref["metric"], "baseline": ref["baseline"],
                        "paper_percent": ref["paper_percent"] if key[1] == "case2" else None,
                        **res})
    return out


def controller_stats(rows: Sequence[dict]) -> list[dict]:
    """Per scenario, case and controller: runs, failures, median and mean of each metric."""
    groups: dict = defaultdict(list)
    order = []
    for r in rows:
        k = (r["scenario"], r["case"], r["controller"])
        if k not in groups:
            order.append(k)
        groups[k].append(r)
    out = []
    for k in order:
        g = groups[k]
        ok = [r for r in g if r["status"] == OK]
        d = {"scenario": k[0], "case": k[1], "controller": k[2], "runs": len(g),
             "failed": len(g) - len(ok)}
        for m in ("rmse_x", "rmse_z", "std_x", "std_z", "u_tv_x", "u_tv_z", "fe_err_peak_z",
                  "sat_frac"):
            vals = np.array([r[m] for r in ok if m in r and r[m] != ""], float)
            d[f"{m}_median"] = float(np.median(vals)) if vals.size else math.nan
            d[f"{m}_mean"] = float(np.mean(vals)) if vals.size else math.nan
        out.append(d)
    return out


def winners(rows: Sequence[dict], controllers: Sequence[str]) -> list[dict]:
    """Per scenario and case: each controller's share of seeds on which it has the lowest
    mean of RMSE x and RMSE z (seeds where every controller finished)."""
    out = []
    for (scen, case), by in _cells(rows).items():
        present = [c for c in controllers if c in by]
        if not present:
            continue
        seeds = sorted(set.intersection(*(set(by[c]) for c in present)))
        wins = dict.fromkeys(present, 0)
        for s in seeds:
            score = {c: 0.5 * (by[c][s]["rmse_x"] + by[c][s]["rmse_z"]) for c in present}
            wins[min(score, key=score.get)] += 1
        n = len(seeds)
        out.append({"scenario": scen, "case": case, "n": n,
                    "share": {c: (wins[c] / n if n else math.nan) for c in present}})
    return out


# ----------------------------------------------------------------------------- figures

#: The registry's colours: one per controller in every figure of the stack.
COLORS = {n: registry.color(n) for n in registry.names()}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _label(c):
    return CONTROLLER_LABELS.get(c, c)


def forest_plot(comp: Sequence[dict], case: str, scenarios: Sequence[str], path: Path) -> bool:
    sel = [c for c in comp if c["case"] == case and c["scenario"] in scenarios]
    if not sel:
        return False
    plt = _plt()
    refs = [(r["axis"], r["metric"], r["baseline"]) for r in PAPER_CASE2_REDUCTIONS]
    fig, ax = plt.subplots(figsize=(7.5, 0.55 * len(refs) * max(1, len(scenarios)) ** 0.5 + 1.6))
    k = len(scenarios)
    width = 0.7
    for j, sc in enumerate(scenarios):
        ys, xs, lo, hi = [], [], [], []
        for i, ref in enumerate(refs):
            m = [c for c in sel if c["scenario"] == sc and (c["axis"], c["metric"], c["baseline"]) == ref]
            if not m:
                continue
            c = m[0]
            y = i + (j - (k - 1) / 2) * width / max(k, 1)
            ys.append(y)
            xs.append(100 * c["estimate"])
            lo.append(100 * (c["estimate"] - c["ci_low"]) if math.isfinite(c["ci_low"]) else 0)
            hi.append(100 * (c["ci_high"] - c["estimate"]) if math.isfinite(c["ci_high"]) else 0)
        ax.errorbar(xs, ys, xerr=[lo, hi], fmt="o", ms=4, capsize=2, label=sc)
    if case == "case2":
        ax.plot([r["paper_percent"] for r in PAPER_CASE2_REDUCTIONS], range(len(refs)), "kD",
                ms=6, mfc="none", label="paper (case 2)")
    ax.axvline(0, color="0.5", lw=0.8)
    ax.set_yticks(range(len(refs)))
    ax.set_yticklabels([f"{a} {m.upper()} vs {_label(b)}" for a, m, b in refs])
    ax.invert_yaxis()
    ax.set_xlabel("FONTSM-DOB lower by (%), paired over seeds, 95 % bootstrap interval")
    ax.set_title(f"{case}: the paper's eight reductions")
    ax.legend(fontsize=7, loc="best")
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def box_plot(rows: Sequence[dict], case: str, scenarios: Sequence[str], controllers: Sequence[str],
             path: Path) -> bool:
    ok = [r for r in rows if r["status"] == OK and r["case"] == case and r["scenario"] in scenarios]
    if not ok:
        return False
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(max(6.0, 1.6 * len(scenarios) * len(controllers) / 1.5), 3.8),
                             sharey=False)
    for ax, m in zip(axes, ("rmse_x", "rmse_z")):
        data, pos, cols = [], [], []
        for i, sc in enumerate(scenarios):
            for j, c in enumerate(controllers):
                v = [r[m] * 1e6 for r in ok if r["scenario"] == sc and r["controller"] == c]
                if v:
                    data.append(v)
                    pos.append(i * (len(controllers) + 1) + j)
                    cols.append(COLORS.get(c, "0.5"))
        if not data:
            continue
        bp = ax.boxplot(data, positions=pos, widths=0.8, patch_artist=True, showfliers=True)
        for patch, col in zip(bp["boxes"], cols):
            patch.set_facecolor(col)
            patch.set_alpha(0.6)
        ax.set_xticks([i * (len(controllers) + 1) + (len(controllers) - 1) / 2 for i in range(len(scenarios))])
        ax.set_xticklabels(scenarios, rotation=20, fontsize=8)
        ax.set_yscale("log")
        ax.set_ylabel(f"{m.replace('_', ' ').upper()} (um)")
        ax.grid(axis="y", alpha=0.3)
    handles = [plt.Rectangle((0, 0), 1, 1, color=COLORS.get(c, "0.5"), alpha=0.6) for c in controllers]
    axes[0].legend(handles, [_label(c) for c in controllers], fontsize=7)
    fig.suptitle(f"{case}: tracking error over seeds")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def ranking_map(rows: Sequence[dict], group: str, axes_names: Sequence[str], case: str,
                controllers: Sequence[str], path: Path) -> dict | None:
    """Grid over the sweep's first two axes: colour = the controller that wins most seeds
    (lowest mean of RMSE x and z), text = its share of seeds."""
    sel = [r for r in rows if r["group"] == group and r["case"] == case]
    if not sel:
        return None
    ax_names = list(axes_names)[:2] if len(axes_names) >= 2 else [axes_names[0], None]
    labs = []
    for a in ax_names:
        seen = []
        if a is not None:
            for r in sel:
                v = r.get(f"sweep.{a}")
                if v not in seen:
                    seen.append(v)
        labs.append(seen or [""])
    win = winners(sel, controllers)
    grid: dict = {}
    for w in win:
        rr = next(r for r in sel if r["scenario"] == w["scenario"])
        i = labs[0].index(rr.get(f"sweep.{ax_names[0]}"))
        j = labs[1].index(rr.get(f"sweep.{ax_names[1]}")) if ax_names[1] else 0
        best = max(w["share"], key=lambda c: w["share"][c])
        grid[(i, j)] = (best, w["share"][best], w["n"])
    plt = _plt()
    from matplotlib.colors import to_rgb
    img = np.ones((len(labs[1]), len(labs[0]), 3))
    for (i, j), (c, share, _) in grid.items():
        base = np.array(to_rgb(COLORS.get(c, "0.5")))
        img[j, i] = 1 - (1 - base) * (0.35 + 0.65 * share)
    fig, ax = plt.subplots(figsize=(1.3 * len(labs[0]) + 2.5, 1.0 * len(labs[1]) + 1.8))
    ax.imshow(img, origin="lower", aspect="auto")
    for (i, j), (c, share, n) in grid.items():
        ax.text(i, j, f"{_label(c)}\n{share:.0%} of {n}", ha="center", va="center", fontsize=7)
    ax.set_xticks(range(len(labs[0])))
    ax.set_xticklabels(labs[0], fontsize=8)
    ax.set_xlabel(ax_names[0])
    ax.set_yticks(range(len(labs[1])))
    ax.set_yticklabels(labs[1], fontsize=8)
    ax.set_ylabel(ax_names[1] or "")
    ax.set_title(f"{group}, {case}: winner (lowest mean RMSE x, z) and its share of seeds",
                 fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {f"{labs[0][i]} | {labs[1][j]}": {"winner": c, "share": s, "n": n}
            for (i, j), (c, s, n) in grid.items()}


# ----------------------------------------------------------------------------- report

def _pct(v):
    return "n/a" if v is None or not math.isfinite(v) else f"{100 * v:.1f} %"


def _ci(c):
    if not math.isfinite(c["ci_low"]):
        return "n/a"
    return f"[{100 * c['ci_low']:.1f}, {100 * c['ci_high']:.1f}] %"


def _p(v):
    if not math.isfinite(v):
        return "n/a"
    return f"{v:.2g}"


def _sci(v):
    return "n/a" if not math.isfinite(v) else f"{v:.3g}"


def write_outputs(st, rows: Sequence[dict], out: Path, info: dict, doc: Path | None = None) -> dict:
    figdir = out / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    comp = comparisons(rows)
    cstats = controller_stats(rows)
    wins = winners(rows, st.controllers)
    plain = [s.name for s in st.scenarios if s.group not in st.sweeps]
    figs: list[tuple[str, str]] = []
    for case in st.cases:
        p = figdir / f"forest_{case}.png"
        if COMPARE in st.controllers and forest_plot(comp, case, plain, p):
            figs.append((f"{case}: the eight reductions beside the paper's", p.name))
        p = figdir / f"errors_{case}.png"
        if box_plot(rows, case, plain, st.controllers, p):
            figs.append((f"{case}: RMSE over seeds", p.name))
    maps = {}
    for group, axes in st.sweeps.items():
        for case in st.cases:
            p = figdir / f"ranking_{_safe(group)}_{case}.png"
            m = ranking_map(rows, group, axes, case, st.controllers, p)
            if m is not None:
                maps[f"{group}/{case}"] = m
                figs.append((f"{group}, {case}: ranking map", p.name))
    failures = [r for r in rows if r["status"] != OK]
    summary = {
        "study": st.name, "description": st.description, "spec": st.source,
        "profile": st.profile, "cases": list(st.cases), "controllers": list(st.controllers),
        "seeds": [min(st.seeds), max(st.seeds), len(st.seeds)],
        "scenarios": [{"name": sc.name, "group": sc.group, "axes": dict(sc.axes),
                       "overrides": dict(sc.overrides),
                       "cases": list(sc.cases or st.cases), "seeds": len(sc.seeds or st.seeds)}
                      for sc in st.scenarios],
        "duration": st.duration, "runs": len(rows), "failed": len(failures),
        "failure_reasons": _count([r["reason"] for r in failures]),
        "info": info, "comparisons": comp, "controllers_stats": cstats, "winners": wins,
        "ranking_maps": maps,
        "statistics": "reduction = 1 - geometric mean over seeds of the error ratio "
                      "FONTSM-DOB / baseline; 95 % interval: scipy.stats.bootstrap paired BCa "
                      f"({BOOT_RESAMPLES} resamples); p: scipy.stats.wilcoxon on the log ratios",
    }
    (out / "summary.json").write_text(
        json.dumps(_finite(summary), indent=1, default=_json_default, allow_nan=False) + "\n")
    md = _markdown(st, rows, comp, cstats, wins, figs, info, failures, "figures")
    (out / "report.md").write_text(md)
    if doc is not None:
        doc.parent.mkdir(parents=True, exist_ok=True)
        fdir = doc.parent / doc.stem
        fdir.mkdir(exist_ok=True)
        for _, name in figs:
            shutil.copy2(figdir / name, fdir / name)
        doc.write_text(_markdown(st, rows, comp, cstats, wins, figs, info, failures, doc.stem))
    return summary


def _fmt(v) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return f"{v:g}" if isinstance(v, float) else str(v)


def _safe(s: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in s)


def _count(xs):
    d: dict = {}
    for x in xs:
        d[x] = d.get(x, 0) + 1
    return d


def _finite(o):
    """NaN and infinities as null: summary.json is strict JSON."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {str(k): _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if isinstance(o, (np.floating, np.integer)):
        return _finite(o.item())
    return o


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    return str(o)


def _markdown(st, rows, comp, cstats, wins, figs, info, failures, figrel: str) -> str:
    ex = info.get("execution", {})
    L = [f"# Study: {st.name}", ""]
    if st.description:
        L += [st.description.strip(), ""]
    L += [f"Generated by `uam-study {st.source}` (code version `{info.get('code_version')}`). "
          f"{len(rows)} runs: {len(st.scenarios)} scenario(s) x case(s) x "
          f"{len(st.controllers)} controller(s) x seeds, "
          f"duration {'the case default' if st.duration is None else f'{st.duration:g} s'}, "
          f"profile `{Path(st.profile).name}`. {len(failures)} failed. "
          f"Computed {ex.get('computed', 0)} ({ex.get('cached', 0)} from the cache) on "
          f"{info.get('workers')} worker(s) ({info.get('scheduler')}) in {info.get('wall_s', 0):.0f} s.", ""]
    L += ["| scenario | cases | seeds | overrides |", "|---|---|---|---|"]
    groups_done = set()
    for sc in st.scenarios:
        seeds = sc.seeds or st.seeds
        if sc.group in st.sweeps:
            if sc.group in groups_done:
                continue
            groups_done.add(sc.group)
            n = sum(1 for x in st.scenarios if x.group == sc.group)
            over = f"sweep over {' x '.join(st.sweeps[sc.group])} ({n} cells)"
            name = sc.group
        else:
            over = ", ".join(f"`{k}: {_fmt(v)}`" for k, v in sc.overrides.items()) or "none"
            name = sc.name
        L.append(f"| {name} | {', '.join(sc.cases or st.cases)} | {min(seeds)}..{max(seeds)} "
                 f"({len(seeds)}) | {over} |")
    L.append("")
    L += ["Statistics: for each comparison, the seeds on which both runs finished are paired; "
          "the reduction is 1 - the geometric mean of the per-seed error ratios "
          "(FONTSM-DOB / baseline); the interval is a 95 % paired BCa bootstrap "
          "(`scipy.stats.bootstrap`), p is the Wilcoxon signed-rank test of the log ratios "
          "(`scipy.stats.wilcoxon`), win = share of seeds on which FONTSM-DOB's error is lower. "
          "The paper's numbers are single runs of its Case 2.", ""]
    if "tune" in info:
        L += tune_markdown(info["tune"])
    plain = [s.name for s in st.scenarios if s.group not in st.sweeps]
    for case in st.cases:
        sc_names = [s.name for s in st.scenarios]
        sel = [c for c in comp if c["case"] == case and c["scenario"] in plain]
        if not sel:
            continue
        L += [f"## {case}: FONTSM-DOB lower than the baseline by", ""]
        hdr = "| scenario | axis | metric | baseline | paper | ours | 95 % interval | p | win | n |"
        L += [hdr, "|" + "---|" * 10]
        for c in sorted(sel, key=lambda c: sc_names.index(c["scenario"])):
            paper = "" if c["paper_percent"] is None else f"{c['paper_percent']:.2f} %"
            L.append(f"| {c['scenario']} | {c['axis']} | {c['metric'].upper()} | {_label(c['baseline'])} | "
                     f"{paper} | {_pct(c['estimate'])} | {_ci(c)} | {_p(c['p_wilcoxon'])} | "
                     f"{_pct(c['win_rate'])} | {c['n']} |")
        L.append("")
    for group, axes in st.sweeps.items():
        cells = [s.name for s in st.scenarios if s.group == group]
        sel = [w for w in wins if w["scenario"] in cells]
        if not sel:
            continue
        L += [f"## {group}: share of seeds each controller wins (lowest mean of RMSE x and z)", "",
              "| " + " | ".join(axes) + " | case | " + " | ".join(_label(c) for c in st.controllers)
              + " | n |", "|" + "---|" * (len(axes) + 2 + len(st.controllers))]
        for w in sel:
            sc = next(s for s in st.scenarios if s.name == w["scenario"])
            coords = dict(sc.axes)
            L.append("| " + " | ".join(coords[a] for a in axes) + f" | {w['case']} | "
                     + " | ".join(_pct(w["share"].get(c, math.nan)) for c in st.controllers)
                     + f" | {w['n']} |")
        L.append("")
    L += ["## Per controller (median over seeds of finished runs)", "",
          "| scenario | case | controller | runs | failed | RMSE x | RMSE z | STD x | STD z | "
          "u TV x | u TV z | saturation | wins |", "|" + "---|" * 13]
    share = {(w["scenario"], w["case"]): w["share"] for w in wins}
    for d in cstats:
        w = share.get((d["scenario"], d["case"]), {}).get(d["controller"], math.nan)
        L.append(f"| {d['scenario']} | {d['case']} | {_label(d['controller'])} | {d['runs']} | "
                 f"{d['failed']} | {_sci(d['rmse_x_median'])} | {_sci(d['rmse_z_median'])} | "
                 f"{_sci(d['std_x_median'])} | {_sci(d['std_z_median'])} | "
                 f"{_sci(d['u_tv_x_median'])} | {_sci(d['u_tv_z_median'])} | "
                 f"{_pct(d['sat_frac_median'])} | {_pct(w)} |")
    L += ["", "Errors in m (tracking error Xr - X on the plant's true state), u TV = total "
          "variation of the Cartesian control force over the run (N), saturation = largest "
          "per-joint share of ticks at >= 95 % of the torque limit, wins = share of seeds "
          "with the lowest mean of RMSE x and z among the controllers.", ""]
    if failures:
        L += ["## Failed runs", "", "| reason | runs |", "|---|---:|"]
        for reason, n in sorted(_count([r["reason"] for r in failures]).items(), key=lambda kv: -kv[1]):
            L.append(f"| {reason} | {n} |")
        L.append("")
    if figs:
        L += ["## Figures", ""]
        for title, name in figs:
            L += [f"![{title}]({figrel}/{name})", ""]
    return "\n".join(L) + "\n"
