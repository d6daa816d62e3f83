"""Rewrite the README's parameter table from the one schema (``python -m scripts.readme_params``).

The table sits between ``<!-- params:begin -->`` and ``<!-- params:end -->``; tests/test_readme.py
fails when it differs from :func:`planner.schema.markdown_table` of every section."""

from __future__ import annotations

import re
from pathlib import Path

from planner.schema import markdown_table
from planner.sections import all_sections

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCK = re.compile(r"(<!-- params:begin -->\n)(.*?)(<!-- params:end -->)", re.S)


def readme_table(text: str) -> str | None:
    """The table currently in the README text (None without markers)."""
    found = BLOCK.search(text)
    return None if found is None else found.group(2)


def main() -> None:
    text = README.read_text(encoding="utf-8")
    table = markdown_table(all_sections())
    README.write_text(BLOCK.sub(lambda m: m.group(1) + table + m.group(3), text), encoding="utf-8")


if __name__ == "__main__":
    main()
