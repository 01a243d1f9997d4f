"""A study's outputs: runs.csv, the kept data (runs.csv.gz, summary.json), report.md and its
figures (matplotlib, PNG).

Everything the report states is computed from the kept rows (:func:`kept_rows`: floats to
``KEPT_DIGITS`` significant digits), so ``uam-study SPEC --from-data DIR`` gives the same page
from ``DIR/runs.csv.gz`` and ``DIR/summary.json`` alone.

Statistics (scipy.stats and numpy), per scenario and case, for each of the paper's eight
comparisons (x/z, STD/RMSE, FONTSM-DOB against PD-LESO and against FONTSM), paired by seed over
every seed on which both controllers ran:

* a failed run is never dropped: it counts with the worst value of the metric among all runs
  of its scenario and case (:func:`worst_values`), so it ranks last;
* the reduction ``1 - gm(dob_i / base_i)``, one minus the geometric mean of the per-seed error
  ratios (a ratio of errors is what the paper's percentages are; the geometric mean is the
  mean of log ratios, so a seed that halves an error and one that doubles it cancel);
* its 95 % interval from ``scipy.stats.bootstrap`` with ``paired=True`` (BCa, 9999
  resamples, fixed generator; percentile where BCa degenerates, marked), or ``nan`` with
  fewer than 3 pairs;
* the two-sided sign-flip permutation test of the per-seed log ratios (:func:`sign_flip_pvalue`:
  the test of the estimate's own quantity, their mean), and Holm's adjustment over all the
  report's tests (:func:`holm`);
* the same effect in length: the difference of the geometric means, in m and in joint-encoder
  counts at the gripper (:func:`sensor_resolution`);
* the share of seeds on which FONTSM-DOB's error is the lower one, with its Wilson interval.
"""
from __future__ import annotations

import csv
import json
import math
import shutil
import warnings
from collections import defaultdict
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from scipy import stats

from uam_control import registry
from uam_control.config import config_dir, read_params_file
from uam_control.metrics import CONTROLLER_LABELS, PAPER_CASE2_REDUCTIONS
from uam_sim.study.spec import load_profile
from uam_sim.study.tune import tune_markdown

OK = "ok"
COMPARE = "fontsm_dob"
BOOT_RESAMPLES = 9999
#: Monte Carlo draws of the sign-flip permutation test (exact below 2**n <= this).
PERM_RESAMPLES = 99999
#: The level at which the report reads a Holm-adjusted p.
ALPHA = 0.05


# ----------------------------------------------------------------------------- csv

def write_csv(rows: Sequence[dict], path: Path) -> None:
    with open(path, "w", newline="") as fh:
        _write_csv_fh(rows, fh)


def _write_csv_fh(rows: Sequence[dict], fh) -> None:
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
    w = csv.DictWriter(fh, fieldnames=cols, restval="")
    w.writeheader()
    for r in rows:
        w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})


def read_csv(path: Path) -> list[dict]:
    """The rows of a runs.csv (or a kept, gzipped runs.csv.gz)."""
    if str(path).endswith(".gz"):
        import gzip
        with gzip.open(path, "rt", newline="") as fh:
            return _read_csv_fh(fh)
    with open(path, newline="") as fh:
        return _read_csv_fh(fh)


def _read_csv_fh(fh) -> list[dict]:
    out = []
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


def sign_flip_pvalue(x: np.ndarray, *, n_resamples: int = PERM_RESAMPLES, seed: int = 0) -> float:
    """Two-sided sign-flip permutation test of ``mean(x) = 0`` (x: paired differences, here
    the per-seed log ratios): the null distribution flips the sign of each element
    independently.

    The same test, and the same p-value definition, as ``scipy.stats.permutation_test((x,),
    np.mean, permutation_type='samples')`` (``p = 2 min(P(T >= t), P(T <= t))``, clipped to
    1; exact over all ``2**n`` sign vectors when ``2**n <= n_resamples``, else Monte Carlo
    with ``n_resamples`` draws from ``default_rng(seed)`` and the ``+1`` correction). Written
    out with numpy because scipy takes about 1 s per test at 10^5 resamples here, and a report
    has 80 tests; test_study.py checks it against scipy's. When every element has the same
    sign only the identity and the full flip reach ``|t|``, so p is exactly ``2**(1 - n)``.
    """
    x = np.asarray(x, float)
    n = x.size
    if n == 0 or not np.any(x):
        return math.nan
    obs = float(np.mean(x))
    gamma = abs(obs) * 1e-12          # as scipy: rounding of equal sums is not "more extreme"
    if np.all(x > 0) or np.all(x < 0):
        return min(1.0, 2.0 ** (1 - n))
    if 2 ** n <= n_resamples:         # exact: every sign vector once
        flips = ((np.arange(2 ** n)[:, None] >> np.arange(n)) & 1).astype(bool)
        null = (x.sum() - 2.0 * (flips @ x)) / n
        ge = np.mean(null >= obs - gamma)
        le = np.mean(null <= obs + gamma)
        return float(min(1.0, 2.0 * min(ge, le)))
    rng = np.random.default_rng(seed)
    ge = le = 0
    left = n_resamples
    while left:
        b = min(left, 20000)
        flips = rng.random((b, n)) < 0.5
        null = (x.sum() - 2.0 * (flips @ x)) / n
        ge += int(np.count_nonzero(null >= obs - gamma))
        le += int(np.count_nonzero(null <= obs + gamma))
        left -= b
    return float(min(1.0, 2.0 * min(ge + 1, le + 1) / (n_resamples + 1)))


def holm(pvalues: Sequence[float]) -> np.ndarray:
    """Holm's step-down adjusted p-values (family = the finite entries; NaN stays NaN):
    the i-th smallest of m is multiplied by (m - i + 1), then made non-decreasing in that
    order and clipped to 1. A test is rejected at level alpha iff its adjusted p <= alpha."""
    p = np.asarray(pvalues, float)
    out = np.full(p.shape, math.nan)
    ok = np.flatnonzero(np.isfinite(p))
    m = ok.size
    if m == 0:
        return out
    order = ok[np.argsort(p[ok], kind="stable")]
    adj = np.maximum.accumulate((m - np.arange(m)) * p[order])
    out[order] = np.minimum(adj, 1.0)
    return out


def wilson(k: int, n: int) -> tuple[float, float]:
    """95 % Wilson score interval of a share k / n (``scipy.stats.binomtest``)."""
    if n <= 0:
        return math.nan, math.nan
    ci = stats.binomtest(int(k), int(n)).proportion_ci(0.95, method="wilson")
    return float(ci.low), float(ci.high)


def paired_reduction(dob: np.ndarray, base: np.ndarray) -> dict:
    """Reduction of ``dob`` relative to ``base`` (same seeds, positive errors): estimate,
    95 % paired bootstrap interval (and whether BCa or its percentile fallback gave it), the
    sign-flip permutation p of the log ratios, the seeds lower and higher, the win share with
    its Wilson interval, the difference of the geometric means ``gm(base) - gm(dob)`` (the
    reduction times the baseline's geometric mean: the estimate in the errors' unit), n."""
    dob, base = np.asarray(dob, float), np.asarray(base, float)
    keep = (dob > 0) & (base > 0) & np.isfinite(dob) & np.isfinite(base)
    dob, base = dob[keep], base[keep]
    n = int(dob.size)
    out = {"n": n, "estimate": math.nan, "ci_low": math.nan, "ci_high": math.nan,
           "ci_method": None, "p_perm": math.nan, "n_lower": int(np.sum(dob < base)),
           "n_higher": int(np.sum(dob > base)), "win_rate": math.nan, "win_low": math.nan,
           "win_high": math.nan, "diff": math.nan,
           "mean_dob": float(np.mean(dob)) if n else math.nan,
           "mean_base": float(np.mean(base)) if n else math.nan}
    if n == 0:
        return out
    out["estimate"] = float(_reduction(dob, base))
    # the estimate in length: gm(base) - gm(dob) = gm(base) * reduction (same sign)
    out["diff"] = float(np.exp(np.mean(np.log(base))) - np.exp(np.mean(np.log(dob))))
    out["win_rate"] = out["n_lower"] / n
    out["win_low"], out["win_high"] = wilson(out["n_lower"], n)
    logr = np.log(dob) - np.log(base)
    if n >= 3 and np.ptp(logr) > 0:
        method = "BCa"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = stats.bootstrap((dob, base), _reduction, paired=True, vectorized=True,
                                  n_resamples=BOOT_RESAMPLES, confidence_level=0.95,
                                  method="BCa", rng=np.random.default_rng(0))
        lo, hi = res.confidence_interval
        if not (math.isfinite(lo) and math.isfinite(hi)):   # BCa degenerate: percentile
            method = "percentile"
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = stats.bootstrap((dob, base), _reduction, paired=True, vectorized=True,
                                      n_resamples=BOOT_RESAMPLES, method="percentile",
                                      rng=np.random.default_rng(0))
            lo, hi = res.confidence_interval
        out["ci_low"], out["ci_high"], out["ci_method"] = float(lo), float(hi), method
    out["p_perm"] = sign_flip_pvalue(logr)
    return out


def _order(rows: Sequence[dict]) -> list[tuple]:
    order: list = []
    for r in rows:
        k = (r["scenario"], r["case"])
        if k not in order:
            order.append(k)
    return order


def _all_cells(rows: Sequence[dict]) -> dict:
    """(scenario, case) -> controller -> seed -> row (every run, failed or not)."""
    cells: dict = defaultdict(lambda: defaultdict(dict))
    for r in rows:
        cells[(r["scenario"], r["case"])][r["controller"]][r["seed"]] = r
    return cells


def _value(r: dict, m: str) -> float:
    v = r.get(m, "")
    return float(v) if v != "" and v is not None else math.nan


def worst_values(cell: Mapping[str, Mapping[int, dict]], metric: str) -> float:
    """The value a failed run counts with: the largest ``metric`` of any run of the cell
    (scenario and case: every controller and seed, failed runs included where they have
    one), so a failure ranks last, ties another failure and loses to every other run."""
    vals = [_value(r, metric) for by in cell.values() for r in by.values()]
    vals = [v for v in vals if math.isfinite(v)]
    return max(vals) if vals else math.nan


def comparisons(rows: Sequence[dict], scenarios: Sequence[str] | None = None) -> list[dict]:
    """The eight paper comparisons per scenario and case (see the module docstring), every
    seed on which both controllers ran, a failed run counted with :func:`worst_values`; then
    Holm's adjustment over all of them (the family: the report prints exactly these). Only
    the named ``scenarios`` if given (a report: those outside a sweep)."""
    out = []
    cells = _all_cells(rows)
    for key in _order(rows):
        if scenarios is not None and key[0] not in scenarios:
            continue
        by = cells.get(key, {})
        dob = by.get(COMPARE, {})
        for ref in PAPER_CASE2_REDUCTIONS:
            base = by.get(ref["baseline"])
            if base is None or not dob:
                continue
            m = f"{ref['metric']}_{ref['axis']}"
            worst = worst_values(by, m)
            seeds = sorted(set(dob) & set(base))
            fa = [dob[s]["status"] != OK for s in seeds]
            fb = [base[s]["status"] != OK for s in seeds]
            a = np.array([worst if f else _value(dob[s], m) for s, f in zip(seeds, fa)])
            b = np.array([worst if f else _value(base[s], m) for s, f in zip(seeds, fb)])
            res = paired_reduction(a, b)
            out.append({"scenario": key[0], "case": key[1], "axis": ref["axis"],
                        "metric": ref["metric"], "baseline": ref["baseline"],
                        "paper_percent": ref["paper_percent"] if key[1] == "case2" else None,
                        "failed_dob": int(sum(fa)), "failed_base": int(sum(fb)),
                        "failed_value": worst if any(fa) or any(fb) else None, **res})
    for c, ph in zip(out, holm([c["p_perm"] for c in out])):
        c["p_holm"] = float(ph)
    return out


def controller_stats(rows: Sequence[dict]) -> list[dict]:
    """Per scenario, case and controller: runs, failures, median and mean of each metric
    over the finished runs."""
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
    mean of RMSE x and RMSE z, over every seed on which all of them ran; a failed run ranks
    last (a seed on which every controller failed is won by none), with 95 % Wilson
    intervals."""
    out = []
    cells = _all_cells(rows)
    for key in _order(rows):
        by = cells[key]
        present = [c for c in controllers if c in by]
        if not present:
            continue
        seeds = sorted(set.intersection(*(set(by[c]) for c in present)))
        wins = dict.fromkeys(present, 0)
        none = 0
        for s in seeds:
            score = {c: (0.5 * (by[c][s]["rmse_x"] + by[c][s]["rmse_z"])
                         if by[c][s]["status"] == OK else math.inf) for c in present}
            best = min(score.values())
            if not math.isfinite(best):
                none += 1
                continue
            wins[min(score, key=score.get)] += 1
        n = len(seeds)
        out.append({"scenario": key[0], "case": key[1], "n": n, "none": none,
                    "failed": {c: sum(by[c][s]["status"] != OK for s in seeds) for c in present},
                    "wins": wins,
                    "share": {c: (wins[c] / n if n else math.nan) for c in present},
                    "share_ci": {c: wilson(wins[c], n) for c in present}})
    return out


def sensor_resolution(st) -> dict:
    """One joint-encoder count at the gripper, from the study's own configuration: the
    finest joint encoder among its scenarios (``sensing.joint_encoder_bits``), or
    config/realistic.yaml's when none has one, over the arm's reach (the link lengths and
    the tool: one count of joint 1 with the arm stretched, the largest move one count of any
    joint can make)."""
    best = None
    for sc in st.scenarios:
        cfg = load_profile(st.profile, sc.overrides)
        bits = int(cfg.sensing.joint_encoder_bits)
        if bits > 0 and (best is None or bits > best[0]):
            best = (bits, cfg, f"scenario {sc.name}")
    if best is None:
        real = read_params_file(config_dir() / "realistic.yaml")["/**"]
        bits = int(real["sensing"]["joint_encoder_bits"])
        best = (bits, load_profile(st.profile, {}), "config/realistic.yaml")
    bits, cfg, source = best
    reach = float(sum(cfg.arm.link_lengths) + cfg.arm.tool_length)
    return {"bits": bits, "reach_m": reach, "count_m": reach * 2 * math.pi / 2 ** bits,
            "source": source}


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


# ----------------------------------------------------------------------------- kept data

#: Significant digits of a float in the kept runs (``runs.csv.gz``): far below any effect the
#: report resolves, and the report is always computed from the kept values themselves, so
#: the published page and its data agree exactly.
KEPT_DIGITS = 8
#: Columns of a run that the kept data leaves out (wall time: no table uses it).
KEPT_DROP = ("wall_s",)
KEPT_RUNS = "runs.csv.gz"
KEPT_SUMMARY = "summary.json"


def kept_rows(rows: Sequence[dict]) -> list[dict]:
    """The rows as kept: floats to KEPT_DIGITS significant digits, KEPT_DROP left out."""
    out = []
    for r in rows:
        out.append({k: (float(f"{v:.{KEPT_DIGITS}g}") if isinstance(v, float) else v)
                    for k, v in r.items() if k not in KEPT_DROP})
    return out


def write_kept(rows: Sequence[dict], summary: dict, folder: Path) -> None:
    """``folder/runs.csv.gz`` (gzip without a timestamp: the same data, the same bytes) and
    ``folder/summary.json``."""
    import gzip
    import io
    folder.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    _write_csv_fh(kept_rows(rows), buf)
    with open(folder / KEPT_RUNS, "wb") as raw, \
            gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0, compresslevel=9) as gz:
        gz.write(buf.getvalue().encode())
    (folder / KEPT_SUMMARY).write_text(_summary_json(summary))


def read_kept(folder: Path) -> tuple[list[dict], dict]:
    """The kept rows and summary of a published study (``folder`` as written by
    :func:`write_kept`, or its runs.csv.gz)."""
    folder = Path(folder)
    if folder.suffix == ".gz" or folder.is_file():
        folder = folder.parent
    return read_csv(folder / KEPT_RUNS), json.loads((folder / KEPT_SUMMARY).read_text())


# ----------------------------------------------------------------------------- report

def _pct(v):
    return "n/a" if v is None or not math.isfinite(v) else f"{100 * v:.1f} %"


def _ci(c):
    if not math.isfinite(c["ci_low"]):
        return "n/a"
    mark = " †" if c.get("ci_method") == "percentile" else ""
    return f"[{100 * c['ci_low']:.1f}, {100 * c['ci_high']:.1f}] %{mark}"


def _p(v):
    if v is None or not math.isfinite(v):
        return "n/a"
    return f"{v:.2g}"


def _sci(v):
    return "n/a" if not math.isfinite(v) else f"{v:.3g}"


def _length(v):
    """A length in m as um or mm, three significant digits."""
    if v is None or not math.isfinite(v):
        return "n/a"
    return f"{v * 1e6:.3g} um" if abs(v) < 1e-3 else f"{v * 1e3:.3g} mm"


def _share(k, n, ci):
    if not n:
        return "n/a"
    return f"{100 * k / n:.0f} % [{100 * ci[0]:.0f}, {100 * ci[1]:.0f}]"


def same_sign(c: dict) -> str | None:
    """'n of n lower' (or 'higher') when every seed of a comparison has the same sign."""
    if c["n"] and c["n_lower"] == c["n"]:
        return f"{c['n']} of {c['n']} lower"
    if c["n"] and c["n_higher"] == c["n"]:
        return f"{c['n']} of {c['n']} higher"
    return None


def _pcell(c):
    return same_sign(c) or _p(c["p_perm"])


def is_finding(c: dict) -> bool:
    """A row the report reads as a difference: Holm-adjusted p at most ALPHA."""
    return c.get("p_holm") is not None and math.isfinite(c["p_holm"]) and c["p_holm"] <= ALPHA


def figure_plan(st, rows: Sequence[dict], comp: Sequence[dict],
                info: Mapping | None = None) -> list[tuple[str, str, Any]]:
    """The report's figures: (title, file name, draw(path) -> anything), in page order."""
    plain = [s.name for s in st.scenarios if s.group not in st.sweeps]
    plan: list = []
    if info and info.get("tune") and info["tune"].get("pareto"):
        from uam_sim.study.tune import tune_figure
        plan.append(("tuning: error-effort Pareto fronts and budget curves", "tuning.png",
                     lambda p: tune_figure(info["tune"], p)))
    for case in st.cases:
        if COMPARE in st.controllers and any(c["case"] == case and c["scenario"] in plain
                                             for c in comp):
            plan.append((f"{case}: the eight reductions beside the paper's", f"forest_{case}.png",
                         lambda p, case=case: forest_plot(comp, case, plain, p)))
        if any(r["status"] == OK and r["case"] == case and r["scenario"] in plain for r in rows):
            plan.append((f"{case}: RMSE over seeds", f"errors_{case}.png",
                         lambda p, case=case: box_plot(rows, case, plain, st.controllers, p)))
    for group, axes in st.sweeps.items():
        for case in st.cases:
            if any(r["group"] == group and r["case"] == case for r in rows):
                plan.append((f"{group}, {case}: ranking map", f"ranking_{_safe(group)}_{case}.png",
                             lambda p, group=group, axes=axes, case=case:
                             ranking_map(rows, group, axes, case, st.controllers, p)))
    return plan


STATISTICS = ("reduction = 1 - geometric mean over seeds of the error ratio FONTSM-DOB / "
              "baseline, over every seed on which both ran, a failed run counted with the worst "
              "value of its scenario and case; 95 % interval: scipy.stats.bootstrap paired BCa "
              f"({BOOT_RESAMPLES} resamples), percentile where BCa degenerates; p: two-sided "
              f"sign-flip permutation test of the log ratios ({PERM_RESAMPLES} Monte Carlo "
              "draws, seed 0, exact when every seed has the same sign), Holm-adjusted over the "
              "report's tests; win shares with 95 % Wilson intervals")


def summarize(st, rows: Sequence[dict], info: dict) -> dict:
    """Everything the report states, computed from ``rows`` (the kept rows) and ``info``
    (how the runs were made); written as summary.json."""
    comp = comparisons(rows, [s.name for s in st.scenarios if s.group not in st.sweeps])
    cstats = controller_stats(rows)
    wins = winners(rows, st.controllers)
    failures = [r for r in rows if r["status"] != OK]
    return {
        "study": st.name, "description": st.description, "spec": st.source,
        "profile": st.profile, "cases": list(st.cases), "controllers": list(st.controllers),
        "seeds": [min(st.seeds), max(st.seeds), len(st.seeds)],
        "scenarios": [{"name": sc.name, "group": sc.group, "axes": dict(sc.axes),
                       "overrides": dict(sc.overrides),
                       "cases": list(sc.cases or st.cases), "seeds": len(sc.seeds or st.seeds)}
                      for sc in st.scenarios],
        "duration": st.duration, "runs": len(rows), "failed": len(failures),
        "failure_reasons": _count([r["reason"] for r in failures]),
        "info": info, "resolution": sensor_resolution(st),
        "tests": len(comp), "findings": sum(is_finding(c) for c in comp),
        "comparisons": comp, "controllers_stats": cstats, "winners": wins,
        "statistics": STATISTICS,
        "data": {"runs": KEPT_RUNS, "digits": KEPT_DIGITS, "dropped": list(KEPT_DROP)},
    }


def _summary_json(summary: dict) -> str:
    return json.dumps(_finite(summary), indent=1, default=_json_default, allow_nan=False) + "\n"


def doc_data(doc: Path) -> str:
    """How a report names the folder of its kept data: docs/study.md -> 'docs/study'."""
    return f"{doc.parent.name}/{doc.stem}" if doc.parent.name else doc.stem


def render(st, rows: Sequence[dict], info: dict, doc: Path) -> tuple[str, dict]:
    """The markdown of ``doc`` and its summary, from ``rows`` (as kept) and ``info``: no
    files written, no figures drawn (their links only)."""
    rows = kept_rows(rows)
    summary = summarize(st, rows, info)
    figs = [(t, n) for t, n, _ in figure_plan(st, rows, summary["comparisons"], info)]
    return _markdown(st, rows, summary, figs, doc.stem, doc_data(doc)), summary


def write_outputs(st, rows: Sequence[dict], out: Path | None, info: dict,
                  doc: Path | None = None) -> dict:
    """The kept data (:func:`write_kept`), report.md and figures/ in ``out``; with ``doc``, the report also as that
    file, its figures and its kept data (:func:`write_kept`) in the folder beside it of the
    same stem (docs/study.md -> docs/study/). Everything is computed from the kept rows
    (:func:`kept_rows`)."""
    rows = kept_rows(rows)
    summary = summarize(st, rows, info)
    plan = figure_plan(st, rows, summary["comparisons"], info)
    figs = [(t, n) for t, n, _ in plan]
    dirs = []
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_kept(rows, summary, out)
        (out / "report.md").write_text(_markdown(st, rows, summary, figs, "figures", str(out)))
        dirs.append(out / "figures")
    if doc is not None:
        fdir = doc.parent / doc.stem
        write_kept(rows, summary, fdir)
        doc.write_text(_markdown(st, rows, summary, figs, doc.stem, doc_data(doc)))
        dirs.append(fdir)
    if dirs:
        dirs[0].mkdir(parents=True, exist_ok=True)
        for _, name, draw in plan:
            draw(dirs[0] / name)
            for d in dirs[1:]:
                shutil.copy2(dirs[0] / name, d / name)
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


def _statistics_paragraph(st, summary) -> list[str]:
    res = summary["resolution"]
    comp = summary["comparisons"]
    m, k = summary["tests"], summary["findings"]
    below = sum(1 for c in comp if math.isfinite(c["diff"])
                and abs(c["diff"]) < res["count_m"])
    nfail = sum(1 for c in comp if c["failed_dob"] or c["failed_base"])
    return [
        "Statistics. Each row pairs FONTSM-DOB and the baseline by seed (the controllers of a "
        "seed see the same disturbance realisation) over every seed on which both ran (n). "
        "A failed run is never dropped: it counts with the worst value of the metric among all "
        "runs of its scenario and case (every controller and seed), so it ranks last, loses to "
        "every finished run and ties another failure; *failed* gives FONTSM-DOB's and the "
        f"baseline's failed runs among the n ({nfail} of {m} rows have one). "
        "*ours* is 1 - the geometric mean of the per-seed error ratios FONTSM-DOB / baseline; "
        f"its 95 % interval a paired BCa bootstrap (`scipy.stats.bootstrap`, {BOOT_RESAMPLES} "
        "resamples, fixed generator; † where BCa degenerated and the percentile interval is "
        "shown). *p* is the two-sided sign-flip permutation test of the per-seed log ratios, "
        "the quantity the estimate averages (Monte Carlo with "
        f"{PERM_RESAMPLES} draws, seed 0); where every seed has the same sign it says so "
        "(\"100 of 100 lower\": the exact p is then 2^(1-n)). *Holm p* is adjusted by Holm's "
        f"step-down method over the report's {m} tests; {k} of {m} rows have a Holm p of at "
        f"most {ALPHA:g}, the level at which the text reads a difference. "
        "*difference* is the geometric mean over seeds of the baseline's error minus "
        "FONTSM-DOB's (the reduction times the baseline's geometric mean: positive where "
        "FONTSM-DOB is lower), in the metric's unit and in encoder counts: one count of the "
        f"{res['bits']}-bit joint encoder ({res['source']}) at the gripper is 2 pi / "
        f"2^{res['bits']} rad over the arm's reach of {res['reach_m']:g} m "
        f"(links and tool), {_length(res['count_m'])}; {below} of {m} differences are "
        "smaller than one count. *lower on* is the share of seeds on which FONTSM-DOB's "
        "error is the lower, with its 95 % Wilson interval. The paper's numbers are single "
        "runs of its Case 2.", ""]


def _markdown(st, rows, summary, figs, figrel: str, data: str) -> str:
    info = summary["info"]
    comp, cstats, wins = summary["comparisons"], summary["controllers_stats"], summary["winners"]
    failures = [r for r in rows if r["status"] != OK]
    ex = info.get("execution", {})
    L = [f"# Study: {st.name}", ""]
    if st.description:
        L += [st.description.strip(), ""]
    L += [f"Generated by `uam-study {st.source}` (code version `{info.get('code_version')}`); "
          f"recomputed from its kept runs (`{data}/{KEPT_RUNS}`, `{data}/{KEPT_SUMMARY}`) by "
          f"`uam-study {st.source} --from-data {data}`. "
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
    L += _statistics_paragraph(st, summary)
    if "tune" in info:
        L += tune_markdown(info["tune"])
    count = summary["resolution"]["count_m"]
    plain = [s.name for s in st.scenarios if s.group not in st.sweeps]
    for case in st.cases:
        sc_names = [s.name for s in st.scenarios]
        sel = [c for c in comp if c["case"] == case and c["scenario"] in plain]
        if not sel:
            continue
        L += [f"## {case}: FONTSM-DOB lower than the baseline by", ""]
        hdr = ("| scenario | axis | metric | baseline | paper | ours | 95 % interval | difference "
               "| p | Holm p | lower on | n | failed |")
        L += [hdr, "|" + "---|" * 13]
        for c in sorted(sel, key=lambda c: sc_names.index(c["scenario"])):
            paper = "" if c["paper_percent"] is None else f"{c['paper_percent']:.2f} %"
            diff = (f"{_length(c['diff'])} ({c['diff'] / count:.2g} counts)"
                    if math.isfinite(c["diff"]) else "n/a")
            L.append(f"| {c['scenario']} | {c['axis']} | {c['metric'].upper()} | {_label(c['baseline'])} | "
                     f"{paper} | {_pct(c['estimate'])} | {_ci(c)} | {diff} | {_pcell(c)} | "
                     f"{_p(c['p_holm'])} | "
                     f"{_share(c['n_lower'], c['n'], (c['win_low'], c['win_high']))} | {c['n']} | "
                     f"{c['failed_dob']}/{c['failed_base']} |")
        L.append("")
    for group, axes in st.sweeps.items():
        cells = [s.name for s in st.scenarios if s.group == group]
        sel = [w for w in wins if w["scenario"] in cells]
        if not sel:
            continue
        L += [f"## {group}: share of seeds each controller wins (lowest mean of RMSE x and z)", "",
              "A failed run ranks last; a seed on which every controller failed is won by none. "
              "95 % Wilson intervals in brackets.", "",
              "| " + " | ".join(axes) + " | case | " + " | ".join(_label(c) for c in st.controllers)
              + " | none | n | failed (" + "/".join(_label(c) for c in st.controllers) + ") |",
              "|" + "---|" * (len(axes) + 5 + len(st.controllers))]
        for w in sel:
            sc = next(s for s in st.scenarios if s.name == w["scenario"])
            coords = dict(sc.axes)
            L.append("| " + " | ".join(coords[a] for a in axes) + f" | {w['case']} | "
                     + " | ".join(_share(w["wins"][c], w["n"], w["share_ci"][c])
                                  if c in w["wins"] else "n/a" for c in st.controllers)
                     + f" | {w['none']} | {w['n']} | "
                     + "/".join(str(w["failed"].get(c, 0)) for c in st.controllers) + " |")
        L.append("")
    L += ["## Per controller (median over seeds of finished runs)", "",
          "| scenario | case | controller | runs | failed | RMSE x | RMSE z | STD x | STD z | "
          "u TV x | u TV z | saturation | wins |", "|" + "---|" * 13]
    wmap = {(w["scenario"], w["case"]): w for w in wins}
    for d in cstats:
        w = wmap.get((d["scenario"], d["case"]))
        ws = (_share(w["wins"][d["controller"]], w["n"], w["share_ci"][d["controller"]])
              if w and d["controller"] in w["wins"] else "n/a")
        L.append(f"| {d['scenario']} | {d['case']} | {_label(d['controller'])} | {d['runs']} | "
                 f"{d['failed']} | {_sci(d['rmse_x_median'])} | {_sci(d['rmse_z_median'])} | "
                 f"{_sci(d['std_x_median'])} | {_sci(d['std_z_median'])} | "
                 f"{_sci(d['u_tv_x_median'])} | {_sci(d['u_tv_z_median'])} | "
                 f"{_pct(d['sat_frac_median'])} | {ws} |")
    L += ["", "Errors in m (tracking error Xr - X on the plant's true state), u TV = total "
          "variation of the Cartesian control force over the run (N), saturation = largest "
          "per-joint share of ticks at >= 95 % of the torque limit, wins = share of seeds "
          "with the lowest mean of RMSE x and z among the controllers (a failed run ranks "
          "last), with its 95 % Wilson interval.", ""]
    if failures:
        L += ["## Failed runs", "", "| scenario | case | controller | failed | reason |",
              "|---|---|---|---:|---|"]
        by: dict = {}
        for r in failures:
            by.setdefault((r["scenario"], r["case"], r["controller"]), []).append(r["reason"])
        for (sc, case, ctrl), reasons in by.items():
            kinds = _count([x.split(":")[0] for x in reasons])
            L.append(f"| {sc} | {case} | {_label(ctrl)} | {len(reasons)} | "
                     + "; ".join(f"{k} ({v})" for k, v in kinds.items()) + " |")
        L.append("")
    if figs:
        L += ["## Figures", ""]
        for title, name in figs:
            L += [f"![{title}]({figrel}/{name})", ""]
    return "\n".join(L) + "\n"
