"""uam-study: a real distributed run, resume after SIGKILL, refused specs, statistics, tuning.

The distributed test starts ``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1
(no dashboard) and runs the smoke study on them with ``--scheduler``; its runs must equal the
embedded LocalCluster's and a plain serial loop over :func:`uam_sim.batch.run_many`, bit for
bit. Every process is started through the ``procs`` fixture, which ends each by its pid (and
process group) at teardown, pass or fail, and fails the test if anything outlives it.
"""
from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from uam_control.config import ConfigError, load_config, profile_path
from uam_sim import study
from uam_sim.study import report as study_report
from uam_sim.batch import RunSpec, run_many

BIN = Path(sys.executable).parent
SMOKE = Path(__file__).resolve().parent.parent / "config" / "study_smoke.yaml"


def _study_cmd(*args):
    return [str(BIN / "uam-study"), *map(str, args)]


def _by_run(csv_path):
    return {(r["scenario"], r["case"], r["controller"], r["seed"]): r
            for r in study_report.read_csv(csv_path)}


METRICS = study.METRIC_ORDER


def _write(tmp_path, name, data):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


# ----------------------------------------------------------------------------- distributed

@pytest.mark.cli
@pytest.mark.slow
@pytest.mark.timeout(420)
def test_distributed_run_equals_local_engine_and_serial_loop(procs, tmp_path):
    sched_file = tmp_path / "scheduler.json"
    procs.start("scheduler", [BIN / "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
                              "--no-dashboard", "--scheduler-file", sched_file])
    deadline = time.monotonic() + 60
    while not sched_file.is_file():
        assert procs.procs["scheduler"].poll() is None, procs.describe(["scheduler"])
        assert time.monotonic() < deadline, "the scheduler wrote no scheduler file"
        time.sleep(0.1)
    time.sleep(0.2)
    address = json.loads(sched_file.read_text())["address"]
    assert address.startswith("tcp://127.0.0.1:")
    for i in (1, 2):
        procs.start(f"worker{i}", [BIN / "dask", "worker", address, "--nthreads", "1",
                                   "--no-nanny", "--host", "127.0.0.1", "--no-dashboard",
                                   "--name", f"w{i}"])
    from dask.distributed import Client
    with Client(address, timeout="30s") as c:
        c.wait_for_workers(2, timeout=60)
        assert len(c.scheduler_info()["workers"]) == 2

    dist, local = tmp_path / "dist", tmp_path / "local"
    procs.start("dist", _study_cmd(SMOKE, "--out", dist, "--scheduler", address, "--quiet"))
    assert procs.wait("dist", timeout=300) == 0, procs.describe(["dist"])
    procs.start("local", _study_cmd(SMOKE, "--out", local, "--workers", 2, "--quiet"))
    assert procs.wait("local", timeout=300) == 0, procs.describe(["local"])

    info = json.loads((dist / "summary.json").read_text())["info"]
    assert info["scheduler"] == address and info["workers"] == 2
    assert json.loads((local / "summary.json").read_text())["info"]["scheduler"] == "local"

    # the plain serial loop: the spec's profile and each scenario's own overrides, nothing else
    st = study.load_study(SMOKE)
    keys, specs = [], []
    for sc in st.scenarios:
        for case in st.cases:
            for ctrl in st.controllers:
                for seed in st.seeds:
                    keys.append((sc.name, case, ctrl, seed))
                    specs.append(RunSpec(case, ctrl, seed, profile=st.profile,
                                         overrides=tuple(sc.overrides.items()), duration=st.duration))
    serial = dict(zip(keys, run_many(specs)))

    d, lo = _by_run(dist / "runs.csv"), _by_run(local / "runs.csv")
    assert set(d) == set(lo) == set(serial)
    assert len(d) == len(st.scenarios) * len(st.cases) * len(st.controllers) * len(st.seeds)
    assert any(r["status"] == "ok" for r in d.values())
    for k, res in serial.items():
        assert d[k]["status"] == lo[k]["status"] == res["status"], k
        for m in res["metrics"]:
            assert d[k][m] == lo[k][m] == res["metrics"][m], (k, m)
    # the same seed gives the same run under every scenario name only if the config is equal:
    # different scenarios must not collapse onto one cache key
    assert len({r["key"] for r in d.values()}) == len(d)
    # the report's figures exist (the smoke spec has a sweep: a ranking map)
    figs = sorted(p.name for p in (dist / "figures").glob("*.png"))
    assert "forest_case2.png" in figs and any(f.startswith("ranking_") for f in figs)


# ----------------------------------------------------------------------------- resume

def _cache_lines(path: Path) -> list[bytes]:
    if not path.is_file():
        return []
    return [ln for ln in path.read_bytes().split(b"\n") if ln]


@pytest.mark.cli
@pytest.mark.timeout(300)
def test_resume_after_sigkill_loses_and_recomputes_nothing(procs, tmp_path):
    spec = _write(tmp_path, "resume.yaml", {
        "name": "resume", "cases": ["case2"], "controllers": ["fontsm_dob", "fontsm", "pd_leso"],
        "seeds": {"first": 0, "count": 6}, "duration": 0.2, "batch": 1,
        "scenarios": [{"name": "nominal"},
                      {"name": "strong", "overrides": {"disturbance.force_amplitude": [2.0, 2.0]}}]})
    total = 2 * 3 * 6
    out = tmp_path / "out"
    cache = out / "cache.jsonl"
    p = procs.start("first", _study_cmd(spec, "--out", out, "--scheduler", "serial"))
    deadline = time.monotonic() + 120
    while len(_cache_lines(cache)) < 6:
        assert p.poll() is None, procs.describe(["first"])
        assert time.monotonic() < deadline, "no runs finished"
        time.sleep(0.02)
    os.kill(p.pid, signal.SIGKILL)
    assert p.wait(timeout=10) == -signal.SIGKILL
    before = _cache_lines(cache)
    finished = []
    for ln in before:
        try:
            finished.append(json.loads(ln))
        except ValueError:      # a line torn by the kill is not a finished run
            pass
    assert 6 <= len(finished) < total, "the study must be killed mid-way"

    procs.start("second", _study_cmd(spec, "--out", out, "--scheduler", "serial"))
    assert procs.wait("second", timeout=200) == 0, procs.describe(["second"])
    err = procs.stderr("second")
    assert f"{total} runs, {len(finished)} in the cache, {total - len(finished)} to run" in err
    after = _cache_lines(cache)
    assert after[:len(before)] == before          # nothing finished was lost or rewritten
    recs = []
    for ln in after:
        try:
            recs.append(json.loads(ln))
        except ValueError:      # the torn line of the kill, if any, stays skipped
            pass
    keys = [r["key"] for r in recs]
    assert len(keys) == len(set(keys)) == total   # every run exactly once: none recomputed
    rows = study_report.read_csv(out / "runs.csv")
    assert len(rows) == total
    old = {r["key"]: r["result"] for r in finished}
    for r in recs:
        if r["key"] in old:
            assert r["result"] == old[r["key"]]

    # an extended study (two more seeds) computes only the new runs
    data = yaml.safe_load(spec.read_text())
    data["seeds"]["count"] = 8
    spec.write_text(yaml.safe_dump(data))
    procs.start("third", _study_cmd(spec, "--out", out, "--scheduler", "serial"))
    assert procs.wait("third", timeout=200) == 0, procs.describe(["third"])
    assert f"{2 * 3 * 8} runs, {total} in the cache, {2 * 3 * 2} to run" in procs.stderr("third")


# ----------------------------------------------------------------------------- refused specs

BASE = {"name": "bad", "cases": ["case2"], "controllers": ["fontsm_dob", "pd_leso"],
        "seeds": {"first": 0, "count": 2}, "duration": 0.1, "scenarios": [{"name": "nominal"}]}


@pytest.mark.cli
@pytest.mark.parametrize("change, named", [
    ({"seed": 3}, "'seed'"),                                                   # unknown spec key
    ({"scenarios": [{"name": "n", "overrides": {"disturbance.force_amplitud": [1.0, 1.0]}}]},
     "disturbance.force_amplitud"),                                            # unknown config key
    ({"scenarios": [{"name": "n", "overrides": {"disturbance.force_amplitude": [-1.0, 1.0]}}]},
     "disturbance.force_amplitude"),                                           # bad range
    ({"seeds": {"first": 0, "count": 0}}, "seeds.count"),                      # bad range
    ({"controllers": ["fontsm_dob", "pid"]}, "'pid'"),                         # unknown controller
])
def test_bad_spec_is_refused_with_one_line(procs, tmp_path, change, named):
    spec = _write(tmp_path, "bad.yaml", {**BASE, **change})
    out = tmp_path / "out"
    procs.start("study", _study_cmd(spec, "--out", out))
    assert procs.wait("study", timeout=60) == 2
    err = procs.stderr("study").strip()
    assert "Traceback" not in err
    assert len(err.splitlines()) == 1, err
    assert err.startswith("uam-study: ") and named in err, err
    assert not out.exists()          # refused before anything ran


def test_spec_checks_in_process(tmp_path):
    good = study.parse_study(dict(BASE))
    assert len(study.study_runs(good)) == 1 * 1 * 2 * 2
    for change, named in [
        ({"cases": ["case3"]}, "'case3'"),
        ({"duration": -1}, "duration"),
        ({"scenarios": [{"name": "a"}, {"name": "a"}]}, "repeats"),
        ({"scenarios": [{"name": "a", "swep": {}}]}, "'swep'"),
        ({"scenarios": [{"name": "m", "sweep": {"disturbance.frequency_max": [2.0, 0.1]}}]},
         "disturbance.frequency_max"),
        ({"tune": {"budget": 2, "seeds": [1, 5]}}, "held-out"),
    ]:
        with pytest.raises(study.StudyError, match=None) as ei:
            study.parse_study({**BASE, **change})
        assert named in str(ei.value) and "\n" not in str(ei.value), str(ei.value)


def test_cache_key_follows_the_resolved_configuration():
    st = study.parse_study({**BASE, "scenarios": [
        {"name": "a"}, {"name": "b", "overrides": {"disturbance.force_amplitude": [1.0, 1.0]}},
        {"name": "c", "overrides": {"disturbance.force_amplitude": [1.5, 1.0]}}]})
    runs = study.study_runs(st)
    by = {(r.scenario.name, r.spec.controller, r.spec.seed): r.key for r in runs}
    # b sets the default value: the same configuration, the same key (no recomputation)
    assert by[("a", "pd_leso", 0)] == by[("b", "pd_leso", 0)]
    assert by[("a", "pd_leso", 0)] != by[("c", "pd_leso", 0)]
    assert by[("a", "pd_leso", 0)] != by[("a", "pd_leso", 1)]
    assert by[("a", "pd_leso", 0)] != by[("a", "fontsm_dob", 0)]
    assert study.run_key(runs[0].spec) == runs[0].key


def test_cache_skips_a_torn_line(tmp_path):
    c = study.Cache(tmp_path / "c.jsonl")
    c.add([("k1", {"status": "ok", "metrics": {"a": 0.1}})])
    c.close()
    with open(tmp_path / "c.jsonl", "ab") as fh:
        fh.write(b'{"key": "k2", "res')          # a write cut by a crash
    c = study.Cache(tmp_path / "c.jsonl")
    assert "k1" in c and "k2" not in c and c.torn == 1
    c.add([("k3", {"status": "ok", "metrics": {}})])
    c.close()
    c = study.Cache(tmp_path / "c.jsonl")
    assert "k1" in c and "k3" in c
    c.close()


# ----------------------------------------------------------------------------- statistics

def test_paired_reduction_recovers_a_known_reduction():
    rng = np.random.default_rng(1)
    base = rng.lognormal(-10, 0.5, 60)
    dob = base * 0.6 * rng.lognormal(0, 0.1, 60)     # 40 % lower, per seed
    r = study_report.paired_reduction(dob, base)
    assert r["n"] == 60 and r["win_rate"] == 1.0 and r["n_lower"] == 60
    # every seed lower: the sign-flip test's exact p, 2 of the 2**60 sign vectors
    assert r["p_perm"] == 2.0 ** -59 and study_report.same_sign(r) == "60 of 60 lower"
    assert r["ci_low"] < 0.4 < r["ci_high"] and r["ci_high"] - r["ci_low"] < 0.1
    assert r["ci_method"] == "BCa"
    gm = lambda v: math.exp(np.mean(np.log(v)))      # noqa: E731
    assert r["diff"] == pytest.approx(gm(base) - gm(dob)) and \
        r["diff"] == pytest.approx(r["estimate"] * gm(base))
    # no effect: the interval covers 0 and the test does not reject
    same = base * rng.lognormal(0, 0.1, 60)
    r0 = study_report.paired_reduction(same, base)
    assert r0["ci_low"] < 0 < r0["ci_high"] and r0["p_perm"] > 0.01
    assert study_report.same_sign(r0) is None
    # pairing matters: shuffling the pairs widens the interval
    rs = study_report.paired_reduction(rng.permutation(dob), base)
    assert rs["ci_high"] - rs["ci_low"] > 2 * (r["ci_high"] - r["ci_low"])


def test_sign_flip_test_is_scipys_permutation_test():
    from scipy import stats
    rng = np.random.default_rng(3)
    # exact: 2**12 sign vectors fewer than the resamples, both enumerate them all
    x = rng.normal(0.3, 1.0, 12)
    ref = stats.permutation_test((x,), np.mean, permutation_type="samples", vectorized=True,
                                 n_resamples=9999).pvalue
    assert study_report.sign_flip_pvalue(x, n_resamples=9999) == pytest.approx(ref, rel=1e-12)
    # every element of one sign: the exact p of scipy's enumeration is 2 / 2**n
    y = np.abs(x[:10])
    ref = stats.permutation_test((y,), np.mean, permutation_type="samples", vectorized=True,
                                 n_resamples=9999).pvalue
    assert ref == pytest.approx(2.0 ** -9) and study_report.sign_flip_pvalue(y) == 2.0 ** -9
    # Monte Carlo (n = 50): the same p within the draws' error (two independent streams of
    # 9999 draws, p near 0.05: standard error about 0.002 each)
    z = rng.normal(0.28, 1.0, 50)
    ref = stats.permutation_test((z,), np.mean, permutation_type="samples", vectorized=True,
                                 n_resamples=9999, rng=np.random.default_rng(7)).pvalue
    mine = study_report.sign_flip_pvalue(z, n_resamples=9999)
    assert 0.001 < ref < 0.5 and abs(mine - ref) < 0.015, (mine, ref)
    # its floor with Monte Carlo: 2 / (draws + 1), reached by a strong effect with one seed
    # of the other sign
    w = np.r_[np.full(49, 1.0), -0.01]
    assert study_report.sign_flip_pvalue(w, n_resamples=999) == 2 / 1000
    assert math.isnan(study_report.sign_flip_pvalue(np.zeros(5)))


def test_holm_adjustment():
    # p sorted 0.005, 0.01, 0.03, 0.04 (m = 4) times 4, 3, 2, 1 = 0.02, 0.03, 0.06, 0.04;
    # made non-decreasing: 0.02, 0.03, 0.06, 0.06. The NaN is not a test (m stays 4).
    adj = study_report.holm([0.01, 0.04, math.nan, 0.03, 0.005])
    assert adj[[0, 1, 3, 4]] == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert math.isnan(adj[2])
    assert study_report.holm([0.5, 0.9]).tolist() == [1.0, 1.0]     # clipped to 1


def test_wilson_interval():
    # (k + z^2/2) / (n + z^2) +- z sqrt(n p (1 - p) + z^2/4) / (n + z^2), z = 1.96
    z = 1.959963984540054
    for k, n in ((95, 100), (0, 20), (20, 20), (7, 17)):
        ph = k / n
        mid = (k + z * z / 2) / (n + z * z)
        half = z * math.sqrt(n * ph * (1 - ph) + z * z / 4) / (n + z * z)
        lo, hi = study_report.wilson(k, n)
        assert (lo, hi) == pytest.approx((max(0.0, mid - half), min(1.0, mid + half)), abs=1e-12)


def _row(scenario, ctrl, seed, rmse, status="ok"):
    r = {"scenario": scenario, "group": scenario, "case": "case2", "controller": ctrl,
         "seed": seed, "status": status, "reason": "" if status == "ok" else "diverged"}
    if rmse is not None:
        r.update({"rmse_x": rmse, "rmse_z": rmse, "std_x": rmse, "std_z": rmse})
    return r


def test_a_failed_run_counts_as_a_loss_never_a_dropped_pair():
    # FONTSM-DOB 20 % lower than PD-LESO on seeds 0-9, but it fails on seeds 8 and 9 (one
    # without metrics, one with): those two count with the cell's worst value, 2e-5.
    rows = []
    for s in range(10):
        rows.append(_row("n", "pd_leso", s, 1e-5 * (1 + 0.1 * s)))
        if s == 8:
            rows.append(_row("n", "fontsm_dob", s, None, status="failed"))
        elif s == 9:
            rows.append(_row("n", "fontsm_dob", s, 1.5e-5, status="failed"))
        else:
            rows.append(_row("n", "fontsm_dob", s, 0.8e-5 * (1 + 0.1 * s)))
    rows.append(_row("n", "fontsm", 0, 2e-5))      # the cell's worst finished value
    comp = [c for c in study_report.comparisons(rows) if c["baseline"] == "pd_leso"
            and c["metric"] == "rmse" and c["axis"] == "x"]
    assert len(comp) == 1
    c = comp[0]
    assert c["n"] == 10 and c["failed_dob"] == 2 and c["failed_base"] == 0
    assert c["failed_value"] == 2e-5
    assert c["n_lower"] == 8 and c["n_higher"] == 2
    ratios = [0.8] * 8 + [2e-5 / 1.8e-5, 2e-5 / 1.9e-5]
    assert c["estimate"] == pytest.approx(1 - math.exp(np.mean(np.log(ratios))))
    # every comparison of the report is in Holm's family
    assert all(math.isfinite(x["p_holm"]) and x["p_holm"] >= x["p_perm"]
               for x in study_report.comparisons(rows))
    # the winner counts: a failed run ranks last, a seed where all failed is won by none
    rows += [_row("n", "fontsm", s, None, status="failed") for s in range(1, 10)]
    w = study_report.winners(rows, ["fontsm_dob", "fontsm", "pd_leso"])[0]
    assert w["n"] == 10 and w["none"] == 0
    assert w["wins"] == {"fontsm_dob": 8, "fontsm": 0, "pd_leso": 2}
    assert w["failed"] == {"fontsm_dob": 2, "fontsm": 9, "pd_leso": 0}
    assert w["share_ci"]["fontsm_dob"] == study_report.wilson(8, 10)


def test_the_bca_fallback_is_marked(monkeypatch):
    from scipy import stats
    real = stats.bootstrap

    def degenerate_bca(*a, **kw):     # BCa's interval as scipy gives it when it degenerates
        res = real(*a, **kw)
        if kw.get("method") == "BCa":
            res.confidence_interval = type(res.confidence_interval)(math.nan, math.nan)
        return res

    monkeypatch.setattr(study_report.stats, "bootstrap", degenerate_bca)
    rng = np.random.default_rng(2)
    base = rng.lognormal(-10, 0.5, 20)
    r = study_report.paired_reduction(base * 0.7 * rng.lognormal(0, 0.1, 20), base)
    assert r["ci_method"] == "percentile" and r["ci_low"] < 0.3 < r["ci_high"]
    assert study_report._ci(r).endswith("†")


def test_sensor_resolution_is_one_count_over_the_reach():
    st = study.load_study(SMOKE.parent / "study_paper.yaml")
    res = study_report.sensor_resolution(st)
    cfg = load_config()
    reach = sum(cfg.arm.link_lengths) + cfg.arm.tool_length
    assert res["bits"] == 14 and res["reach_m"] == pytest.approx(reach)
    # 0.46 m x 2 pi / 16384 = 0.176 mm
    assert res["count_m"] == pytest.approx(reach * 2 * math.pi / 16384) and \
        1.7e-4 < res["count_m"] < 1.8e-4


def test_a_failed_run_is_recorded_and_does_not_stop_the_study(tmp_path):
    st = study.parse_study({**BASE, "controllers": ["pd_leso"], "seeds": [0],
                            "scenarios": [{"name": "ok"},
                                          {"name": "wild", "overrides": {
                                              "controller.pd_leso.omega_c": [1.0e5, 1.0e5]}}]})
    res = study.run_study(st, tmp_path / "o", scheduler="serial", quiet=True)
    status = {r["scenario"]: (r["status"], r["reason"]) for r in res["rows"]}
    assert status["ok"][0] == "ok"
    assert status["wild"][0] == "failed" and status["wild"][1]
    assert len(study_report.read_csv(tmp_path / "o" / "runs.csv")) == 2


# ----------------------------------------------------------------------------- tuning

def test_tuning_gives_every_controller_the_same_budget_and_a_loadable_profile(tmp_path):
    st = study.parse_study({**BASE, "controllers": ["fontsm_dob", "fontsm", "pd_leso"],
                            "seeds": [0], "duration": 0.2,
                            "tune": {"budget": 2, "seeds": [1000], "max_effort": 1.0e9,
                                     "max_saturation": 1.0}})
    res = study.run_study(st, tmp_path / "t", scheduler="serial", quiet=True)
    tune = res["info"]["tune"]
    assert {c: len(p) for c, p in tune["points"].items()} == dict.fromkeys(st.controllers, 2)
    prof = Path(tune["profile_file"])
    assert profile_path(str(prof)) == prof.resolve()
    with pytest.raises(ConfigError, match="profile = "):
        profile_path(str(tmp_path / "no_such_profile.yaml"))
    cfg = load_config(profile=str(prof))
    for c, b in tune["best"].items():
        assert b is not None and math.isfinite(b["objective_m"])
        assert b["objective_m"] == min(p["objective_m"] for p in tune["points"][c])
        for k, v in b["gains"].items():
            sect, key = k.split(".")[1:]
            assert getattr(getattr(cfg.controller, sect), key) == (v, v)
    # held-out: the study's rows are on seed 0 only, the tuning ran on 1000
    assert {r["seed"] for r in res["rows"]} == {0}
    assert "## Tuning" in (tmp_path / "t" / "report.md").read_text()


def test_a_shared_gain_is_tuned_once_and_the_validation_seeds_choose(tmp_path):
    """controller.dob.gain is one gain of a run: FONTSM-DOB (first) tunes it, CT-DOB is tuned
    after it with that value held; the chosen points are the best of the top training points
    on the validation seeds, and the profile holds the owner's observer gain."""
    st = study.parse_study({**BASE, "controllers": ["fontsm_dob", "computed_torque_dob"],
                            "seeds": [0], "duration": 0.2,
                            "tune": {"budget": 4, "seeds": [1000], "max_effort": None,
                                     "max_saturation": 1.0,
                                     "validation": {"seeds": [1100, 1101], "top": 2}}})
    res = study.run_study(st, tmp_path / "t", scheduler="serial", quiet=True)
    tune = res["info"]["tune"]
    assert "controller.dob.gain" in tune["spaces"]["fontsm_dob"]
    assert "controller.dob.gain" not in tune["spaces"]["computed_torque_dob"]
    g = tune["best"]["fontsm_dob"]["gains"]["controller.dob.gain"]
    assert tune["shared"]["computed_torque_dob"] == {"controller.dob.gain": g}
    cfg = load_config(profile=tune["profile_file"])
    assert cfg.controller.dob.gain == (g, g)
    for c, pts in tune["points"].items():
        validated = [p for p in pts if "validation_m" in p]
        assert len(validated) == 2
        top2 = sorted((p for p in pts if math.isfinite(p["objective_m"])), key=lambda p: p["objective_m"])[:2]
        assert {p["index"] for p in validated} == {p["index"] for p in top2}
        assert tune["best"][c]["validation_m"] == min(p["validation_m"] for p in validated)
    page = (tmp_path / "t" / "report.md").read_text()
    assert "Pareto" in page and "no limit on the control effort" in page
    assert (tmp_path / "t" / "figures" / "tuning.png").stat().st_size > 1000


def test_pareto_front_budget_curve_and_edges():
    from uam_sim.study.tune import budget_curve, edges, pareto_front
    inf = math.inf
    pts = [{"index": 0, "objective_m": 3.0, "effort_max": 10.0, "rejected": "", "gains": {}},
           {"index": 1, "objective_m": inf, "rejected": "failed: diverged", "gains": {}},
           {"index": 2, "objective_m": 1.0, "effort_max": 50.0, "rejected": "", "gains": {}},
           {"index": 3, "objective_m": 2.0, "effort_max": 60.0, "rejected": "", "gains": {}},  # dominated
           {"index": 4, "objective_m": inf, "effort_max": 80.0, "rejected": "effort 80 N/s > 40 N/s",
            "gains": {}},
           {"index": 5, "objective_m": inf, "effort_max": 5.0, "rejected": "saturation 3% > 1%", "gains": {}}]
    pts[4]["objective_m"] = 0.5        # an effort-rejected point still has its objective: on the front
    assert [p["index"] for p in pareto_front(pts)] == [0, 2, 4]
    pts[4]["objective_m"] = inf
    assert budget_curve(pts) == [3.0, 3.0, 1.0, 1.0, 1.0, 1.0]
    space = {"a": (1.0, 100.0), "b": (1.0, 100.0), "c": (1.0, 100.0)}
    assert edges({"a": 1.1, "b": 10.0, "c": 95.0}, space) == {"a": "low", "c": "high"}


def test_validation_seeds_must_meet_neither_the_training_nor_the_study_seeds():
    base = {**BASE, "controllers": ["pd_leso"], "seeds": [0, 1]}
    with pytest.raises(study.StudyError, match="validation.seeds: seed 1000 is also a training seed"):
        study.parse_study({**base, "tune": {"seeds": [1000], "validation": {"seeds": [1000, 1001]}}})
    with pytest.raises(study.StudyError, match="validation.seeds: seed 1 is also a study seed"):
        study.parse_study({**base, "tune": {"seeds": [1000], "validation": {"seeds": [1, 2]}}})


def test_a_scenario_on_the_whole_aircraft_runs_its_engine_and_keeps_the_old_keys(tmp_path):
    """A scenario's ``engine: uam`` runs the coupled aircraft (compiled: its metrics are those
    of the Python loop, simulate_ticks, to the bit); a builtin run's spec and cache key are what they were before the engine
    became a field; a bad engine is refused in one line."""
    from uam_sim.simulate import simulate_ticks
    from uam_sim.batch import run_metrics
    st = study.parse_study({**BASE, "controllers": ["pd_leso"], "seeds": [4000], "duration": 0.3,
                            "scenarios": [{"name": "hover"}, {"name": "air", "engine": "uam"}]})
    runs = study.study_runs(st)
    by = {r.scenario.name: r for r in runs}
    assert by["air"].spec.engine == "uam" and "engine" not in by["hover"].spec.as_dict()
    assert by["air"].key != by["hover"].key
    res = study.run_study(st, tmp_path / "o", scheduler="serial", quiet=True, report=False)
    rows = {r["scenario"]: r for r in res["rows"]}
    cfg = by["air"].spec.config()
    ref = simulate_ticks(cfg, case="case2", controller="pd_leso", duration=0.3, engine="uam")
    m = run_metrics(ref, cfg)
    assert rows["air"]["status"] == "ok" and rows["air"]["rmse_x"] == m["rmse_x"]
    assert rows["air"]["rmse_x"] != rows["hover"]["rmse_x"]
    with pytest.raises(study.StudyError, match="engine = 'warp'"):
        study.parse_study({**BASE, "scenarios": [{"name": "x", "engine": "warp"}]})


@pytest.mark.parametrize("name", ["study_smoke.yaml", "study_tune.yaml", "study_paper.yaml", "study_paper_fair.yaml",
                                  "study_coupled.yaml"])
def test_shipped_specs_validate(name):
    st = study.load_study(SMOKE.parent / name)
    runs = study.study_runs(st)
    assert runs and len({r.key for r in runs}) == len(runs)
    if st.tune:
        used = {r.spec.seed for r in runs}
        assert not used & set(st.tune["seeds"])


def test_the_engine_does_not_import_rclpy():
    import subprocess
    code = ("import sys; from uam_sim import study; "
            "from uam_sim.study import cli, engine, report, spec, tune; "
            "from uam_sim.batch import RunSpec, run_many; "
            "r = run_many([RunSpec('case2', 'pd_leso', 0, duration=0.01)]); "
            "assert r[0]['status'] == 'ok', r; "
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosidl_runtime_py')); "
            "print(bad); sys.exit(1 if bad else 0)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       cwd=Path(__file__).resolve().parent)
    assert p.returncode == 0, p.stdout + p.stderr
