"""End to end: build a benchmark, score an oracle detector through ``featbench evaluate``.

The oracle detects the same 200 random null vertices on every shape, mapped through the
shape's ground truth (``x_to_y``).  On exact classes every mapped feature lands back on its
own null vertex, so the repeatability must be 1.  On sampling (and rasterize) the GT point
of a feature is near, not on, its null vertex: the scorer's geodesic repeatability must lie
between the value computed with edge-graph (Dijkstra) distances, which over-estimate
geodesics, and the value computed with Euclidean distances, which under-estimate them.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from evaluation.io.benchmark import BenchmarkDir

TOSCA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "tosca"
EXACT = ("isometry", "scaling", "affine", "noise", "shotnoise", "holes", "microholes",
         "partial", "view", "topology")


def oracle_points(bench: BenchmarkDir, n_points: int = 200) -> np.ndarray:
    n_x = bench.manifest.shape(bench.manifest.null_ids[0]).n_vertices
    return np.random.default_rng(2011).choice(n_x, size=n_points, replace=False)


def oracle_features(bench: BenchmarkDir, shape_id: str, pts: np.ndarray) -> np.ndarray:
    if bench.manifest.shape(shape_id).is_null:
        return pts
    y = bench.load_ground_truth(shape_id).x_to_y[pts]
    return np.unique(y[y >= 0])


def oracle_submission(bench: BenchmarkDir, out: Path, pts: np.ndarray) -> Path:
    with zipfile.ZipFile(out, "w") as zf:
        zf.writestr("manifest.json", json.dumps(
            {"track": "point-detection", "method": "oracle", "index_base": 0}))
        for entry in bench.manifest.shapes:
            feats = oracle_features(bench, entry.id, pts)
            zf.writestr(f"{entry.id}.pts", " ".join(str(int(i)) for i in feats) + "\n")
    return out


def score(root: Path, tmp: Path) -> dict:
    from app.cli import main

    bench = BenchmarkDir(root)
    sub = oracle_submission(bench, tmp / "oracle.zip", oracle_points(bench))
    res = tmp / "result.json"
    assert main(["evaluate", "--benchmark", str(root), str(sub), "--out", str(res)]) == 0
    return json.loads(res.read_text())


def repeatability_bounds(bench: BenchmarkDir, shape_id: str) -> tuple[float, float]:
    """(lower, upper) repeatability of the oracle: Dijkstra and Euclidean distances."""
    from scipy.sparse.csgraph import dijkstra

    from evaluation.transforms.common import edge_graph

    pts = oracle_points(bench)
    x = bench.load_shape(bench.manifest.null_ids[0])
    gt = bench.load_ground_truth(shape_id).y_to_x[oracle_features(bench, shape_id, pts)]
    gt = gt[gt >= 0]
    rho = bench.manifest.rho
    graph = dijkstra(edge_graph(x), directed=False, indices=pts, limit=rho * (1 + 1e-9))
    lower = float(np.mean((graph[:, gt] <= rho).any(axis=0)))
    eucl = np.linalg.norm(x.vertices[pts][:, None] - x.vertices[gt][None], axis=2)
    upper = float(np.mean((eucl <= rho * (1 + 1e-9)).any(axis=0)))
    return lower, upper


def check_result(result: dict, bench: BenchmarkDir) -> None:
    rows = {r["shape"]: r for r in result["per_shape"]}
    transformed = [e for e in bench.manifest.shapes if not e.is_null]
    assert set(rows) >= {e.id for e in transformed}
    for e in transformed:
        rep = rows[e.id]["repeatability"]
        if e.cls in EXACT:
            assert rep == pytest.approx(1.0, abs=1e-12), e.id
        else:  # sampling, rasterize
            lower, upper = repeatability_bounds(bench, e.id)
            assert lower - 1e-12 <= rep <= upper + 1e-12, (e.id, lower, rep, upper)
            assert rep >= 0.5, (e.id, rep)  # the oracle stays far above chance
    for cls in {e.cls for e in transformed} & set(EXACT):
        assert result["table"]["rows"][cls]["<=5"] == pytest.approx(100.0, abs=1e-9)


def test_small_build_scored_end_to_end(tmp_path):
    import trimesh

    from evaluation import datasets
    from evaluation.types import Shape

    ico = trimesh.creation.icosphere(subdivisions=4)
    u = np.asarray(ico.vertices) / np.linalg.norm(ico.vertices, axis=1, keepdims=True)
    axes = np.vstack([np.eye(3), -np.eye(3)])
    r = 1.0 + 3.0 * np.exp(-(1.0 - u @ axes.T) / 0.08).sum(axis=1)
    src = datasets.NullSource(Shape(u * r[:, None] * 20.0, ico.faces), "star", "test:star")
    root = tmp_path / "bench"
    datasets.build(root, null=src, classes=("scaling", "noise", "holes", "partial",
                                            "sampling"), previews=False)
    check_result(score(root, tmp_path), BenchmarkDir(root))


@pytest.mark.slow
@pytest.mark.tosca
@pytest.mark.skipif(not (TOSCA / "michael5.off").is_file(), reason="TOSCA meshes not present")
def test_tosca_build_scored_end_to_end(tmp_path):
    from evaluation import datasets
    from evaluation.protocol import DEFAULT_CLASSES
    from evaluation.transforms import registry

    classes = []
    for c in DEFAULT_CLASSES:
        try:
            registry.get(c)
            classes.append(c)
        except ModuleNotFoundError:
            continue
    root = tmp_path / "michael"
    datasets.build(root, null=TOSCA / "michael0.off",
                   poses=[TOSCA / f"michael{i}.off" for i in range(1, 6)], classes=classes,
                   previews=False)
    bench = BenchmarkDir(root)
    assert len(bench.manifest.shapes) == 1 + 5 * len(classes)
    check_result(score(root, tmp_path), bench)
