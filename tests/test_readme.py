"""The README's parameter table is the schema's (not a hand-kept copy)."""

from scripts.readme_params import README, readme_table

from planner.schema import markdown_table
from planner.sections import all_sections


def test_readme_parameter_table_matches_the_schema():
    table = readme_table(README.read_text(encoding="utf-8"))
    assert table is not None, "README lacks the <!-- params:begin/end --> markers"
    assert table == markdown_table(all_sections()), "run: .venv/bin/python -m scripts.readme_params"
