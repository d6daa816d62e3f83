"""Thesis report: every number of the seed's numerical sections reproduced or explained.

``python -m planner.cli thesis --out DIR [--quick]`` runs one module per chapter
(:mod:`.ch3` pinning, :mod:`.ch4` formation, :mod:`.ch5` circumnavigation, :mod:`.ch6`
coverage, :mod:`.ch7` inspection). Each writes its figures (the seed's axes and
quantities) and a ``summary.json`` into ``DIR/chN/`` and returns report rows
(:mod:`.rows`); :func:`run_report` gathers them into ``DIR/thesis_report.json`` and
``DIR/report.md``. ``quick`` shortens the runs to test size (each chapter's module says
how); the full runs are the ones the README's thesis table quotes.
"""

from __future__ import annotations

import importlib
import os
import time
from pathlib import Path

from planner.thesis.rows import TOLERANCE, write_json

__all__ = ["CHAPTERS", "run_report", "write_markdown"]

CHAPTERS = ("ch3", "ch4", "ch5", "ch6", "ch7")


def _status(r: dict) -> str:
    kind = r["kind"]
    if kind == "qualitative" or r["thesis"] is None:
        return "qualitative"
    if kind == "zero":
        return "0 within tolerance" if r["within_10pct"] else "not 0"
    if kind == "upper_bound":
        return "bound met" if r["within_10pct"] else "bound NOT met"
    return "within 10 %" if r["within_10pct"] else "outside 10 % (see explanation)"


def _cell(text: str) -> str:
    """Text safe inside a markdown table cell."""
    return text.replace("|", "\\|").replace("\n", " ")


def write_markdown(rows: list[dict], path: Path, *, quick: bool, cpu: dict, figures: dict) -> Path:
    """``report.md``: one table of every row, then the figures per chapter."""

    def fmt(v):
        return "-" if v is None else f"{v:.4g}"

    lines = [
        "# Thesis reproduction report",
        "",
        f"Mode: {'quick (test-size runs)' if quick else 'full'}; load average "
        + " ".join(f"{x:.2f}" for x in os.getloadavg())
        + "; CPU time per chapter: "
        + ", ".join(f"{k} {v:.0f} s" for k, v in cpu.items())
        + ".",
        "",
        f"rel_diff = (project - thesis) / |thesis|; a value row matches when |rel_diff| <= {TOLERANCE:.0%}.",
        "",
        "| ch. | quantity | thesis | project | rel_diff | status | explanation |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        rel = "-" if r["rel_diff"] is None else f"{100 * r['rel_diff']:+.1f} %"
        quantity = r["quantity"] + (f" [{r['unit']}]" if r["unit"] else "")
        lines.append(
            f"| {r['chapter']} | {_cell(quantity)} | {fmt(r['thesis'])} | {fmt(r['project'])} | {rel} | "
            f"{_status(r)} | {_cell(r['explanation'])} |"
        )
    lines.append("")
    for ch, names in figures.items():
        lines.append(f"## {ch}")
        lines += [f"![{n}]({ch}/{n})" for n in names]
        lines.append("")
    path.write_text("\n".join(lines) + "\n")
    return path


def run_report(out: str | os.PathLike, *, quick: bool = False, chapters=CHAPTERS, log=print) -> list[dict]:
    """Run ``chapters`` into ``out``; write ``thesis_report.json`` and ``report.md``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    cpu: dict = {}
    figs: dict = {}
    for ch in chapters:
        module = importlib.import_module(f"planner.thesis.{ch}")
        t0 = time.process_time()
        res = module.run(out / ch, quick=quick)
        cpu[ch] = time.process_time() - t0
        rows += res["rows"]
        figs[ch] = res["figures"]
        if log:
            log(f"{ch}: {len(res['rows'])} rows, {len(res['figures'])} figures, CPU {cpu[ch]:.1f} s")
    write_json(out / "thesis_report.json", rows)
    write_markdown(rows, out / "report.md", quick=quick, cpu=cpu, figures=figs)
    return rows
