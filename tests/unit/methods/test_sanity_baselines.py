"""The sanity baselines (xyz descriptors, anchor points) and the shared random sampler.

What they compute, that they read only the coordinate frame (so they follow a rigid motion
instead of being invariant to it), their registry flags, ``featbench baseline --list``, and
that ``featbench demo``'s random submission is the ``random-N`` baseline's.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import trimesh

from evaluation.methods import cache, registry
from evaluation.methods.anchor_points import anchors
from evaluation.methods.base import PointFeatures, RegionFeatures
from evaluation.methods.random_points import random_points
from evaluation.types import Shape
from tests.unit.methods.conftest import bumpy_sphere, rigid

SANITY = ("anchor-points-250", "xyz-descriptor", "region-xyz-descriptor",
          "dense-xyz-descriptor")


def human_sized_sphere() -> Shape:
    """A bumpy sphere scaled and placed inside the registered anchor box (human-sized)."""
    s = bumpy_sphere(4)
    return Shape(s.vertices * np.array([60.0, 12.0, 85.0]) + np.array([0.0, -3.0, 90.0]),
                 s.faces)


def test_registry_flags_exactly_the_sanity_baselines():
    flagged = {n for n in registry.names() if registry.get(n).sanity}
    assert flagged == set(SANITY)
    assert {registry.get(n).track for n in SANITY} == {
        "point-detection", "point-description", "region-description", "dense-description"}
    assert registry.get("anchor-points-37").sanity and registry.is_sanity("anchor-points-37")
    assert not registry.is_sanity("random-400") and not registry.is_sanity("no-such-name")
    # descriptors run on the points/regions the registry pairs descriptors with
    assert registry.get("xyz-descriptor").detector == registry.get("spin-image").detector
    assert registry.get("region-xyz-descriptor").detector == \
        registry.get("region-si-hks").detector
    assert registry.get("dense-xyz-descriptor").detector is None


def test_cli_list_marks_the_sanity_baselines(capsys):
    from app.cli import main

    assert main(["baseline", "--list"]) == 0
    lines = {ln.split()[0]: ln for ln in capsys.readouterr().out.splitlines() if ln.strip()}
    for name in SANITY:
        assert "sanity" in lines[name].split()
    assert "sanity" not in lines["harris3d-ring1"].split()
    assert "sanity" not in lines["random-400"].split()


def test_xyz_rows_are_centred_coordinates_and_follow_a_rigid_motion():
    s = bumpy_sphere(3)
    _, desc = registry.get("dense-xyz-descriptor").build()
    rows = desc.describe_dense(s, np.random.default_rng(0)).astype(np.float64)
    assert rows.shape == (s.n_vertices, 3)
    mass = cache.mesh_data(s).mass
    c = (s.vertices * mass[:, None]).sum(0) / mass.sum()
    np.testing.assert_allclose(rows, s.vertices - c, atol=1e-6)
    np.testing.assert_allclose((rows * mass[:, None]).sum(0), 0.0, atol=1e-5)
    # not invariant: under a rigid motion the rows rotate with the shape
    moved = rigid(s)
    rot = trimesh.transformations.rotation_matrix(0.7, [0.3, -0.5, 0.8])[:3, :3]
    rows_m = desc.describe_dense(moved, np.random.default_rng(0)).astype(np.float64)
    np.testing.assert_allclose(rows_m, rows @ rot.T, atol=1e-5)
    assert np.abs(rows_m - rows).max() > 0.1


def test_xyz_points_and_regions():
    s = bumpy_sphere(3)
    _, desc = registry.get("xyz-descriptor").build()
    dense = desc.describe_dense(s, np.random.default_rng(0))
    pts = PointFeatures(np.array([5, 9, 100]), np.array([3.0, 2.0, 1.0]))
    np.testing.assert_array_equal(desc.describe(s, pts, np.random.default_rng(0)),
                                  dense[[5, 9, 100]])
    reg = RegionFeatures([np.array([1, 2, 3, 4]), np.arange(50, 80)], np.array([2.0, 1.0]))
    rows = desc.describe(s, reg, np.random.default_rng(0)).astype(np.float64)
    mass = cache.mesh_data(s).mass
    for i, r in enumerate(reg.regions):
        expect = (dense[r].astype(np.float64) * mass[r, None]).sum(0) / mass[r].sum()
        np.testing.assert_allclose(rows[i], expect, atol=1e-6)


def test_anchors_are_fixed_points_of_space():
    box = registry.get("anchor-points-250").detector[1]["box"]
    a = anchors(250, box, 0)
    assert a.shape == (250, 3)
    lo, hi = np.asarray(box[:3]), np.asarray(box[3:])
    assert (a >= lo).all() and (a <= hi).all()
    np.testing.assert_array_equal(a, anchors(250, box, 0))
    np.testing.assert_array_equal(a[:40], anchors(40, box, 0))  # N only truncates the cloud
    assert not np.allclose(a, anchors(250, box, 1))
    for bad in ((0, 0, 0, 1, 1), (0, 0, 0, 1, 0, 1), (0, 0, float("nan"), 1, 1, 1)):
        with pytest.raises(ValueError, match="box"):
            anchors(10, bad, 0)
    with pytest.raises(ValueError, match="count"):
        anchors(0, box, 0)


def test_anchor_points_depend_on_placement_not_on_the_shape():
    s = human_sized_sphere()
    det, _ = registry.get("anchor-points-250").build()
    f = det.detect(s, np.random.default_rng(0))
    assert 100 < len(f) <= 250 and len(np.unique(f.idx)) == len(f)
    # the nearest valid vertex of each anchor, repeats dropped, in the first anchor's order
    a = anchors(250, registry.get("anchor-points-250").detector[1]["box"], 0)
    d = np.linalg.norm(s.vertices[None] - a[:, None], axis=2)
    nearest = d.argmin(axis=1)
    _, first = np.unique(nearest, return_index=True)
    np.testing.assert_array_equal(f.idx, nearest[np.sort(first)])
    # the rng is unused, and a copy in the same frame gets the same points
    np.testing.assert_array_equal(det.detect(s, np.random.default_rng(9)).idx, f.idx)
    # moved, the same anchors pick other vertices: the "detector" follows the frame
    g = det.detect(rigid(s), np.random.default_rng(0))
    assert len(np.intersect1d(g.idx, f.idx)) < 0.2 * len(f)


def test_random_points_is_the_baseline_sampler():
    s = bumpy_sphere(4)
    det, _ = registry.get("random-123").build()
    for seed in (0, 3):
        got = det.detect(s, np.random.default_rng(seed))
        idx = random_points(s, 123, np.random.default_rng(seed))
        assert idx.dtype == np.int64 and len(np.unique(idx)) == 123
        np.testing.assert_array_equal(got.idx, idx)  # the detector keeps the draw order
    assert len(random_points(s, 10**6, np.random.default_rng(0))) == s.n_vertices
    assert len(random_points(s, 0, np.random.default_rng(0))) == 0
    with pytest.raises(ValueError, match="weighting"):
        random_points(s, 5, np.random.default_rng(0), weighting="uniform")


def test_demo_random_submission_is_the_random_baseline(tmp_path: Path):
    """``featbench demo`` writes the same points, same name, as ``featbench baseline``."""
    from app.cli import main
    from evaluation import datasets
    from evaluation.io.meshes import write_off
    from evaluation.methods.runner import run_baseline

    s = bumpy_sphere(3)
    write_off(tmp_path / "ball0.off", s.vertices, s.faces)
    home = tmp_path / "home"
    bench = home / "benchmarks" / "default"
    datasets.build(bench, null=tmp_path / "ball0.off", classes=("noise",), strengths=(1, 2),
                   previews=False)
    assert main(["demo", "--home", str(home), "--features", "60"]) == 0
    demo = home / "demo" / "random-60.zip"
    base = run_baseline(registry.get("random-60"), bench, tmp_path / "base.zip").out
    with zipfile.ZipFile(demo) as zd, zipfile.ZipFile(base) as zb:
        assert json.loads(zd.read("manifest.json"))["method"] == "random-60"
        assert json.loads(zb.read("manifest.json"))["method"] == "random-60"
        pts = sorted(n for n in zd.namelist() if n.endswith(".pts"))
        assert pts == sorted(n for n in zb.namelist() if n.endswith(".pts")) and len(pts) == 3
        for n in pts:
            a = np.array(zd.read(n).split(), dtype=np.int64)
            b = np.array(zb.read(n).split(), dtype=np.int64)
            assert len(a) == 60
            np.testing.assert_array_equal(a, b)


def test_board_rows_carry_the_sanity_flag():
    """The leaderboard data the portal and the API read marks sanity baselines (and only
    when the method is a baseline: a participant's method of the same name is not one)."""
    from types import SimpleNamespace

    from app.services.leaderboards import _row

    def row(name: str, is_baseline: bool) -> dict:
        m = SimpleNamespace(name=name, is_baseline=is_baseline, owner_id=None, submission_id=1,
                            headline=0.0, kappa=0.0, mean_n_features=250.0,
                            evaluator_version="x", protocol="p", benchmark_hash="h",
                            finished_at=None)
        return _row(m, None)

    assert row("anchor-points-250", True)["is_sanity"] is True
    assert row("xyz-descriptor", True)["is_sanity"] is True
    assert row("harris3d-ring1", True)["is_sanity"] is False
    assert row("anchor-points-250", False)["is_sanity"] is False
