"""Fair gain tuning as a study: the same budget, sampler and objective for every controller.

The ``tune`` section of a study spec::

    tune:
      budget: 32                      # evaluations (gain points) per controller
      seeds: {first: 1000, count: 3}  # training seeds: must not meet the study's seeds
      scenarios: [nominal]            # the study's scenarios to train on (default: the first)
      cases: [case2]                  # default: the study's cases
      duration: null                  # s; default: the study's
      max_saturation: 0.01            # largest per-joint share of ticks at >= 95 % of tau_max
      max_effort: 150.0               # N/s: total variation of u per second of run, either axis
      spaces:                         # optional; default: uam_sim.study.spec.SPACES
        pd_leso: {controller.pd_leso.omega_c: [10, 800], controller.pd_leso.omega_o: [30, 3000]}

Sampler: for each controller, the first ``budget`` points of one scrambled Sobol sequence
(``scipy.stats.qmc.Sobol``, seed 0) in the unit cube of its gains, mapped to log-uniform
ranges (x and z get the same value). Every point is evaluated on every training scenario,
case and seed, through the study engine (cache, Dask).

Objective (lower is better): the mean over the training runs of (RMSE x + RMSE z) / 2 of the
tracking error Xr - X. A point is infeasible when any of its runs fails, when a run saturates
more than ``max_saturation`` of its ticks, or when its control effort, the total variation
of the Cartesian force u per second, exceeds ``max_effort`` on either axis (the chattering of
the switching term is part of the paper's own discussion: a limit keeps the search from
buying micrometres with a chattering command). Each controller's best feasible point is
written to ``DIR/profile_tuned.yaml``; a controller with no feasible point keeps the study
profile's gains (and the report says so). The scenarios of the study then run with that
profile on the study's seeds, which the tuning never saw.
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
    """Run the tuning of ``st.tune`` through the engine; write ``out/profile_tuned.yaml``."""
    t = st.tune
    base = {s.name: s for s in st.scenarios}
    # the study profile's own gains: the shape a tuned value takes, and the report's "before"
    before = flatten(to_dict(load_profile(st.profile, {})))
    plan = []   # (controller, index, gains, [runs])
    all_runs = []
    for ctrl in st.controllers:
        for i, gains in enumerate(candidates(t["spaces"][ctrl], t["budget"])):
            over = {k: _setting(k, v, before) for k, v in gains.items()}
            runs = []
            for sname in t["scenarios"]:
                sc = base[sname]
                cand = Scenario(f"tune:{ctrl}:{i}:{sname}", "tune", (), {**sc.overrides, **over})
                runs += make_runs(st.profile, [cand], t["cases"], [ctrl], t["seeds"], t["duration"])
            plan.append((ctrl, i, gains, runs))
            all_runs += runs
    ex = execute(all_runs, cache, executor, batch=st.batch, label=f"{st.name}/tune", quiet=quiet)

    def duration_of(r):
        return r["_duration"]

    per: dict = {c: [] for c in st.controllers}
    for ctrl, i, gains, runs in plan:
        res = []
        for r in runs:
            x = dict(cache.get(r.key))
            cfg_d = r.spec.duration
            if cfg_d is None:
                cfg_d = dict(r.spec.overrides)[f"{r.spec.case}.duration"]
            x["_duration"] = float(cfg_d)
            res.append(x)
        J, why, info = _verdict(res, duration_of, t)
        per[ctrl].append({**info, "index": i, "gains": gains, "objective_m": J, "rejected": why})
    best = {}
    for ctrl, pts in per.items():
        feas = [p for p in pts if math.isfinite(p["objective_m"])]
        best[ctrl] = min(feas, key=lambda p: p["objective_m"]) if feas else None
    path = out / "profile_tuned.yaml"
    write_profile(path, st, t, best, per, before)
    load_config(path, profile=None)   # the profile must load
    return {"profile_file": str(path.resolve()), "budget": t["budget"],
            "seeds": [min(t["seeds"]), max(t["seeds"]), len(t["seeds"])],
            "scenarios": t["scenarios"], "cases": list(t["cases"]), "duration": t["duration"],
            "max_saturation": t["max_saturation"], "max_effort": t["max_effort"],
            "spaces": {c: {k: list(v) for k, v in sp.items()} for c, sp in t["spaces"].items()},
            "execution": ex, "best": best,
            "feasible": {c: sum(math.isfinite(p["objective_m"]) for p in pts) for c, pts in per.items()},
            "before": {c: {k: before[k] for k in t["spaces"][c]} for c in st.controllers},
            "points": per}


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
        f"# infeasible: a failed run, saturation > {t['max_saturation']:.2%} of ticks, or effort "
        f"(TV of u per second) > {t['max_effort']:g} N/s.",
    ]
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


def tune_markdown(info: dict) -> list[str]:
    L = ["## Tuning", "",
         f"Every controller got {info['budget']} evaluations: the first {info['budget']} points of one "
         "scrambled Sobol sequence (`scipy.stats.qmc.Sobol`, seed 0) over log ranges of its gains, each "
         f"run on scenario(s) {', '.join(info['scenarios'])}, case(s) {', '.join(info['cases'])} and the "
         f"training seeds {info['seeds'][0]}..{info['seeds'][1]} ({info['seeds'][2]}), which the "
         "results below never use. Objective: the mean of (RMSE x + RMSE z)/2 over those runs; a point "
         f"is infeasible if a run fails, saturates more than {info['max_saturation']:.1%} of its ticks, or "
         f"its control effort (total variation of u per second) exceeds {info['max_effort']:g} N/s on "
         f"either axis. Written: `{Path(info['profile_file']).name}`. Scenarios named \"(base gains)\" "
         "are the same runs with the base profile's gains.", "",
         "| controller | gain | range | before | tuned |", "|---|---|---|---:|---:|"]
    for c, b in info["best"].items():
        for k, (lo, hi) in info["spaces"][c].items():
            bef = info["before"][c].get(k)
            bef = bef[0] if isinstance(bef, (list, tuple)) else bef
            tuned = "kept" if b is None else f"{b['gains'][k]:.4g}"
            L.append(f"| {c} | `{k.split('.', 1)[1]}` | {lo:g}-{hi:g} | {bef:.4g} | {tuned} |")
    L += ["", "| controller | feasible points | best objective (um) | its saturation | its effort (N/s) |",
          "|---|---:|---:|---:|---:|"]
    for c, b in info["best"].items():
        n = len(info["points"][c])
        if b is None:
            L.append(f"| {c} | 0/{n} | n/a | n/a | n/a |")
        else:
            L.append(f"| {c} | {info['feasible'][c]}/{n} | {b['objective_m'] * 1e6:.3f} | "
                     f"{b['sat_max']:.2%} | {b['effort_max']:.0f} |")
    L.append("")
    return L
