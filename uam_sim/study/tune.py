"""Fair gain tuning as a study: the same budget, sampler and objective for every controller.

The ``tune`` section of a study spec::

    tune:
      budget: 32                      # evaluations (gain points) per controller
      seeds: {first: 1000, count: 3}  # training seeds: must not meet the study's seeds
      validation:                     # optional: the `top` best training points run again on
        seeds: {first: 1100, count: 30}   # these seeds (disjoint from training and study
        top: 5                            # seeds), and the best there is chosen
      scenarios: [nominal]            # the study's scenarios to train on (default: the first)
      cases: [case2]                  # default: the study's cases
      duration: null                  # s; default: the study's
      max_saturation: 0.01            # largest per-joint share of ticks at >= 95 % of tau_max
      max_effort: 150.0               # N/s: total variation of u per second of run, either axis;
                                      # null: no limit (the Pareto fronts give the trade-off)
      spaces:                         # optional; default: uam_sim.study.spec.SPACES
        pd_leso: {controller.pd_leso.omega_c: [10, 800], controller.pd_leso.omega_o: [30, 3000]}

Sampler: for each controller, the first ``budget`` points of one scrambled Sobol sequence
(``scipy.stats.qmc.Sobol``, seed 0) in the unit cube of its gains, mapped to log-uniform
ranges (x and z get the same value). Every point is evaluated on every training scenario,
case and seed, through the study engine (cache, Dask). A gain two controllers share
(``controller.dob.gain``: one observer per run) is tuned by the first of them in the study's
order; the others are tuned after it, with its chosen value held.

Objective (lower is better): the mean over the training runs of (RMSE x + RMSE z) / 2 of the
tracking error Xr - X. A point is infeasible when any of its runs fails, when a run saturates
more than ``max_saturation`` of its ticks, or when its control effort, the total variation
of the Cartesian force u per second, exceeds ``max_effort`` on either axis. Each
controller's chosen point (the best feasible one, or with ``validation`` the best of the top
points on the validation seeds) is written to ``DIR/profile_tuned.yaml``; a controller with
no feasible point keeps the study profile's gains (and the report says so). The scenarios of
the study then run with that profile on the study's seeds, which the tuning never saw.

Reported beside the chosen points: each controller's error-effort Pareto front over its
points (:func:`pareto_front`: the sweep of an effort cap over the same evaluations), its
budget curve (:func:`budget_curve`: the best objective after n evaluations) and the gains that
sit at an edge of their range (:func:`edges`), with a figure of the first two.
"""
from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
from scipy.stats import qmc

from uam_control.config import flatten, load_config, to_dict
from uam_sim.batch import STATUS_OK
from uam_sim.study.engine import execute, make_runs
from uam_sim.study.spec import Scenario, Study, load_profile


def candidates(space: dict, budget: int) -> list[dict]:
    """The first ``budget`` points of a scrambled Sobol sequence (seed 0), log-uniform."""
    keys = list(space)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # balance warning when budget is not a power of 2
        u = qmc.Sobol(d=len(keys), scramble=True, seed=0).random(budget)
    lo = np.log10([space[k][0] for k in keys])
    hi = np.log10([space[k][1] for k in keys])
    pts = 10.0 ** (lo + u * (hi - lo))
    return [{k: float(f"{v:.6g}") for k, v in zip(keys, p)} for p in pts]


def _verdict(res: list[dict], duration_of, lim: dict) -> tuple[float, str, dict]:
    """Objective of one point from its runs' results: (J, reason if infeasible, info)."""
    if any(r["status"] != STATUS_OK for r in res):
        bad = next(r for r in res if r["status"] != STATUS_OK)
        return math.inf, f"failed: {bad.get('reason', '')[:80]}", {}
    m = [r["metrics"] for r in res]
    J = float(np.mean([0.5 * (x["rmse_x"] + x["rmse_z"]) for x in m]))
    sat = max(x["sat_frac"] for x in m)
    eff = max(max(x["u_tv_x"], x["u_tv_z"]) / duration_of(r) for x, r in zip(m, res))
    info = {"objective_m": J, "sat_max": sat, "effort_max": eff}
    if sat > lim["max_saturation"]:
        return math.inf, f"saturation {sat:.2%} > {lim['max_saturation']:.2%}", info
    if eff > lim["max_effort"]:
        return math.inf, f"effort {eff:.0f} N/s > {lim['max_effort']:.0f} N/s", info
    return J, "", info


def _setting(key: str, v: float, before: dict):
    """The config value of a tuned scalar ``v``: every element of an array parameter (x and z
    alike, or each joint of a plugin's per-joint gain), or the scalar itself."""
    old = before.get(key)
    return [v] * len(old) if isinstance(old, (list, tuple)) else v


def tune(st: Study, cache, executor, out: Path, *, quiet: bool = False) -> dict:
    """Run the tuning of ``st.tune`` through the engine; write ``out/profile_tuned.yaml``.

    A gain two controllers share (``controller.dob.gain``: one observer serves a run) has one
    value in a profile. The first controller (in the study's order) whose space has it tunes it;
    the others are tuned after it, with its chosen value, over their own gains only."""
    t = st.tune
    base = {s.name: s for s in st.scenarios}
    # the study profile's own gains: the shape a tuned value takes, and the report's "before"
    before = flatten(to_dict(load_profile(st.profile, {})))
    owner: dict = {}
    for c in st.controllers:
        for k in t["spaces"][c]:
            owner.setdefault(k, c)
    first = [c for c in st.controllers if all(owner[k] == c for k in t["spaces"][c])]
    later = [c for c in st.controllers if c not in first]
    spaces = {c: {k: r for k, r in t["spaces"][c].items() if owner[k] == c} for c in st.controllers}
    per, best, shared, ex = {}, {}, {}, []
    for stage in (first, later):
        for c in stage:
            shared[c] = {k: best[owner[k]]["gains"][k] for k in t["spaces"][c]
                         if owner[k] != c and best.get(owner[k])}
        if not stage:
            continue
        p_, b_, e_ = _stage(st, stage, spaces, shared, base, before, cache, executor, quiet)
        per.update(p_)
        best.update(b_)
        ex.append(e_)
    per = {c: per[c] for c in st.controllers}
    best = {c: best[c] for c in st.controllers}
    val = t.get("validation")
    path = out / "profile_tuned.yaml"
    write_profile(path, st, t, best, per, before)
    load_config(path, profile=None)   # the profile must load
    return {"profile_file": str(path.resolve()), "budget": t["budget"],
            "seeds": [min(t["seeds"]), max(t["seeds"]), len(t["seeds"])],
            "scenarios": t["scenarios"], "cases": list(t["cases"]), "duration": t["duration"],
            "max_saturation": t["max_saturation"], "max_effort": t["max_effort"],
            "spaces": {c: {k: list(v) for k, v in sp.items()} for c, sp in spaces.items()},
            "shared": shared,
            "execution": ex, "best": best,
            "feasible": {c: sum(math.isfinite(p["objective_m"]) for p in pts) for c, pts in per.items()},
            "before": {c: {k: before[k] for k in spaces[c]} for c in st.controllers},
            "validation": None if val is None else {"seeds": [min(val["seeds"]), max(val["seeds"]),
                                                              len(val["seeds"])], "top": val["top"]},
            "pareto": {c: pareto_front(pts) for c, pts in per.items()},
            "budget_curve": {c: budget_curve(pts) for c, pts in per.items()},
            "edges": {c: (edges(best[c]["gains"], spaces[c]) if best[c] else {}) for c in st.controllers},
            "points": per}


def _stage(st, ctrls, spaces, shared, base, before, cache, executor, quiet):
    """Tune ``ctrls`` (their ``spaces``; ``shared[c]``: gains held at another controller's
    tuned value): (points per controller, the chosen point per controller, execution info)."""
    t = st.tune
    plan = []   # (controller, index, gains, [runs])
    all_runs = []
    for ctrl in ctrls:
        for i, gains in enumerate(candidates(spaces[ctrl], t["budget"])):
            runs = _point_runs(st, ctrl, f"tune:{ctrl}:{i}", gains, shared, base, before, t["seeds"])
            plan.append((ctrl, i, gains, runs))
            all_runs += runs
    ex = execute(all_runs, cache, executor, batch=st.batch, label=f"{st.name}/tune", quiet=quiet)
    per: dict = {c: [] for c in ctrls}
    for ctrl, i, gains, runs in plan:
        J, why, info = _verdict(_results(runs, cache), lambda r: r["_duration"], t)
        per[ctrl].append({**info, "index": i, "gains": gains, "objective_m": J, "rejected": why})
    val = t.get("validation")
    if val is not None:
        _validate(st, per, val, base, before, cache, executor, quiet, shared)
    best = {}
    for ctrl, pts in per.items():
        feas = [p for p in pts if math.isfinite(p["objective_m"])]
        if val is not None:
            feas = [p for p in feas if math.isfinite(p.get("validation_m", math.inf))]
            best[ctrl] = min(feas, key=lambda p: p["validation_m"]) if feas else None
        else:
            best[ctrl] = min(feas, key=lambda p: p["objective_m"]) if feas else None
    return per, best, ex


def _point_runs(st, ctrl: str, tag: str, gains: dict, shared: dict, base: dict, before: dict, seeds) -> list:
    """The runs of one gain point of ``ctrl`` on the tuning's scenarios and cases and ``seeds``,
    with the gains it shares with another controller held (``shared[ctrl]``)."""
    t = st.tune
    over = {k: _setting(k, v, before) for k, v in {**shared.get(ctrl, {}), **gains}.items()}
    runs = []
    for sname in t["scenarios"]:
        cand = Scenario(f"{tag}:{sname}", "tune", (), {**base[sname].overrides, **over})
        runs += make_runs(st.profile, [cand], t["cases"], [ctrl], seeds, t["duration"])
    return runs


def _results(runs, cache) -> list[dict]:
    """The cached results of ``runs``, each with its duration (s) as ``_duration``."""
    res = []
    for r in runs:
        x = dict(cache.get(r.key))
        d = r.spec.duration if r.spec.duration is not None else dict(r.spec.overrides)[f"{r.spec.case}.duration"]
        x["_duration"] = float(d)
        res.append(x)
    return res


#: A tuned gain whose log-position in its range is within EDGE of an end sits at the edge.
EDGE = 0.05


def _validate(st, per: dict, val: dict, base: dict, before: dict, cache, executor, quiet: bool,
              shared: dict) -> None:
    """The ``val['top']`` best feasible points of each controller (by the training objective)
    again on the validation seeds: each gets ``validation_m`` (inf where a limit fails)."""
    t = st.tune
    plan, all_runs = [], []
    for ctrl, pts in per.items():
        feas = sorted((p for p in pts if math.isfinite(p["objective_m"])), key=lambda p: p["objective_m"])
        for p in feas[:val["top"]]:
            runs = _point_runs(st, ctrl, f"validate:{ctrl}:{p['index']}", p["gains"], shared, base, before,
                               val["seeds"])
            plan.append((p, runs))
            all_runs += runs
    execute(all_runs, cache, executor, batch=st.batch, label=f"{st.name}/validate", quiet=quiet)
    for p, runs in plan:
        J, why, info = _verdict(_results(runs, cache), lambda r: r["_duration"], t)
        p["validation_m"] = J
        p["validation_rejected"] = why


def pareto_front(points) -> list[dict]:
    """The points no other point beats in both the objective and the effort, among those that
    neither failed nor saturated (the effort limit left aside: this is its sweep), by effort."""
    cand = [p for p in points if "effort_max" in p and (p["rejected"] == "" or p["rejected"].startswith("effort"))]
    cand.sort(key=lambda p: (p["effort_max"], p["objective_m"]))
    front, best = [], math.inf
    for p in cand:
        if p["objective_m"] < best:
            best = p["objective_m"]
            front.append({"index": p["index"], "effort_max": p["effort_max"], "objective_m": p["objective_m"],
                          "gains": p["gains"]})
    return front


def budget_curve(points) -> list[float]:
    """The best feasible training objective after each evaluation, in the sampler's order."""
    out, best = [], math.inf
    for p in sorted(points, key=lambda p: p["index"]):
        best = min(best, p["objective_m"])
        out.append(best)
    return out


def edges(gains: dict, space: dict) -> dict:
    """The gains of a point that sit at an edge of their log range: key -> 'low' or 'high'."""
    out = {}
    for k, v in gains.items():
        lo, hi = space[k]
        u = (math.log10(v) - math.log10(lo)) / (math.log10(hi) - math.log10(lo))
        if u < EDGE:
            out[k] = "low"
        elif u > 1 - EDGE:
            out[k] = "high"
    return out


def write_profile(path: Path, st, t: dict, best: dict, per: dict, before: dict) -> None:
    """Every controller.* key of the study profile, the tuned gains replaced: a profile file
    complete over config/uam.yaml (``load_config(path, profile=None)``, ``uam-case --profile``)."""
    ctrl_keys = {k: v for k, v in before.items() if k.startswith("controller.") and k != "controller.algorithm"}
    for c, b in best.items():
        if b is not None:
            for k, v in b["gains"].items():
                ctrl_keys[k] = _setting(k, v, before)
    lines = [
        "# Gain profile written by uam-study (uam_sim/study_tune.py); do not edit by hand.",
        f"# Study spec {st.source}, base profile {Path(st.profile).name}.",
        f"# {t['budget']} scrambled-Sobol points (seed 0, log ranges) per controller, each on "
        f"scenarios {', '.join(t['scenarios'])}, cases {', '.join(t['cases'])},",
        f"# training seeds {min(t['seeds'])}..{max(t['seeds'])} ({len(t['seeds'])}); objective: mean "
        "(RMSE x + RMSE z)/2 of Xr - X;",
        f"# infeasible: a failed run, saturation > {t['max_saturation']:.2%} of ticks"
        + (f", or effort (TV of u per second) > {t['max_effort']:g} N/s." if math.isfinite(t["max_effort"])
           else " (no effort limit)."),
    ]
    if t.get("validation"):
        v = t["validation"]
        lines.append(f"# chosen: the best on validation seeds {min(v['seeds'])}..{max(v['seeds'])} "
                     f"({len(v['seeds'])}) of the {v['top']} best training points.")
    for c in best:
        b = best[c]
        nfeas = sum(math.isfinite(p["objective_m"]) for p in per[c])
        lines.append(f"#   {c}: " + (f"objective {b['objective_m'] * 1e6:.3f} um, {nfeas}/{len(per[c])} feasible"
                                      if b else f"no feasible point of {len(per[c])}: gains of the base profile kept"))
    lines += ["/**:", "  ros__parameters:"]
    tree: dict = {}
    for k, v in sorted(ctrl_keys.items()):
        node = tree
        parts = k.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = v

    def emit(node, indent):
        for k, v in node.items():
            if isinstance(v, dict):
                lines.append(" " * indent + f"{k}:")
                emit(v, indent + 2)
            elif isinstance(v, (list, tuple)):
                lines.append(" " * indent + f"{k}: [" + ", ".join(_num(x) for x in v) + "]")
            else:
                lines.append(" " * indent + f"{k}: {_num(v)}")
    emit(tree, 4)
    path.write_text("\n".join(lines) + "\n")


def _num(x) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, float):
        return repr(x)
    return str(x)


def _effort_text(info: dict) -> str:
    cap = info["max_effort"]
    if cap is None or not math.isfinite(cap):
        return (f"saturates more than {info['max_saturation']:.1%} of its ticks; there is no limit on "
                "the control effort (the Pareto fronts below give the trade-off)")
    return (f"saturates more than {info['max_saturation']:.1%} of its ticks, or its control effort "
            f"(total variation of u per second) exceeds {cap:g} N/s on either axis")


def tune_markdown(info: dict) -> list[str]:
    val = info.get("validation")
    chosen = ("the best training objective" if not val else
              f"of the {val['top']} best points by the training objective, the best on the validation "
              f"seeds {val['seeds'][0]}..{val['seeds'][1]} ({val['seeds'][2]})")
    L = ["## Tuning", "",
         f"Every controller got {info['budget']} evaluations: the first {info['budget']} points of one "
         "scrambled Sobol sequence (`scipy.stats.qmc.Sobol`, seed 0) over log ranges of its gains, each "
         f"run on scenario(s) {', '.join(info['scenarios'])}, case(s) {', '.join(info['cases'])} and the "
         f"training seeds {info['seeds'][0]}..{info['seeds'][1]} ({info['seeds'][2]}), which the "
         "results below never use. Objective: the mean of (RMSE x + RMSE z)/2 over those runs; a point "
         f"is infeasible if a run fails or {_effort_text(info)}. Chosen: {chosen}. Written: `{Path(info['profile_file']).name}`. "
         "Scenarios named \"(base gains)\" are the same runs with the base profile's gains.", "",
         f"| controller | gain | range | before | tuned | at an edge (within {EDGE:.0%} of the log range) |",
         "|---|---|---|---:|---:|---|"]
    for c, b in info["best"].items():
        for k, (lo, hi) in info["spaces"][c].items():
            bef = info["before"][c].get(k)
            bef = bef[0] if isinstance(bef, (list, tuple)) else bef
            tuned = "kept" if b is None else f"{b['gains'][k]:.4g}"
            edge = (info.get("edges") or {}).get(c, {}).get(k, "")
            L.append(f"| {c} | `{k.split('.', 1)[1]}` | {lo:g}-{hi:g} | {bef:.4g} | {tuned} | {edge} |")
    for c, held in (info.get("shared") or {}).items():
        for k, v in held.items():
            L.append(f"\n{c}: `{k.split('.', 1)[1]}` is one gain of a run, shared with the controller that "
                     f"tuned it first; held at its tuned {v:.4g} while {c}'s own gains were tuned.")
    L += ["", "| controller | feasible points | best objective (um) | on validation (um) | its saturation | "
          "its effort (N/s) |", "|---|---:|---:|---:|---:|---:|"]
    for c, b in info["best"].items():
        n = len(info["points"][c])
        if b is None:
            L.append(f"| {c} | 0/{n} | n/a | n/a | n/a | n/a |")
        else:
            vm = b.get("validation_m")
            L.append(f"| {c} | {info['feasible'][c]}/{n} | {b['objective_m'] * 1e6:.3f} | "
                     + (f"{vm * 1e6:.3f}" if vm is not None else "-")
                     + f" | {b['sat_max']:.2%} | {b['effort_max']:.0f} |")
    curves = info.get("budget_curve")
    marks = [n for n in (8, 16, 32, 64, 128, 256, 512) if n <= info["budget"]] or [info["budget"]]
    if curves:
        L += ["", "Budget curves: the best feasible training objective (um) after n evaluations, in the "
              "sampler's order (a curve still falling at the budget's end would gain from more points).", "",
              "| controller | " + " | ".join(f"n = {n}" for n in marks) + " |",
              "|---|" + "---:|" * len(marks)]
        for c, cur in curves.items():
            L.append(f"| {c} | " + " | ".join(_um(cur[n - 1]) for n in marks) + " |")
    fronts = info.get("pareto")
    if fronts:
        caps = (25, 50, 100, 200, 500, 1000, 3000, 10000)
        L += ["", "Error-effort Pareto fronts, as a sweep of the effort cap: the best training objective "
              "(um) among each controller's points whose effort (total variation of u per second, the "
              "larger axis) is at most the cap (failed and saturated points left out); 'none': no point "
              "that cheap. The whole fronts are in the kept summary (`info.tune.pareto`) and the figure.", "",
              "| controller | points on the front | " + " | ".join(f"<= {c} N/s" for c in caps) + " |",
              "|---|---:|" + "---:|" * len(caps)]
        for c, fr in fronts.items():
            cells = []
            for cap in caps:
                ok = [p["objective_m"] for p in fr if p["effort_max"] <= cap]
                cells.append(_um(min(ok)) if ok else "none")
            L.append(f"| {c} | {len(fr)} | " + " | ".join(cells) + " |")
    L.append("")
    return L


def _um(v) -> str:
    return f"{v * 1e6:.3g}" if v is not None and math.isfinite(v) else "none"


def tune_figure(info: dict, path: Path) -> None:
    """Left: each controller's error-effort Pareto front; right: its budget curve."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from uam_control import registry
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    for c, fr in info["pareto"].items():
        color = registry.color(c) if c in registry.names() else None
        label = registry.label(c) if c in registry.names() else c
        if fr:
            a.step([p["effort_max"] for p in fr], [p["objective_m"] * 1e6 for p in fr], "o-", where="post",
                   ms=3, lw=1, color=color, label=label)
        cur = [v * 1e6 if v is not None and math.isfinite(v) else np.nan for v in info["budget_curve"][c]]
        b.plot(np.arange(1, len(cur) + 1), cur, lw=1.2, color=color, label=label)
    cap = info.get("max_effort")
    if cap is not None and math.isfinite(cap):
        a.axvline(cap, color="k", ls=":", lw=1, label=f"effort limit {cap:g} N/s")
    for ax in (a, b):
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    a.set_xscale("log")
    a.set_xlabel("effort: TV of u per second, larger axis (N/s)")
    a.set_ylabel("training objective (um)")
    a.set_title("error-effort Pareto fronts", fontsize=10)
    b.set_xlabel("evaluations")
    b.set_ylabel("best feasible objective (um)")
    b.set_title("budget curves", fontsize=10)
    a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
