"""End to end: tiny benchmark directory -> submission zip -> featbench evaluate/validate."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from evaluation.io.benchmark import BenchmarkDir
from evaluation.io.formats import write_bundle
from evaluation.protocol import PROTOCOL, PROTOCOL_V1
from tests.conftest import grid_mesh, identity_spec, subset_spec


@pytest.fixture
def bench(make_benchmark) -> Path:
    null = grid_mesh(21)
    r = np.random.default_rng(0)
    specs = [identity_spec("tiny.null.0", "noise", k, null, r.permutation(null.n_vertices))
             for k in (1, 2)]
    keep = np.flatnonzero(null.vertices[:, 0] >= 4.0)
    specs.append(subset_spec("tiny.null.0", "holes", 1, null, keep))
    return make_benchmark(null, specs, rho=2.0)


def oracle(bench_dir: Path, fx: np.ndarray) -> dict[str, np.ndarray]:
    """The perfect detector: c^-1(F(X)) on every transformed shape."""
    b = BenchmarkDir(bench_dir)
    pts = {"tiny.null.0": fx}
    for s in b.manifest.shapes:
        if not s.is_null:
            x_to_y = b.load_ground_truth(s.id).x_to_y
            y = x_to_y[fx]
            pts[s.id] = y[y >= 0]
    return pts


def run(*args: str) -> int:
    return main([str(a) for a in args])


def test_perfect_detector_scores_100(bench: Path, tmp_path: Path, capsys) -> None:
    fx = np.array([5, 50, 120, 300, 410])
    sub = write_bundle(tmp_path / "s.zip", "point-detection", "oracle", points=oracle(bench, fx))
    out = tmp_path / "r.json"
    assert run("evaluate", "--benchmark", bench, sub, "--out", out) == 0
    res = json.loads(out.read_text())
    assert res["track"] == "point-detection" and res["protocol"] == PROTOCOL
    assert res["benchmark"] == "tiny" and res["rho"] == 2.0
    assert res["evaluator_version"]
    assert {r["shape"] for r in res["per_shape"]} == {"tiny.noise.1", "tiny.noise.2",
                                                      "tiny.holes.1"}
    for r in res["per_shape"]:
        assert r["repeatability"] == 1.0 and r["repeatability_1to1"] == 1.0
        assert {"n_features", "n_with_gt", "n_null_features", "coverage", "kappa"} <= set(r)
    # the benchmark has strengths 1 and 2, so the columns are "1" and "<=2"
    assert res["table"]["rows"]["noise"] == {"1": 100.0, "<=2": 100.0}
    assert res["table"]["average"] == {"1": 100.0, "<=2": 100.0}
    printed = capsys.readouterr().out
    assert "Noise" in printed and "100.00" in printed


def test_one_based_bundle_scores_identically(bench: Path, tmp_path: Path) -> None:
    r = np.random.default_rng(3)
    b = BenchmarkDir(bench)
    pts = {s.id: r.choice(s.n_vertices, 40, replace=False) for s in b.manifest.shapes}
    s0 = write_bundle(tmp_path / "a.zip", "point-detection", "rand", points=pts)
    s1 = write_bundle(tmp_path / "b.zip", "point-detection", "rand", index_base=1,
                      points={k: v + 1 for k, v in pts.items()})
    assert run("evaluate", "--benchmark", bench, s0, "--out", tmp_path / "a.json") == 0
    assert run("evaluate", "--benchmark", bench, s1, "--out", tmp_path / "b.json") == 0
    a = json.loads((tmp_path / "a.json").read_text())
    c = json.loads((tmp_path / "b.json").read_text())
    a.pop("index_base")
    c.pop("index_base")
    assert a == c
    # determinism: a rerun gives an identical file
    assert run("evaluate", "--benchmark", bench, s0, "--out", tmp_path / "a2.json") == 0
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "a2.json").read_bytes()


def test_invalid_submission_exits_2_with_located_report(bench: Path, tmp_path: Path,
                                                        capsys) -> None:
    sub = write_bundle(tmp_path / "s.zip", "point-detection", "bad",
                       points={"tiny.null.0": [1, 2], "tiny.noise.1": [99999]})
    assert run("evaluate", "--benchmark", bench, sub, "--out", tmp_path / "r.json") == 2
    err = capsys.readouterr().err
    assert "tiny.noise.1.pts:1:1: [INDEX_OUT_OF_RANGE]" in err
    assert "[MISSING_SHAPE]" in err and "tiny.holes.1" in err
    assert not (tmp_path / "r.json").exists()
    assert run("validate", "--benchmark", bench, sub) == 2


def test_validate_needs_only_the_public_part(bench: Path, tmp_path: Path) -> None:
    import shutil

    shutil.rmtree(bench / "groundtruth")
    b = BenchmarkDir(bench)
    sub = write_bundle(tmp_path / "s.zip", "point-detection", "ok",
                       points={s.id: [0, 1] for s in b.manifest.shapes})
    assert run("validate", "--benchmark", bench, sub) == 0
    # scoring without ground truth is an organiser error, not a crash
    assert run("evaluate", "--benchmark", bench, sub) == 1


def test_region_detection_end_to_end(bench: Path, tmp_path: Path) -> None:
    b = BenchmarkDir(bench)
    null_regions = [np.arange(0, 30), np.arange(200, 260)]
    regs = {"tiny.null.0": null_regions}
    for s in b.manifest.shapes:
        if not s.is_null:
            x_to_y = b.load_ground_truth(s.id).x_to_y
            regs[s.id] = [x_to_y[r][x_to_y[r] >= 0] for r in null_regions]
    sub = write_bundle(tmp_path / "s.zip", "region-detection", "oracle", regions=regs)
    out = tmp_path / "r.json"
    assert run("evaluate", "--benchmark", bench, sub, "--out", out) == 0
    res = json.loads(out.read_text())
    by = {r["shape"]: r for r in res["per_shape"]}
    assert by["tiny.noise.1"]["repeatability"] == 1.0
    assert by["tiny.noise.1"]["best_overlap"] == [1.0, 1.0]
    # the hole removes x < 4, i.e. all of the first region: it has no ground truth and is
    # not counted; the second region (x in 9..12) survives whole
    assert by["tiny.holes.1"]["n_with_gt"] == 1
    assert by["tiny.holes.1"]["repeatability"] == 1.0
    assert res["table"]["rows"]["holes"]["1"] == 100.0


def test_benchmark_with_another_protocol_is_refused(bench: Path, tmp_path: Path) -> None:
    m = json.loads((bench / "benchmark.json").read_text())
    m["protocol"] = PROTOCOL.replace("geo=mmp", "geo=heat")
    (bench / "benchmark.json").write_text(json.dumps(m))
    b = BenchmarkDir(bench)
    sub = write_bundle(tmp_path / "s.zip", "point-detection", "x",
                       points={s.id: [0] for s in b.manifest.shapes})
    assert run("evaluate", "--benchmark", bench, sub) == 1


def test_featbench1_benchmark_is_scored_under_the_current_protocol_with_a_warning(
        bench: Path, tmp_path: Path) -> None:
    """A benchmark built for featbench-1 (no rigid motion) is rescored, and says so."""
    m = json.loads((bench / "benchmark.json").read_text())
    m["protocol"] = PROTOCOL_V1
    (bench / "benchmark.json").write_text(json.dumps(m))
    b = BenchmarkDir(bench)
    sub = write_bundle(tmp_path / "s.zip", "point-detection", "x",
                       points={s.id: [0, 1] for s in b.manifest.shapes})
    out = tmp_path / "r.json"
    assert run("evaluate", "--benchmark", bench, sub, "--out", out, "--table", "none") == 0
    res = json.loads(out.read_text())
    assert res["protocol"] == PROTOCOL and PROTOCOL.startswith("featbench-2:")
    [w] = [w for w in res["warnings"] if w["code"] == "BENCHMARK_PROTOCOL"]
    assert "featbench-1" in w["message"] and w["severity"] == "warning"


def test_broken_null_mesh_is_an_organiser_error(bench: Path, tmp_path: Path, capsys) -> None:
    b = BenchmarkDir(bench)
    sub = write_bundle(tmp_path / "s.zip", "point-detection", "x",
                       points={s.id: [0] for s in b.manifest.shapes})
    (bench / "shapes" / "tiny.null.0.off").write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n")
    assert run("evaluate", "--benchmark", bench, sub) == 1
    assert "tiny.null.0.off" in capsys.readouterr().err


def test_result_has_bootstrap_intervals_around_the_cells(bench: Path, tmp_path: Path) -> None:
    r = np.random.default_rng(5)
    b = BenchmarkDir(bench)
    pts = {s.id: r.choice(s.n_vertices, 60, replace=False) for s in b.manifest.shapes}
    sub = write_bundle(tmp_path / "s.zip", "point-detection", "rand", points=pts)
    out = tmp_path / "r.json"
    assert run("evaluate", "--benchmark", bench, sub, "--out", out, "--table", "none") == 0
    res = json.loads(out.read_text())
    ci = res["ci"]
    assert ci["n_boot"] == 2000 and "optimistic" in ci["label"]
    for cls, row in res["table"]["rows"].items():
        for col, v in row.items():
            lo, hi = ci["rows"][cls][col]
            assert lo <= v <= hi
    lo, hi = ci["average"]["<=2"]
    assert lo <= res["table"]["average"]["<=2"] <= hi
