"""SVG curves: well-formed, one polyline per class, values mapped to the axes."""

from __future__ import annotations

import xml.etree.ElementTree as ET

from evaluation.plots import line_chart, result_curves_svg

NS = "{http://www.w3.org/2000/svg}"


def test_line_chart_maps_values_to_pixels() -> None:
    svg = line_chart([0.0, 1.0], {"a": [0.0, 100.0]}, title="t", xlabel="x", ylabel="y",
                     width=400, height=300)
    root = ET.fromstring(svg)
    (poly,) = root.iter(f"{NS}polyline")
    (p0, p1) = [tuple(map(float, p.split(","))) for p in poly.get("points").split()]
    # plot box: left 60, right 150, top 36, bottom 48 -> x in [60, 250], y in [36, 252]
    assert p0 == (60.0, 252.0) and p1 == (250.0, 36.0)


def test_result_curves_one_line_per_class_in_table_order() -> None:
    res = {"track": "point-detection", "method": "m", "benchmark": "b",
           "curves": {"grid": [0, 2.5, 5.0],
                      "by_class": {"noise": [0.1, 0.5, 0.9], "isometry": [0.0, 0.4, 0.8],
                                   "holes": []}}}
    root = ET.fromstring(result_curves_svg(res))
    titles = [p.find(f"{NS}title").text for p in root.iter(f"{NS}polyline")]
    assert titles == ["Isometry", "Noise"]  # paper order; empty curves left out


def test_description_roc_on_a_log_axis_and_dense_has_none() -> None:
    fpr = [0.0, 1e-4, 1e-2, 1.0]
    res = {"track": "point-description", "method": "m", "benchmark": "b",
           "curves": {"x": "fpr", "y": "tpr", "grid": fpr,
                      "by_class": {"noise": [0.0, 0.1, 0.5, 1.0]}}}
    root = ET.fromstring(result_curves_svg(res))
    (poly,) = root.iter(f"{NS}polyline")
    pts = [tuple(map(float, p.split(","))) for p in poly.get("points").split()]
    assert len(pts) == 3  # FPR 0 cannot sit on a log axis
    xs = [p[0] for p in pts]
    assert xs[1] - xs[0] == xs[2] - xs[1]  # 1e-4, 1e-2, 1 are equally spaced
    assert "ROC" in root.find(f"{NS}title").text
    assert result_curves_svg({"track": "dense-description", "curves": {}}) is None
