"""Runner and CLI: valid bundles, byte-identical reruns (jobs 1 and 2), seeds, exit codes."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from evaluation.io.benchmark import BenchmarkDir
from evaluation.io.formats import read_bundle
from evaluation.methods import registry
from evaluation.methods.runner import run_baseline, shape_rng
from tests.conftest import identity_spec, subset_spec
from tests.unit.methods.conftest import K_TEST, bumpy_sphere


@pytest.fixture
def bench(make_benchmark) -> Path:  # type: ignore[no-untyped-def]
    null = bumpy_sphere(3)  # 642 vertices
    keep = np.flatnonzero(null.vertices[:, 2] > -0.6)
    perm = np.random.default_rng(5).permutation(null.n_vertices)
    return make_benchmark(null, [identity_spec("tiny.null.0", "isometry", 1, null, perm),
                                 subset_spec("tiny.null.0", "holes", 1, null, keep)])


def members(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as z:
        return {n: z.read(n) for n in z.namelist()}


@pytest.mark.parametrize("name", ["random-50", "fps-50", "harris3d-ring2", "meshdog-mean",
                                  "shape-mser-vw-hks", "hks", "si-hks", "spin-image",
                                  "mesh-hog", "region-si-hks"])
def test_bundle_is_valid_and_complete(name: str, bench: Path, tmp_path: Path) -> None:
    entry = registry.get(name).with_params(k=K_TEST)
    out = run_baseline(entry, bench, tmp_path / "sub.zip", cache_dir=tmp_path / "cache").out
    manifest = BenchmarkDir(bench).manifest
    bundle = read_bundle(out, manifest)
    assert bundle.errors == []
    assert bundle.track == entry.track and bundle.method == name
    assert bundle.meta["baseline"]["seed"] == 0
    files = members(out)
    for s in manifest.shapes:
        if entry.track in ("point-detection", "point-description"):
            assert len(bundle.points[s.id]) >= 1
        if entry.track.endswith("description"):
            desc = np.load(io.BytesIO(files[f"{s.id}.desc.npy"]))
            assert desc.dtype == np.float32 and np.isfinite(desc).all()
            n_rows = {"dense-description": s.n_vertices,
                      "point-description": len(bundle.points.get(s.id, [])),
                      "region-description": len(bundle.regions.get(s.id, []))}[entry.track]
            assert desc.shape[0] == n_rows


def test_reruns_are_byte_identical_and_jobs_do_not_matter(bench: Path, tmp_path: Path) -> None:
    for name in ("fps-50", "random-50", "hks"):
        e = registry.get(name).with_params(k=K_TEST)
        a = run_baseline(e, bench, tmp_path / "a.zip").out.read_bytes()
        b = run_baseline(e, bench, tmp_path / "b.zip", jobs=2).out.read_bytes()
        assert a == b, name


def test_a_warm_cache_gives_the_same_bytes(bench: Path, tmp_path: Path) -> None:
    from evaluation.methods import cache

    e = registry.get("si-hks").with_params(k=K_TEST)
    cache._EIG_MEMO.clear()
    cold = run_baseline(e, bench, tmp_path / "cold.zip", cache_dir=tmp_path / "c").out
    cache._EIG_MEMO.clear()  # the second run reads the disk entries
    hits = cache.CACHE_HITS["eig"]
    warm = run_baseline(e, bench, tmp_path / "warm.zip", cache_dir=tmp_path / "c").out
    assert cache.CACHE_HITS["eig"] > hits
    assert cold.read_bytes() == warm.read_bytes()


def test_a_new_seed_changes_only_random(bench: Path, tmp_path: Path) -> None:
    for name, changes in (("random-50", True), ("fps-50", False), ("meshdog-mean", False)):
        e = registry.get(name)
        a = members(run_baseline(e, bench, tmp_path / "a.zip", seed=0).out)
        b = members(run_baseline(e, bench, tmp_path / "b.zip", seed=1).out)
        pts = [n for n in a if n.endswith(".pts")]
        assert any(a[n] != b[n] for n in pts) is changes, name


def test_shape_rng_depends_on_seed_name_and_shape() -> None:
    draw = [shape_rng(s, n, i).integers(1 << 62) for s, n, i in
            [(0, "a", "x.null.0"), (1, "a", "x.null.0"), (0, "b", "x.null.0"),
             (0, "a", "x.noise.1"), (0, "a", "x.null.0")]]
    assert len(set(draw[:4])) == 4 and draw[0] == draw[4]


def test_runner_never_reads_ground_truth(bench: Path, tmp_path: Path) -> None:
    import shutil

    shutil.rmtree(bench / "groundtruth")
    out = run_baseline(registry.get("fps-50"), bench, tmp_path / "s.zip").out
    assert read_bundle(out, BenchmarkDir(bench).manifest).errors == []


def test_cli_list_run_and_unknown(bench: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                  ) -> None:
    assert main(["baseline", "--list"]) == 0
    listed = capsys.readouterr().out
    for name in registry.names():
        assert name in listed
    assert main(["baseline", "no-such-method", "--benchmark", str(bench), "--out",
                 str(tmp_path / "x.zip")]) == 2
    out = tmp_path / "m.zip"
    assert main(["baseline", "meshdog-gauss", "--benchmark", str(bench), "--out", str(out),
                 "--seed", "3", "--cache", str(tmp_path / "c"), "--quiet"]) == 0
    man = json.loads(members(out)["manifest.json"])
    assert man["index_base"] == 0 and man["baseline"]["seed"] == 3
    assert man["baseline"]["configs"]["detector"]["config_hash"] == \
        registry.get("meshdog-gauss").detector[1].config_hash
    assert main(["validate", "--benchmark", str(bench), str(out)]) == 0


def test_baseline_version_follows_the_configs() -> None:
    from evaluation.methods.runner import baseline_version

    e = registry.get("spin-image")
    v = baseline_version(e)
    assert v == baseline_version(registry.get("spin-image"))
    assert v != baseline_version(e.with_params(n_bins=8))  # descriptor parameter
    assert v != baseline_version(e.with_params(n=300))  # detector (meshdog-mean) parameter
