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
