"""Documentation that is generated from the code must match it."""
from pathlib import Path

import pytest

from uam_control.config import load_config
from uam_control.tools.paramdoc import parameters_markdown

pytestmark = pytest.mark.unit
REPO = Path(__file__).resolve().parent.parent


def test_parameter_table_is_current():
    doc = (REPO / "docs" / "parameters.md").read_text()
    assert doc == parameters_markdown(load_config()), "re-run: python -m uam_control.tools.paramdoc > docs/parameters.md"


def test_readme_starts_with_the_two_commands_and_ci_runs_the_same():
    lines = (REPO / "README.md").read_text().splitlines()
    code = [ln.split("#")[0].strip() for ln in lines[:8] if ln.startswith("make ")]
    assert code == ["make demo", "make test"]
    assert "make test" in (REPO / ".ci" / "run").read_text()


@pytest.mark.parametrize("folder", sorted(p.name for p in (REPO / "docs" / "data").iterdir()
                                          if p.is_dir()) if (REPO / "docs" / "data").is_dir() else [])
def test_side_by_side_pages_are_what_their_data_gives(folder, tmp_path):
    """docs/benchmarks_<folder>.md is bench/side_by_side.py's rendering of docs/data/<folder>,
    and a figure changed in the data changes the page (the check can fail)."""
    import importlib.util
    import json
    import shutil
    spec = importlib.util.spec_from_file_location("side_by_side", REPO / "bench" / "side_by_side.py")
    sbs = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sbs)
    data = REPO / "docs" / "data" / folder
    page = REPO / "docs" / f"benchmarks_{folder}.md"
    assert page.read_text() == sbs.render(data), f"re-run: python bench/side_by_side.py docs/data/{folder}"
    # one figure altered in a copy of the data: the rendering no longer matches the page
    copy = REPO / "docs" / "data" / f".tmp_{folder}_{tmp_path.name}"
    shutil.copytree(data, copy)
    try:
        first = sorted(copy.glob("*.json"))[0]
        d = json.loads(first.read_text())
        d["machine"]["date_utc"] = "1970-01-01T00:00:00Z"
        first.write_text(json.dumps(d))
        assert sbs.render(copy).replace(copy.name, folder) != page.read_text()
    finally:
        shutil.rmtree(copy)


def test_the_tuned_profile_and_the_tuning_table_are_the_kept_search():
    """config/profile_tuned.yaml holds the best point of each controller in
    docs/tuning/tune_gains.json (6 digits, as bench/tune_gains.py writes it), and the table
    of docs/controllers.md gives that search's objectives and points."""
    import json
    import re

    import yaml
    kept = json.loads((REPO / "docs" / "tuning" / "tune_gains.json").read_text())
    prof = yaml.safe_load((REPO / "config" / "profile_tuned.yaml").read_text())["/**"]["ros__parameters"]
    for c, r in kept.items():
        assert r["values"], f"{c}: no feasible point in the kept search"
        for key, v in r["values"].items():
            _, sect, name = key.split(".")
            assert prof["controller"][sect][name] == [float(f"{v:.6g}")] * 2, (c, key)
    doc = (REPO / "docs" / "controllers.md").read_text()
    rows = dict(re.findall(r"^\| (\w+) \| ([0-9.]+) \| .* \|$", doc, re.M))
    assert set(rows) >= set(kept), sorted(set(kept) - set(rows))
    for c, r in kept.items():
        assert rows[c] == f"{r['objective_m'] * 1e3:.4f}", c


def test_the_docs_name_no_internal_issue_numbers():
    """A user cannot look up "issue 12": the docs say what changed, not which ticket."""
    import re
    pages = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
    hits = [f"{p.name}:{i + 1}: {ln.strip()[:80]}" for p in pages
            for i, ln in enumerate(p.read_text().splitlines())
            if re.search(r"\b[Ii]ssue \d+|\bissue's\b", ln)]
    assert not hits, "\n".join(hits)
