"""In-process reproduction of the paper: both cases, the paper's three controllers, figures and tables.

    python -m uam_sim.report --out results/inprocess [--profile tuned|paper] [--case case2]

Writes ``metrics.md``, ``metrics.csv``, ``metrics.json``, ``reduction_case2.md`` (our STD and
RMSE reductions next to the paper's), and the figures (``fig03_workspace.png``,
``fig04_disturbance.png``, ``case1_fig05_x.png`` ... ``case2_fig20_fez.png``). No ROS needed.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

from uam_control import metrics, plots
from uam_control.config import CASES, CONTROLLERS, PAPER_CASES, PAPER_CONTROLLERS, ConfigError, load_config
from uam_control.kinematics import UnreachableTargetError, workspace_monte_carlo
from uam_control.trajectory import case_plan
from uam_control.arm import ArmModel
from uam_sim.simulate import simulate


def run_all(cfg, cases=PAPER_CASES, controllers=None, log=print):
    """{case: {controller: SimResult}}, with progress on ``log``; ``controllers`` defaults to
    the paper's three (``uam-case --controller paper``)."""
    if controllers is None:
        controllers = PAPER_CONTROLLERS
    out: dict = {}
    for case in cases:
        out[case] = {}
        for c in controllers:
            t0 = time.perf_counter()
            r = simulate(cfg, case=case, controller=c)
            wall = time.perf_counter() - t0
            log(f"  {case} {c:10s} {r.meta['sim_time']:.1f} s simulated in {wall:.2f} s "
                f"({r.meta['sim_time'] / wall:.2f} x real time)")
            out[case][c] = r
    return out


def write_tables(results, out: Path) -> dict:
    table = {case: {c: metrics.case_metrics(r) for c, r in runs.items()} for case, runs in results.items()}
    (out / "metrics.json").write_text(json.dumps(table, indent=2, default=float))
    md = []
    keys = ("rmse_x", "rmse_z", "std_x", "std_z", "max_abs_x", "max_abs_z", "u_tv_rate_x", "u_tv_rate_z",
            "fe_final_x", "fe_final_z", "sat_frac_j1", "sat_frac_j2", "sat_frac_j3")
    rows = []
    for case, per in table.items():
        md.append(f"## {case}\n")
        md.append(metrics.metrics_markdown(per, keys=keys))
        md.append("")
        for c, m in per.items():
            rows.append({"case": case, "controller": c, **m})
    (out / "metrics.md").write_text("\n".join(md) + "\n")
    fields = sorted({k for r in rows for k in r}, key=lambda k: (k not in ("case", "controller"), k))
    with open(out / "metrics.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    if "case2" in table and all(c in table["case2"] for c in metrics.CONTROLLERS):
        red = metrics.reduction_table(table["case2"])
        (out / "reduction_case2.md").write_text(
            "# Case 2: FONTSM-DOB reductions, ours next to the paper's\n\n"
            + metrics.format_reduction_markdown(red) + "\n\n" + metrics.ONE_SEED_NOTE + "\n")
        table["reduction_case2"] = red
    return table


def write_figures(results, cfg, out: Path) -> list[Path]:
    paths = []
    model = ArmModel(cfg.arm)
    pts, _ = workspace_monte_carlo(model, n=1000, seed=0)
    path = results["case2"][CONTROLLERS[0]].Xd if "case2" in results else None
    targets = [cfg.case1.goal, cfg.case2.start, cfg.case2.goal]
    plots.plot_workspace(pts, out / "fig03_workspace.png", path=path, targets=targets, base=model.base)
    paths.append(out / "fig03_workspace.png")
    any_run = next(iter(next(iter(results.values())).values()))
    plots.plot_disturbance(any_run, out / "fig04_disturbance.png")
    paths.append(out / "fig04_disturbance.png")
    for case, runs in results.items():
        paths += plots.plot_case(runs, out, case)
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("results/inprocess"))
    ap.add_argument("--profile", default="tuned", choices=("tuned", "paper"))
    ap.add_argument("--case", default="all", choices=("all",) + CASES)
    ap.add_argument("--params-file", action="append", default=[], help="extra params file (later wins)")
    args = ap.parse_args(argv)
    cases = PAPER_CASES if args.case == "all" else (args.case,)
    try:
        cfg = load_config(*args.params_file, profile=args.profile)
        for case in cases:  # an unreachable start or goal: one message before any run
            case_plan(cfg, case)
    except (ConfigError, UnreachableTargetError) as exc:
        print(f"uam report: {exc}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"in-process runs, profile {args.profile}:", file=sys.stderr)
    results = run_all(cfg, cases=cases, log=lambda s: print(s, file=sys.stderr))
    table = write_tables(results, args.out)
    figs = write_figures(results, cfg, args.out)
    print((args.out / "metrics.md").read_text())
    if "reduction_case2" in table:
        print((args.out / "reduction_case2.md").read_text())
    print(f"wrote {len(figs)} figures and the tables to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
