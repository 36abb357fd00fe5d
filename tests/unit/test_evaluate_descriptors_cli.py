"""End to end for the description tracks: tiny benchmark -> bundle -> featbench evaluate."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from evaluation.io.benchmark import BenchmarkDir
from evaluation.io.formats import write_bundle
from tests.conftest import write_tiny_benchmark

NULL = "tiny.null.0"


@pytest.fixture
def bench(tmp_path: Path) -> Path:
    """The shared tiny benchmark (a grid null, noise 1-2 and holes 1; rho 2)."""
    return write_tiny_benchmark(tmp_path)


def run(*args: object) -> int:
    return main([str(a) for a in args])


def score(bench: Path, sub: Path, out: Path) -> dict:
    assert run("evaluate", "--benchmark", bench, sub, "--out", out) == 0
    return json.loads(out.read_text())


def test_point_description_perfect_and_deterministic(bench: Path, tmp_path: Path,
                                                     capsys) -> None:
    b = BenchmarkDir(bench)
    p = b.load_shape(NULL).vertices
    fx = np.arange(0, 441, 7)
    pts, desc = {NULL: fx}, {NULL: p[fx]}
    for s in b.manifest.shapes:
        if not s.is_null:
            gt = b.load_ground_truth(s.id)
            y = gt.x_to_y[fx]
            y = np.concatenate([y[y >= 0], y[y >= 0][:3]])  # 3 duplicates, dropped with rows
            pts[s.id] = y
            d = p[gt.y_to_x[y]].copy()
            d[-3:] = 99.0  # the duplicates' rows are ignored
            desc[s.id] = d
    sub = write_bundle(tmp_path / "s.zip", "point-description", "oracle", points=pts,
                       descriptors=desc)
    res = score(bench, sub, tmp_path / "r.json")
    assert res["track"] == "point-description" and res["headline_key"] == "mean_distance"
    for r in res["per_shape"]:
        assert r["mean_distance"] == 0.0 and r["roc_auc"] == 1.0 and r["n_duplicates"] == 3
        assert r["n_positives"] == r["n_with_gt"] and r["flags"] == []
    assert res["table"]["rows"]["noise"] == {"1": 0.0, "<=2": 0.0}
    assert res["summary"]["roc_auc"] == 1.0 and res["summary"]["headline"] == 0.0
    assert len(res["curves"]["grid"]) == 201 and res["curves"]["by_class"]["noise"][0] == 1.0
    printed = capsys.readouterr().out
    assert "normalised" in printed and "ROC AUC 1.000" in printed
    res2 = score(bench, sub, tmp_path / "r2.json")
    assert res2 == res
    assert (tmp_path / "r.json").read_bytes() == (tmp_path / "r2.json").read_bytes()


def test_point_description_shuffled_rows_are_chance(bench: Path, tmp_path: Path) -> None:
    b = BenchmarkDir(bench)
    r = np.random.default_rng(11)
    pts = {s.id: r.choice(s.n_vertices, 150, replace=False) for s in b.manifest.shapes}
    desc = {s.id: r.normal(size=(150, 8)) for s in b.manifest.shapes}
    sub = write_bundle(tmp_path / "s.zip", "point-description", "random", points=pts,
                       descriptors=desc, descriptor_format="txt")
    res = score(bench, sub, tmp_path / "r.json")
    for rec in res["per_shape"]:
        # seeded run: |mean_distance - 1| <= 0.08, |AUC - 0.5| <= 0.06 (~50 positives each)
        assert abs(rec["mean_distance"] - 1.0) < 0.15
        assert abs(rec["roc_auc"] - 0.5) < 0.12
        assert rec["n_ignored"] > 0 and rec["n_negatives"] > 0


def test_region_description_perfect(bench: Path, tmp_path: Path) -> None:
    b = BenchmarkDir(bench)
    p = b.load_shape(NULL).vertices
    idx = np.arange(441).reshape(21, 21)
    null_regions = [idx[i:i + 5, j:j + 5].ravel() for i in (0, 8, 15) for j in (0, 8, 15)]
    regs = {NULL: null_regions}
    desc = {NULL: np.array([p[r].mean(axis=0) for r in null_regions])}
    for s in b.manifest.shapes:
        if not s.is_null:
            gt = b.load_ground_truth(s.id)
            yr = [gt.x_to_y[r][gt.x_to_y[r] >= 0] for r in null_regions]
            kept = [m for m, r in enumerate(yr) if len(r)]
            regs[s.id] = [yr[m] for m in kept]
            # the perfect descriptor of a transformed region is its null region's
            desc[s.id] = desc[NULL][kept]
    sub = write_bundle(tmp_path / "s.zip", "region-description", "oracle", regions=regs,
                       descriptors=desc)
    res = score(bench, sub, tmp_path / "r.json")
    by = {r["shape"]: r for r in res["per_shape"]}
    for rec in by.values():
        assert rec["roc_auc"] == 1.0 and rec["n_ignored"] == 0
        assert rec["mean_distance"] == 0.0
    assert by["tiny.noise.1"]["n_positives"] == 9
    # the hole (x < 4) keeps one row of the regions at x in 0..4: masked to the covered
    # part, they still overlap their null region fully
    assert by["tiny.holes.1"]["n_positives"] == by["tiny.holes.1"]["n_regions"] == 9
    assert res["summary"]["roc_auc"] == 1.0


def test_dense_description_oracle_and_raw_coordinates(bench: Path, tmp_path: Path,
                                                      capsys) -> None:
    b = BenchmarkDir(bench)
    p = b.load_shape(NULL).vertices
    oracle = {NULL: p}
    raw = {NULL: p}
    for s in b.manifest.shapes:
        if not s.is_null:
            gt = b.load_ground_truth(s.id)
            f = np.zeros((s.n_vertices, 3))
            f[gt.has_gt] = p[gt.y_to_x[gt.has_gt]]
            oracle[s.id] = f
            raw[s.id] = b.load_shape(s.id).vertices
    sub = write_bundle(tmp_path / "o.zip", "dense-description", "oracle", descriptors=oracle)
    res = score(bench, sub, tmp_path / "o.json")
    assert [r["mean_distance"] for r in res["per_shape"]] == [0.0, 0.0, 0.0]
    assert res["table"]["average"]["<=2"] == 0.0
    # both sides are recorded and tabulated; the headline is the protocol's dense side
    assert all(r["dense_side"] == "null" for r in res["per_shape"])
    assert [r["mean_distance_y"] for r in res["per_shape"]] == [0.0, 0.0, 0.0]
    assert {"mean_distance_null", "mean_distance_y"} <= set(res["tables"])
    assert "MU_SAMPLED" not in res["per_shape"][0]["flags"]
    assert "Average over classes" in capsys.readouterr().out
    sub = write_bundle(tmp_path / "r.zip", "dense-description", "xyz", descriptors=raw)
    res = score(bench, sub, tmp_path / "r.json")
    # identity_spec / subset_spec copy the coordinates: raw xyz are perfect here too
    assert [r["mean_distance"] for r in res["per_shape"]] == [0.0, 0.0, 0.0]
    assert run("validate", "--benchmark", bench, sub) == 0


def test_invalid_description_bundle_exits_2(bench: Path, tmp_path: Path, capsys) -> None:
    b = BenchmarkDir(bench)
    desc = {s.id: np.zeros((s.n_vertices - (s.id == "tiny.noise.2"), 2))
            for s in b.manifest.shapes}
    sub = write_bundle(tmp_path / "s.zip", "dense-description", "bad", descriptors=desc)
    assert run("evaluate", "--benchmark", bench, sub, "--out", tmp_path / "r.json") == 2
    assert "tiny.noise.2.desc.npy: [ROW_COUNT]" in capsys.readouterr().err
    assert run("validate", "--benchmark", bench, sub) == 2


def test_empty_and_invalid_rows_score_without_crashing(bench: Path, tmp_path: Path) -> None:
    b = BenchmarkDir(bench)
    r = np.random.default_rng(5)
    pts = {s.id: r.choice(s.n_vertices, 40, replace=False) for s in b.manifest.shapes}
    desc = {s.id: r.normal(size=(40, 4)) for s in b.manifest.shapes}
    pts["tiny.noise.1"] = np.zeros(0, np.int64)
    desc["tiny.noise.1"] = np.zeros((0, 4))
    desc["tiny.noise.2"][:5] = np.nan
    sub = write_bundle(tmp_path / "s.zip", "point-description", "m", points=pts,
                       descriptors=desc)
    res = score(bench, sub, tmp_path / "r.json")
    by = {x["shape"]: x for x in res["per_shape"]}
    assert by["tiny.noise.1"]["mean_distance"] is None  # NaN is stored as null
    assert "NO_POS" in by["tiny.noise.1"]["flags"]
    assert by["tiny.noise.2"]["n_invalid"] == 5 and by["tiny.noise.2"]["roc_auc"] is not None
    assert res["summary"]["n_invalid_rows"] == 5
    assert any(w["code"] == "INVALID_ROWS" for w in res["warnings"])


@pytest.mark.parametrize("track", ["point-description", "dense-description"])
def test_forked_scoring_is_identical(bench: Path, tmp_path: Path, track: str) -> None:
    from evaluation.evaluate import evaluate
    from evaluation.io.formats import read_bundle

    b = BenchmarkDir(bench)
    r = np.random.default_rng(8)
    if track == "dense-description":
        kw = {"descriptors": {s.id: r.normal(size=(s.n_vertices, 5)) for s in b.manifest.shapes}}
    else:
        pts = {s.id: r.choice(s.n_vertices, 60, replace=False) for s in b.manifest.shapes}
        kw = {"points": pts,
              "descriptors": {s.id: r.normal(size=(60, 5)) for s in b.manifest.shapes}}
    sub = write_bundle(tmp_path / "s.zip", track, "m", **kw)
    bundle = read_bundle(sub, b.manifest)
    one = evaluate(b, bundle, n_jobs=1)
    two = evaluate(b, bundle, n_jobs=2)
    assert json.dumps(one, sort_keys=True) == json.dumps(two, sort_keys=True)
    assert [x["shape"] for x in one["per_shape"]] == ["tiny.noise.1", "tiny.noise.2",
                                                      "tiny.holes.1"]
