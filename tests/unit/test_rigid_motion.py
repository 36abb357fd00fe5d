"""The random rigid motion of the transformed shapes (evaluation.transforms.motion, build step).

Unit properties of the draw (SO(3), Haar statistics, determinism), then a motion build
against the same build without motion: ground truth, null and previews identical, positions
equal up to the recorded motion, scaling/affine maps composed, and the QA of the moved shape.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from evaluation import datasets
from evaluation.io.benchmark import BenchmarkDir
from evaluation.io.meshes import write_off
from evaluation.protocol import PROTOCOL, PROTOCOL_V1
from evaluation.transforms import motion
from evaluation.transforms.base import NullContext
from evaluation.transforms.qa import QAError
from evaluation.transforms.scaling import scale
from tests.unit.test_datasets import star_shape

CLASSES = ("scaling", "affine", "holes", "noise")


@pytest.fixture(scope="module")
def ctx() -> NullContext:
    return NullContext(star_shape(), "star.null.0")


def draws(ctx: NullContext, n: int) -> np.ndarray:
    return np.stack([motion.random_motion(ctx, datasets.shape_rng(
        datasets.seed_entropy(0, "noise", 1 + i % 5, f"n{i}", motion.MOTION_STREAM)))
        for i in range(n)])


def test_every_draw_is_a_proper_rigid_map_within_the_translation_ball(ctx):
    ms = draws(ctx, 300)
    for m in ms:
        r = m[:3, :3]
        np.testing.assert_allclose(r.T @ r, np.eye(3), rtol=0, atol=1e-14)
        assert abs(np.linalg.det(r) - 1.0) < 1e-14
        np.testing.assert_array_equal(m[3], [0.0, 0.0, 0.0, 1.0])
        # the centroid goes to c + t with |t| <= bbox_diag: rotation about c, then t
        t = motion.apply_rigid(m, ctx.centroid[None])[0] - ctx.centroid
        assert np.linalg.norm(t) <= ctx.bbox_diag * (1 + 1e-12)
    shifts = [np.linalg.norm(motion.apply_rigid(m, ctx.centroid[None])[0] - ctx.centroid)
              for m in ms]
    # uniform in the ball: |t| / diag = U^(1/3), median 0.5^(1/3) = 0.794
    assert 0.7 < np.median(shifts) / ctx.bbox_diag < 0.88


def test_rotations_follow_the_haar_measure(ctx):
    """E[R] = 0 (each entry has variance 1/3), E[tr R] = 0 (variance 1) and P(angle < 90
    degrees) = (pi/2 - 1)/pi under the Haar measure; bounds are 4 standard errors."""
    n = 3000
    ms = draws(ctx, n)
    r = ms[:, :3, :3]
    se_entry = np.sqrt(1 / 3 / n)
    assert np.abs(r.mean(axis=0)).max() < 4 * se_entry
    tr = np.trace(r, axis1=1, axis2=2)
    assert abs(tr.mean()) < 4 * np.sqrt(1 / n)
    p = (np.pi / 2 - 1) / np.pi
    small = np.mean([motion.rotation_angle_deg(m) < 90 for m in ms])
    assert abs(small - p) < 4 * np.sqrt(p * (1 - p) / n)


def test_the_draw_is_deterministic_and_stream_specific(ctx):
    e = datasets.seed_entropy(7, "holes", 3, "star.null.0", motion.MOTION_STREAM)
    a = motion.random_motion(ctx, datasets.shape_rng(e))
    b = motion.random_motion(ctx, datasets.shape_rng(e))
    assert a.tobytes() == b.tobytes()
    other = motion.random_motion(ctx, datasets.shape_rng([*e[:-1], 0]))
    assert not np.allclose(a, other)


def test_apply_rigid_rows_do_not_depend_on_their_position():
    rng = np.random.default_rng(3)
    p = rng.normal(size=(1000, 3)) * 100
    m = draws(NullContext(star_shape(), "x"), 1)[0]
    perm = rng.permutation(len(p))
    assert motion.apply_rigid(m, p)[perm].tobytes() == motion.apply_rigid(m, p[perm]).tobytes()
    np.testing.assert_allclose(motion.undo(m, motion.apply_rigid(m, p)), p, atol=1e-12)


def test_check_motion_rejects_a_bad_map_or_moved_ground_truth(ctx):
    res = scale(ctx, 1.25)
    m = draws(ctx, 1)[0]
    moved = motion.move(res, m, [0, 8, 3, 0, 2])
    motion.check_motion(ctx, res, moved, m, "star.scaling.3")  # passes
    skew = m.copy()
    skew[0, 1] += 1e-6
    with pytest.raises(QAError, match=r"star\.scaling\.3: QA check 'motion'.*rigid"):
        motion.check_motion(ctx, res, motion.move(res, skew, [0]), skew, "star.scaling.3")
    with pytest.raises(QAError, match="QA check 'motion'.*recorded motion"):
        motion.check_motion(ctx, res, moved, np.eye(4), "star.scaling.3")
    bad = motion.move(res, m, [0])
    bad.y_to_x = bad.y_to_x[::-1].copy()
    with pytest.raises(QAError, match="ground truth"):
        motion.check_motion(ctx, res, bad, m, "star.scaling.3")
    stale = motion.move(res, m, [0])
    stale.extras["transform"] = res.extras["transform"]  # the canonical map, not composed
    with pytest.raises(QAError, match="QA check 'exactness'.*composed"):
        motion.check_motion(ctx, res, stale, m, "star.scaling.3")


@pytest.fixture(scope="module")
def pair(tmp_path_factory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp("motion")
    s = star_shape()
    write_off(tmp / "star0.off", s.vertices, s.faces)
    moved = tmp / "moved"
    still = tmp / "still"
    datasets.build(moved, null=tmp / "star0.off", classes=CLASSES, seed=4)
    datasets.build(still, null=tmp / "star0.off", classes=CLASSES, seed=4, motion=False)
    return moved, still


def digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_motion_changes_only_the_placement(pair):
    moved, still = pair
    a, b = BenchmarkDir(moved), BenchmarkDir(still)
    ma, mb = (json.loads((d / "benchmark.json").read_text()) for d in pair)
    assert ma["protocol"] == PROTOCOL and mb["protocol"] == PROTOCOL_V1
    assert ma["placement"] == "random-rigid" and mb["placement"] == "null-frame"
    assert ma["generator_version"] == datasets.GENERATOR_VERSION == "featbench-transforms-2"
    null = "star.null.0"
    assert digest(moved / "shapes" / f"{null}.off") == digest(still / "shapes" / f"{null}.off")
    L = float(np.sqrt(a.load_shape(null).area))
    x = a.load_shape(null)
    for entry in a.manifest.shapes:
        if entry.is_null:
            continue
        sid = entry.id
        ga, gb = a.load_ground_truth(sid), b.load_ground_truth(sid)
        np.testing.assert_array_equal(ga.y_to_x, gb.y_to_x)  # ground truth unchanged
        np.testing.assert_array_equal(ga.x_to_y, gb.x_to_y)
        # previews are drawn from the canonical shape: byte-identical
        assert digest(moved / "previews" / f"{sid}.png") == digest(
            still / "previews" / f"{sid}.png")
        ya, yb = a.load_shape(sid), b.load_shape(sid)
        np.testing.assert_array_equal(ya.faces, yb.faces)
        params = entry.extra["params"]
        assert "motion" not in b.manifest.shape(sid).extra["params"]
        m = motion.recorded_motion(params)
        assert params["motion"]["entropy"][-1] == motion.MOTION_STREAM
        np.testing.assert_allclose(motion.undo(m, ya.vertices), yb.vertices, rtol=0,
                                   atol=1e-12 * L)
        # really moved: the shape is not in the null's frame any more
        assert np.abs(ya.vertices - yb.vertices).max() > 0.05 * L
        # the other recorded parameters are the canonical ones
        assert {k: v for k, v in params.items() if k != "motion"} == \
            b.manifest.shape(sid).extra["params"]
        if entry.cls in ("scaling", "affine"):
            ta, tb = ga.extras["transform"], gb.extras["transform"]
            np.testing.assert_allclose(ta, m @ tb, rtol=0, atol=1e-13)
            expect = motion.apply_rigid(ta, x.vertices[ga.y_to_x])
            assert np.abs(expect - ya.vertices).max() <= 1e-12 * L


def test_moved_shapes_are_scored_like_the_unmoved(pair, tmp_path):
    """The scorer works on the null: an oracle detector (null vertices mapped through the
    ground truth) gets the same per-shape records on both builds."""
    from evaluation.evaluate import evaluate
    from evaluation.io.formats import read_bundle, write_bundle

    rng = np.random.default_rng(0)
    pts = rng.choice(BenchmarkDir(pair[0]).manifest.shape("star.null.0").n_vertices, 150,
                     replace=False)
    records = []
    for i, root in enumerate(pair):
        bench = BenchmarkDir(root)
        feats = {}
        for e in bench.manifest.shapes:
            y = pts if e.is_null else bench.load_ground_truth(e.id).x_to_y[pts]
            feats[e.id] = np.unique(y[y >= 0])
        sub = write_bundle(tmp_path / f"oracle{i}.zip", "point-detection", "oracle",
                           points=feats)
        result = evaluate(bench, read_bundle(sub, bench.manifest))
        records.append({r["shape"]: r for r in result["per_shape"]})
    ra, rb = records
    assert set(ra) == set(rb) and len(ra) == 5 * len(CLASSES)
    for sid in ra:
        assert ra[sid]["repeatability"] == rb[sid]["repeatability"] == 1.0
        assert ra[sid]["kappa"] == rb[sid]["kappa"]


def test_same_seed_byte_identical_with_motion(pair, tmp_path):
    moved, _ = pair
    again = tmp_path / "again"
    s = star_shape()
    write_off(tmp_path / "star0.off", s.vertices, s.faces)
    datasets.build(again, null=tmp_path / "star0.off", classes=CLASSES, seed=4)
    tree = {str(p.relative_to(again)): digest(p) for p in sorted(again.rglob("*"))
            if p.is_file()}
    ref = {str(p.relative_to(moved)): digest(p) for p in sorted(moved.rglob("*"))
           if p.is_file()}
    assert tree == ref
