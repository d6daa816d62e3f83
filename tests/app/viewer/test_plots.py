"""The Plots tab's figures: plain plotly JSON that plotly's own schema accepts."""

from __future__ import annotations

import json

import numpy as np
import plotly.graph_objects as go
import pytest

from app.viewer.plots import raster_figure, series_figure


def _validated(fig) -> dict:
    """The figure's JSON, after plotly's graph objects validated it (raises on any property
    plotly.js does not know or a value of the wrong type)."""
    spec = json.loads(fig.to_json())
    go.Figure(spec)
    return spec


def test_series_figure_is_valid_plotly_with_gaps_thinning_and_styles():
    t = np.linspace(0.0, 10.0, 1000)
    y0 = np.sin(t)
    y0[5] = np.nan
    y1 = np.cos(t)
    spec = _validated(
        series_figure("Total error", t, [y0, y1, np.ones(3)], ["a", "b", "short"], [(1, 2, 3)], dashed={1}, step=True)
    )
    a, b = spec["data"]  # the series of another length is left out
    assert len(a["x"]) == len(a["y"]) == 400
    assert a["x"][0] == 0.0 and a["x"][-1] == 10.0
    keep = np.unique(np.linspace(0, 999, 400).astype(int))
    assert keep[2] == 5 and a["y"][2] is None  # the NaN sample kept is a gap
    assert a["y"][3] == pytest.approx(np.sin(t[keep[3]]), abs=1e-4)
    assert all(v is None or np.isfinite(v) for v in a["y"])
    assert a["line"]["color"] == "rgb(1, 2, 3)" and a["line"]["shape"] == "hv" and "dash" not in a["line"]
    assert b["line"]["dash"] == "dash" and b["name"] == "b"
    assert spec["layout"]["title"]["text"] == "Total error" and spec["layout"]["showlegend"] is True


def test_series_figure_keeps_every_sample_of_a_short_series_and_nan_as_gaps():
    t = np.arange(5.0)
    y = np.array([0.0, 1.0, np.nan, np.inf, 4.0])
    (trace,) = _validated(series_figure("x", t, [y], ["y"], [(0, 0, 0)]))["data"]
    assert trace["x"] == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert trace["y"] == [0.0, 1.0, None, None, 4.0]


def test_empty_figures_are_valid():
    assert _validated(series_figure("t", np.zeros(0), [], [], []))["data"] == []
    assert _validated(raster_figure([], 0))["data"] == []


def test_raster_figure_puts_each_access_on_its_uav_row():
    accesses = [(1.0, 0, "trigger"), (2.5, 1, "trigger"), (3.0, 0, "done"), (4.0, 7, "unknown UAV")]
    spec = _validated(raster_figure(accesses, 2))
    rows = {tr["name"]: (tr["x"], tr["y"]) for tr in spec["data"]}
    assert rows == {"UAV 0": ([1.0, 3.0], [0, 0]), "UAV 1": ([2.5], [1])}
    assert spec["layout"]["yaxis"]["range"] == [-0.6, 1.6]
