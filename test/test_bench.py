"""The benchmark (uam-bench): its rankings, margins and outputs, and the published
leaderboard recomputed from its kept data."""
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from uam_sim.study import bench

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent


def _row(controller, seed, err, scenario="nominal", status="ok", group=None, **extra):
    r = {"scenario": scenario, "group": group or scenario, "case": "case2", "controller": controller,
         "seed": seed, "status": status, "reason": "" if status == "ok" else "diverged"}
    if status == "ok":
        r.update(rmse_x=err, rmse_z=err, err_peak_x=2 * err, err_peak_z=2 * err, fe_err_peak_x=0.1,
                 fe_err_peak_z=0.3, tau_tv=5.0, sat_frac=0.0)
    r.update(extra)
    return r


@pytest.mark.unit
def test_a_failure_is_an_infinite_error_and_ranks_below_every_finished_run():
    rows = [_row("a", s, 1e-3) for s in range(6)]                 # worse error, never fails
    rows += [_row("b", s, 1e-6) for s in range(3)] + [_row("b", s, 0, status="failed") for s in range(3, 6)]
    rows += [_row("c", s, 1e-5) for s in range(5)] + [_row("c", 5, 0, status="failed")]
    t = bench.ranked(rows, ["a", "b", "c"])
    assert [d["controller"] for d in t] == ["c", "a", "b"]
    c, a, b = t
    assert b["failed"] == 3 and math.isinf(b["error"])             # half failed: median infinite
    assert c["failed"] == 1 and c["error"] == pytest.approx(1e-5)  # one of six: the median holds
    assert c["error_lo"] <= c["error"] <= c["error_hi"]
    assert math.isinf(c["error_hi"])                               # a resample can be half failures
    lo, hi = c["failed_lo"], c["failed_hi"]
    assert 0 < lo < 1 / 6 < hi < 1
    assert a["effort"] == 5.0 and a["fe_err"] == pytest.approx(0.2) and a["peak"] == pytest.approx(2e-3)


@pytest.mark.unit
def test_settled_only_where_the_intervals_are_apart():
    rng = np.random.default_rng(1)
    rows = [_row("a", s, 1e-6 * (1 + 0.1 * rng.random())) for s in range(20)]
    rows += [_row("b", s, 1e-3 * (1 + 0.1 * rng.random())) for s in range(20)]
    rows += [_row("c", s, 1e-3 * (1 + 0.1 * rng.random())) for s in range(20)]
    t = bench.ranked(rows, ["a", "b", "c"])
    assert t[0]["controller"] == "a" and t[0]["settled"]
    assert not t[1]["settled"]            # b and c: the same distribution
    assert not t[2]["settled"]            # the last line has no next line


@pytest.mark.unit
def test_margins_end_at_the_first_cell_that_fails_or_degrades():
    scen, rows = [], []
    # error doubles past +10 % and fails below -15 %
    for f in (0.75, 0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2):
        name = f"p[factor={f:g}]"
        scen.append({"name": name, "group": "p", "axes": {"factor": f"{f:g}"}})
        for s in range(4):
            if f < 0.85:
                rows.append(_row("a", s, 0, scenario=name, group="p", status="failed"))
            else:
                rows.append(_row("a", s, 1e-6 * (3.0 if f > 1.1 else 1.0), scenario=name, group="p"))
    for d in (0, 1, 2, 5):
        name = f"delay[ticks={d}]"
        scen.append({"name": name, "group": "delay", "axes": {"ticks": str(d)}})
        rows += [_row("a", s, 1e-6 * (1 + d), scenario=name, group="delay") for s in range(4)]
    m = {x["group"]: x for x in bench.margins(rows, scen, ["a"])}
    assert (m["p"]["low"], m["p"]["high"]) == (0.85, 1.1)
    assert bench._margin_text(m["p"]) == "-15.0 % / +10.0 %"
    assert m["delay"]["high"] == 1            # 2 ticks: 3x the error of none
    assert bench._margin_text(m["delay"]) == "1"


@pytest.mark.cli
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_benchmark_runs_and_its_kept_data_gives_its_page_again(tmp_path, ros_env):
    spec = tmp_path / "tiny.yaml"
    spec.write_text(textwrap.dedent("""\
        name: tiny
        description: two controllers, a nominal cell, a hover cell and a delay sweep
        profile: tuned
        cases: [case2]
        controllers: [pd_leso]
        seeds: {first: 2000, count: 3}
        duration: 0.5
        scenarios:
          - name: nominal
          - name: still
            cases: [hover]
          - name: delay
            sweep:
              ticks: {'0': {actuation.delay: 0}, '40': {actuation.delay: 40}}
        """))
    out = tmp_path / "out"
    p = subprocess.run([str(BIN / "uam-bench"), str(spec), "--out", str(out), "--scheduler", "serial",
                        "--controllers", "super_twisting", "--quiet"],
                       env=ros_env, capture_output=True, text=True, timeout=240, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    page = (out / "leaderboard.md").read_text()
    assert "| STA |" in page and "| PD-LESO |" in page          # --controllers added to the spec's
    # a scenario's own cases are its tables: hover only, no case 2
    assert "## still, hover" in page and "## still, case2" not in page and "## nominal, case2" in page
    assert (out / "leaderboard.csv").read_text().startswith("scenario,case,rank,controller")
    assert "<table>" in (out / "leaderboard.html").read_text()
    assert (out / "leaderboard" / "sweeps.png").stat().st_size > 1000
    # delay of 40 ticks: a failure, counted
    assert "failed" in page
    q = subprocess.run([str(BIN / "uam-bench"), str(spec), "--controllers", "super_twisting",
                        "--from-data", "leaderboard"], env=ros_env, capture_output=True, text=True,
                       timeout=120, cwd=out)
    assert q.returncode == 0, q.stderr
    assert q.stdout == page
    bad = subprocess.run([str(BIN / "uam-bench"), str(spec), "--controllers", "nope", "--check"],
                         env=ros_env, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "unknown controller 'nope'" in bad.stderr


@pytest.mark.cli
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_published_leaderboard_is_what_its_kept_data_gives(ros_env):
    p = subprocess.run([str(BIN / "uam-bench"), "config/bench_robustness.yaml", "--from-data",
                        "docs/leaderboard"], cwd=REPO, env=ros_env, capture_output=True, text=True,
                       timeout=240)
    assert p.returncode == 0, p.stderr
    assert p.stdout == (REPO / "docs" / "leaderboard.md").read_text()
