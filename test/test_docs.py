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
