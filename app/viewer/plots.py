"""The thesis-style plots of a plan (plotly figures shown in the GUI's Plots tab): total
error (cloud estimate and truth), per-UAV coverage, and the cloud-access raster."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.viewer.state import PlanState, agent_palette

__all__ = [
    "FigureJson",
    "PlotHandles",
    "series_figure",
    "per_uav_series",
    "raster_figure",
    "update_plots",
    "report_html",
]


class FigureJson:
    """A plotly figure as the plain ``{"data": [...], "layout": {...}}`` that plotly.js
    draws, for viser's plotly handle (which only calls ``to_json()``). Built from dicts and
    lists instead of ``plotly.graph_objects``: validating a graph-objects figure cost
    ~270 ms per update of the three plots (1 Hz per browser, on the render thread, which
    then missed its ticks: bench/viewer.py); these take well under a millisecond."""

    def __init__(self, spec: dict):
        self.spec = spec

    def to_json(self) -> str:
        return json.dumps(self.spec, allow_nan=False, separators=(",", ":"))


def _rgb(color) -> str:
    return "rgb(%d, %d, %d)" % tuple(int(c) for c in color)


def _values(y: np.ndarray, digits: int) -> list:
    """``y: (T,) float`` as JSON numbers, None (a gap in the line) where not finite."""
    y = np.round(np.asarray(y, dtype=np.float64), digits)
    out: list = y.tolist()
    for k in np.flatnonzero(~np.isfinite(y)):
        out[k] = None
    return out


def _layout(title: str, margin_left: int, **extra) -> dict:
    return {
        "margin": {"l": margin_left, "r": 10, "t": 30, "b": 35},
        "plot_bgcolor": "white",
        "title": {"text": title, "font": {"size": 13}, "x": 0.5},
        "xaxis": {"title": {"text": "t (s)"}, "gridcolor": "#ddd"},
        **extra,
    }


@dataclass
class PlotHandles:
    """The three plotly GUI handles of one browser session."""

    error: Any
    gamma: Any
    raster: Any

    @classmethod
    def add(cls, gui) -> "PlotHandles":
        # Plotly, not uPlot: a uPlot created inside a hidden tab keeps a zero width.
        return cls(
            gui.add_plotly(series_figure("Cloud-estimated total error", np.zeros(0), [], [], []), aspect=1.5),
            gui.add_plotly(series_figure("Per-UAV coverage", np.zeros(0), [], [], []), aspect=1.5),
            gui.add_plotly(raster_figure([], 0), aspect=2.0),
        )


def series_figure(
    title: str,
    t: np.ndarray,
    ys: list[np.ndarray],
    names: list[str],
    colors: list[tuple],
    *,
    dashed: frozenset | set = frozenset(),
    step: bool = False,
    max_points: int = 400,
) -> FigureJson:
    """A small plotly line chart of ``ys[k]: (T,)`` over ``t: (T,)`` (thinned to
    ``max_points`` samples; NaN samples are gaps); a ``y`` of another length is left out."""
    t = np.asarray(t, dtype=np.float64)
    keep = np.unique(np.linspace(0, len(t) - 1, min(len(t), max_points)).astype(int)) if len(t) else np.zeros(0, int)
    x = _values(t[keep], 3)
    data = []
    for k, (y, name) in enumerate(zip(ys, names)):
        y = np.asarray(y, dtype=np.float64)
        if len(y) != len(t):
            continue
        line: dict = {"color": _rgb(colors[k % len(colors)]), "width": 2, "shape": "hv" if step else "linear"}
        if k in dashed:
            line["dash"] = "dash"
        data.append({"type": "scatter", "x": x, "y": _values(y[keep], 4), "mode": "lines", "name": name, "line": line})
    layout = _layout(
        title,
        45,
        legend={"orientation": "h", "y": -0.3, "font": {"size": 10}},
        showlegend=len(ys) > 1,
        yaxis={"gridcolor": "#ddd", "rangemode": "tozero"},
    )
    return FigureJson({"data": data, "layout": layout})


def per_uav_series(
    t: np.ndarray, gamma_per_agent: list[list[float]], accesses: list, n: int, history: dict
) -> tuple[str, np.ndarray, list[np.ndarray]]:
    """What the per-UAV plot shows: the result history's per-agent coverage
    (``coverage_per_agent`` or ``gamma_per_agent``, (T, N)) once known; live, the events'
    per-agent Γ_i when they carry it, else each UAV's cumulative cloud accesses."""
    for key, title in (
        ("gamma_per_agent", "Per-UAV coverage Γ_i"),
        ("coverage_per_agent", "Per-UAV cumulated coverage"),
    ):
        values = history.get(key)
        if history.get("t") and values:
            arr = np.asarray(values, dtype=np.float64)
            th = np.asarray(history["t"], dtype=np.float64)
            if arr.ndim == 2 and len(arr) == len(th):
                return title, th, [arr[:, i] for i in range(arr.shape[1])]
    if gamma_per_agent and all(len(g) == len(t) and len(g) for g in gamma_per_agent):
        return "Per-UAV coverage Γ_i", t, [np.asarray(g, dtype=np.float64) for g in gamma_per_agent]
    acc = np.array([(a[0], a[1]) for a in accesses], dtype=np.float64).reshape(-1, 2)
    ys = [np.searchsorted(np.sort(acc[acc[:, 1] == i, 0]), t, side="right").astype(np.float64) for i in range(n)]
    return "Cloud accesses per UAV (cumulative)", t, ys


def raster_figure(accesses: list, n_agents: int) -> FigureJson:
    """Each UAV's cloud accesses ``(t, agent, ...)`` as ticks on its row."""
    pal = agent_palette(max(n_agents, 1))
    data = []
    for i in range(n_agents):
        ts = [float(a[0]) for a in accesses if a[1] == i]
        data.append(
            {
                "type": "scatter",
                "x": _values(np.asarray(ts), 3),
                "y": [i] * len(ts),
                "mode": "markers",
                "name": f"UAV {i}",
                "marker": {"symbol": "line-ns-open", "size": 14, "line": {"width": 2}, "color": _rgb(pal[i])},
            }
        )
    layout = _layout(
        "Cloud accesses",
        40,
        showlegend=False,
        yaxis={"title": {"text": "UAV"}, "dtick": 1, "range": [-0.6, max(n_agents, 1) - 0.4]},
    )
    return FigureJson({"data": data, "layout": layout})


def update_plots(handles: "PlotHandles", st: PlanState) -> None:
    """Thesis-style plots: total error (cloud estimate and truth), per-UAV coverage, and
    the cloud-access raster. Live from the events; from the result's history once the
    plan has finished (finer, and with the per-UAV coverage the events do not carry)."""
    with st.lock:
        s = st.series
        t = np.asarray(s["t"], dtype=np.float64)
        e_cloud = np.asarray(s["E_cloud"], dtype=np.float64)
        e_true = np.asarray(s["E_true"], dtype=np.float64)
        coverage = np.asarray(s["coverage"], dtype=np.float64)
        accesses = list(st.accesses)
        n = st.n_agents
        hist = (st.result or {}).get("history") or {}
        per_agent = [list(g) for g in st.gamma_per_agent]
    pal = [tuple(int(c) for c in rgb) for rgb in agent_palette(max(n, 1))]
    if hist.get("t") and (hist.get("E_cloud") or hist.get("E_true")):
        t_h = np.asarray(hist["t"], dtype=np.float64)
        ys = [np.asarray(hist[k], dtype=np.float64) for k in ("E_cloud", "E_true") if hist.get(k)]
        names = [k.replace("_", " ") for k in ("E_cloud", "E_true") if hist.get(k)]
        handles.error.figure = series_figure(
            "Total error", t_h, ys, names, [(31, 119, 180), (120, 120, 120)], dashed={1}
        )
    elif len(t) >= 2:
        if np.all(np.isnan(e_cloud)):  # planners without a cloud error: uncovered share instead
            handles.error.figure = series_figure(
                "Landmarks not done (share)", t, [1.0 - coverage], ["not done"], [(31, 119, 180)]
            )
        else:
            handles.error.figure = series_figure(
                "Cloud-estimated total error",
                t,
                [e_cloud, e_true],
                ["E cloud", "E true"],
                [(31, 119, 180), (120, 120, 120)],
                dashed={1},
            )
    if n:
        title, t_g, ys = per_uav_series(t, per_agent, accesses, n, hist)
        handles.gamma.figure = series_figure(
            title, t_g, ys, [f"UAV {i}" for i in range(len(ys))], pal, step=title.startswith("Cloud accesses")
        )
    handles.raster.figure = raster_figure(accesses, n)


def report_html(markdown: str) -> str:
    """A comparison report (Markdown: headings, paragraphs, pipe tables) as HTML whose wide
    tables scroll inside the panel instead of being cut off at its edge."""
    import html

    out: list[str] = []
    rows: list[list[str]] = []

    def flush() -> None:
        if not rows:
            return
        head, body = rows[0], [r for r in rows[1:] if not all(set(c) <= set(":- ") for c in r)]
        cells = "".join(f"<th style='padding:2px 6px;text-align:left'>{html.escape(c)}</th>" for c in head)
        lines = "".join(
            "<tr>" + "".join(f"<td style='padding:2px 6px'>{html.escape(c)}</td>" for c in r) + "</tr>" for r in body
        )
        out.append(
            "<div style='overflow-x:auto;max-width:100%'><table style='font-size:0.75em;border-collapse:"
            f"collapse;white-space:nowrap'><tr>{cells}</tr>{lines}</table></div>"
        )
        rows.clear()

    for line in markdown.splitlines():
        text = line.strip()
        if text.startswith("|") and text.endswith("|"):
            rows.append([c.strip() for c in text[1:-1].split("|")])
            continue
        flush()
        if text.startswith("#"):
            level = min(len(text) - len(text.lstrip("#")) + 2, 6)
            out.append(f"<h{level} style='margin:6px 0 2px'>{html.escape(text.lstrip('#').strip())}</h{level}>")
        elif text:
            out.append(f"<div style='font-size:0.85em'>{html.escape(text)}</div>")
    flush()
    return "".join(out)
