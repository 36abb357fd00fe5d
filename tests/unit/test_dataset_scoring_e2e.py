"""End to end: build a benchmark, score an oracle detector through ``featbench evaluate``.

The oracle detects the same 200 random null vertices on every shape, mapped through the
shape's ground truth (``x_to_y``).  On exact classes every mapped feature lands back on its
own null vertex, so the repeatability must be 1; on sampling a dropped vertex maps to its
nearest survivor, which lies well inside rho.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from evaluation.io.benchmark import BenchmarkDir

pytest.importorskip("app.commands.scoring", reason="featbench evaluate is not available yet")

TOSCA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "tosca"
EXACT = ("isometry", "scaling", "affine", "noise", "shotnoise", "holes", "microholes",
         "partial", "view", "topology")


def oracle_submission(bench: BenchmarkDir, out: Path, n_points: int = 200) -> Path:
    null_id = bench.manifest.null_ids[0]
    n_x = bench.manifest.shape(null_id).n_vertices
    pts = np.random.default_rng(2011).choice(n_x, size=n_points, replace=False)
    with zipfile.ZipFile(out, "w") as zf:
        zf.writestr("manifest.json", json.dumps(
            {"track": "point-detection", "method": "oracle", "index_base": 0}))
        for entry in bench.manifest.shapes:
            if entry.is_null:
                feats = pts
            else:
                y = bench.load_ground_truth(entry.id).x_to_y[pts]
                feats = np.unique(y[y >= 0])
            zf.writestr(f"{entry.id}.pts", " ".join(str(int(i)) for i in feats) + "\n")
    return out


def score(root: Path, tmp: Path) -> dict:
    from app.cli import main

    bench = BenchmarkDir(root)
    sub = oracle_submission(bench, tmp / "oracle.zip")
    res = tmp / "result.json"
    assert main(["evaluate", "--benchmark", str(root), str(sub), "--out", str(res)]) == 0
    return json.loads(res.read_text())


def check_result(result: dict, bench: BenchmarkDir) -> None:
    rows = {r["shape"]: r for r in result["per_shape"]}
    transformed = [e for e in bench.manifest.shapes if not e.is_null]
    assert set(rows) >= {e.id for e in transformed}
    for e in transformed:
        rep = rows[e.id]["repeatability"]
        if e.cls in EXACT:
            assert rep == pytest.approx(1.0, abs=1e-12), e.id
        elif e.cls == "sampling":
            assert rep >= 0.95, (e.id, rep)
        else:  # rasterize: resampled, GT points near but not on the features
            assert rep >= 0.8, (e.id, rep)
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
