"""The published studies are their kept data: every table of docs/study.md and
docs/study_fair.md, and their summary.json, recomputed from docs/study*/runs.csv.gz and the
kept summary's run information alone (no run), equal the committed files; a value changed
in the data changes the page (the check can fail); ``uam-study --from-data`` gives the same.
And the kept data is what this code gives: a sample of its runs, run again, has the kept
status and every kept metric to the kept digits.
"""
from __future__ import annotations

import gzip
import json
import subprocess
import sys
from pathlib import Path

import pytest

from uam_sim import study
from uam_sim.study import report as study_report

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
PUBLISHED = [("config/study_paper.yaml", "docs/study.md"),
             ("config/study_paper_fair.yaml", "docs/study_fair.md")]


def _load(spec: str, monkeypatch) -> study.Study:
    monkeypatch.chdir(REPO)          # the page names its spec as `make study` gives it
    return study.load_study(spec)


@pytest.mark.unit
@pytest.mark.slow
@pytest.mark.parametrize("spec, doc", PUBLISHED)
def test_published_page_is_what_its_kept_data_gives(spec, doc, monkeypatch):
    st = _load(spec, monkeypatch)
    data = REPO / doc[:-3]
    rows, kept = study_report.read_kept(data)
    page = (REPO / doc).read_text()
    md, summary = study_report.render(st, rows, kept["info"], Path(doc))
    assert md == page, f"re-run: uam-study {spec} --from-data {doc[:-3]} --doc {doc}"
    # summary.json is the same computation (round-tripped through strict JSON)
    assert json.loads(study_report._summary_json(summary)) == kept
    # the kept data is small, and rounded as the report says
    size = (data / study_report.KEPT_RUNS).stat().st_size
    assert size < 400_000, f"{data}/runs.csv.gz is {size} bytes"
    d = study_report.KEPT_DIGITS
    assert all(float(f"{v:.{d}g}") == v for r in rows for v in r.values() if isinstance(v, float))
    # every run of the spec is in the data, once
    keys = {(r["scenario"], r["case"], r["controller"], r["seed"]) for r in rows}
    assert len(keys) == len(rows) == len(study.study_runs(st))
    # one changed value changes the page: the seed-0 run of FONTSM-DOB, case 2, nominal,
    # made 100x worse moves the nominal case-2 rows
    i = next(i for i, r in enumerate(rows) if (r["scenario"], r["case"], r["controller"],
                                                r["seed"]) == ("nominal", "case2", "fontsm_dob", 0))
    changed = [dict(r) for r in rows]
    changed[i]["rmse_x"] *= 100
    md2, _ = study_report.render(st, changed, kept["info"], Path(doc))
    assert md2 != page


@pytest.mark.unit
@pytest.mark.slow
@pytest.mark.parametrize("spec, doc", PUBLISHED)
def test_a_sample_of_the_kept_runs_is_what_this_code_gives(spec, doc, monkeypatch):
    """One seed per scenario (the sweep's cells included), case and controller, and every
    kept failed run of the nominal and realistic scenarios, run again: the same status, and
    each metric equal to the kept value at its kept digits."""
    from uam_sim.batch import run_many
    st = _load(spec, monkeypatch)
    kept, _ = study_report.read_kept(REPO / doc[:-3])
    by = {(r["scenario"], r["case"], r["controller"], int(r["seed"])): r for r in kept}
    runs = {(r.scenario.name, r.spec.case, r.spec.controller, r.spec.seed): r for r in study.study_runs(st)}
    assert set(by) == set(runs)
    cells = sorted({k[:3] for k in by})
    # a seed of each cell, spread over the seeds (not always the first), and the failures
    pick = [(*c, sorted(s for (*cc, s) in by if tuple(cc) == c)[i % 7]) for i, c in enumerate(cells)]
    pick += [k for k, r in by.items() if r["status"] != "ok" and k[0] in ("nominal", "realistic")][:6]
    results = {runs[k].key: res for k, res in zip(pick, run_many([runs[k].spec for k in pick]))}
    # the rows as the study makes them (its rule of sustained saturation included)
    again = study.engine.rows_of([runs[k] for k in pick], results, st.saturation_failure)
    for k, res in zip(pick, study_report.kept_rows(again)):
        row = by[k]
        assert res["status"] == row["status"], (k, res["reason"], row["reason"])
        # the kept metrics (a metric added to the runs since they were kept is not in them)
        metrics = {m: v for m, v in res.items() if isinstance(v, float) and m in row}
        assert metrics, k
        assert not {m for m, v in row.items() if isinstance(v, float) and v == v} - set(res), k
        for m, v in metrics.items():
            assert v == row[m] or (v != v and row[m] != row[m]), (k, m, v, row[m])
    print(f"\n{doc}: {len(pick)} kept runs run again, equal "
          f"({sum(by[k]['status'] != 'ok' for k in pick)} of them failed runs)")


@pytest.mark.cli
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_from_data_recomputes_the_page_without_running(tmp_path):
    spec, doc = PUBLISHED[0]
    p = subprocess.run([str(BIN / "uam-study"), spec, "--from-data", doc[:-3]], cwd=REPO,
                       capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stderr
    assert p.stdout == (REPO / doc).read_text()
    # into a copy: the page, its figures and the same kept data (byte for byte: gzip
    # without a timestamp)
    out = tmp_path / "docs" / "study.md"
    p = subprocess.run([str(BIN / "uam-study"), spec, "--from-data", doc[:-3], "--doc", out],
                       cwd=REPO, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stderr
    assert out.read_text() == (REPO / doc).read_text()
    kept = REPO / doc[:-3]
    for name in (study_report.KEPT_RUNS, study_report.KEPT_SUMMARY):
        assert (out.parent / "study" / name).read_bytes() == (kept / name).read_bytes(), name
    figs = sorted(f.name for f in (out.parent / "study").glob("*.png"))
    assert figs == sorted(f.name for f in kept.glob("*.png")) and figs
    # the data of another study is refused in one line
    p = subprocess.run([str(BIN / "uam-study"), PUBLISHED[1][0], "--from-data", doc[:-3]],
                       cwd=REPO, capture_output=True, text=True, timeout=240)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "paper_fair" in p.stderr
    with gzip.open(kept / study_report.KEPT_RUNS, "rt") as fh:
        assert "wall_s" not in fh.readline()


@pytest.mark.unit
def test_results_headline_is_what_the_kept_summaries_give():
    from uam_sim.study import headline
    page = REPO / "docs" / "results.md"
    assert headline.render_page(page) == page.read_text(), \
        "re-run: python -m uam_sim.study.headline docs/results.md"
    # the words follow the data: the nominal x RMSE row against PD-LESO made not significant
    # says "no different", and the nominal sentence counts one lower comparison less
    study = json.loads((REPO / "docs" / "study" / "summary.json").read_text())
    fair = json.loads((REPO / "docs" / "study_fair" / "summary.json").read_text())
    before = headline.headline(study, fair)
    c = next(c for c in study["comparisons"] if (c["scenario"], c["case"], c["axis"], c["metric"],
                                                  c["baseline"]) == ("nominal", "case2", "x",
                                                                     "rmse", "pd_leso"))
    was = headline.verdict(c)
    c["p_holm"] = 0.5
    after = headline.headline(study, fair)
    row = next(ln for ln in after.splitlines() if ln.startswith("| x | RMSE | PD-LESO |"))
    assert "no different: Holm p = 0.5" in row.split("|")[5]
    if was == "lower":
        n = sum(headline.verdict(x) == "lower" for x in study["comparisons"]
                if (x["scenario"], x["case"]) == ("nominal", "case2"))
        assert f"lower in {n} of 8" in after and f"lower in {n + 1} of 8" in before


@pytest.mark.unit
def test_the_result_pages_name_no_internal_issue_numbers():
    import re
    for name in ("results.md", "study.md", "study_fair.md", "study_tune.md", "study_coupled.md"):
        text = (REPO / "docs" / name).read_text()
        assert not re.search(r"\bissues? \d+", text, re.I), name


@pytest.mark.cli
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_published_tuning_report_is_what_its_kept_data_gives():
    """docs/study_tune.md (the fair tuning: chosen gains, budget curves, Pareto fronts) from
    docs/study_tune/ alone, and config/profile_fair.yaml holds the gains it chose."""
    p = subprocess.run([str(BIN / "uam-study"), "config/study_tune.yaml", "--from-data", "docs/study_tune"],
                       cwd=REPO, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stderr
    assert p.stdout == (REPO / "docs" / "study_tune.md").read_text()
    kept = json.loads((REPO / "docs" / "study_tune" / "summary.json").read_text())
    tune = kept["info"]["tune"]
    from uam_control.config import load_config
    cfg = load_config(profile="fair")
    for c, b in tune["best"].items():
        assert b is not None, c
        for key, v in b["gains"].items():
            sect, name = key.split(".")[1:]
            got = getattr(getattr(cfg.controller, sect), name)
            assert got == (v, v) or got == v, (c, key, got, v)
        # the seeds were disjoint: training, validation and the report's test seeds
    tr, va = set(range(tune["seeds"][0], tune["seeds"][1] + 1)), \
        set(range(tune["validation"]["seeds"][0], tune["validation"]["seeds"][1] + 1))
    test = set(range(kept["seeds"][0], kept["seeds"][1] + 1))
    assert not (tr & va or tr & test or va & test)


@pytest.mark.cli
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_published_coupled_study_is_what_its_kept_data_gives():
    """docs/study_coupled.md (every controller hovering and on the whole aircraft, wind
    levels) from docs/study_coupled/ alone; its aircraft runs ran on the coupled engine."""
    p = subprocess.run([str(BIN / "uam-study"), "config/study_coupled.yaml", "--from-data", "docs/study_coupled"],
                       cwd=REPO, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stderr
    assert p.stdout == (REPO / "docs" / "study_coupled.md").read_text()
    rows, _ = study_report.read_kept(REPO / "docs" / "study_coupled")
    hover = {(r["controller"], r["seed"], r["case"]): r for r in rows if r["scenario"] == "hovering_arm"}
    air = {(r["controller"], r["seed"], r["case"]): r for r in rows if r["scenario"] == "aircraft"}
    assert hover.keys() == air.keys() and len(air) == 180
    assert {k[2] for k in air} == {"hover", "case1", "case2"}
    # the aircraft is another plant: no run of it repeats its hovering twin
    assert all(air[k]["rmse_x"] != hover[k]["rmse_x"] for k in air)
