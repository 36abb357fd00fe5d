"""The sanity baselines sit at chance on the built-in benchmark with the random rigid motion,
and are far from it on the same shapes left in the null's frame (so these tests can fail).

Coverage (measured cost, see docs/baselines.md): the built-in human (``datasets.build``, no
poses argument) restricted to :data:`CLASSES` at :data:`STRENGTHS`, 9 transformed shapes, not
the 55 of the full build (the full build and runs take several minutes on the 2-core
machine; ``bench/bench_sanity_baselines.py`` measures every class).  The featbench-1-style
twin is the same directory with every transformed shape moved back by its recorded motion
(positions within 1e-12 L of a ``motion=False`` build, same ground truth), which saves a
second build.  ``xyz-descriptor`` is scored here at ``random-400`` points instead of its
registered ``meshdog-mean`` points (the descriptor's chance level does not depend on the
points; Mesh-DoG would triple the cost), ``region-xyz-descriptor`` by the bench only (its
Shape-MSER regions need 200 eigenpairs per shape).

Chance levels: kappa 0 for the detectors (bound: 5 points, the acceptance criterion, and
4 standard errors for ``random-400``); for descriptors, the grouped ROC AUC of a descriptor
that reads the frame, averaged over uniformly random rotations, is *not* exactly 0.5: small
rotations keep coordinates close (AUC ~0.9 below 60 degrees, ~0.45 above 120).  Its Haar
average is estimated here on the null itself and the measured mean must match it within 4
standard errors; that average lies within 0.05 of 0.5 (measured 0.552 +- 0.013).
"""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from evaluation import datasets
from evaluation.evaluate import evaluate
from evaluation.io.benchmark import BenchmarkDir
from evaluation.io.formats import read_bundle
from evaluation.io.meshes import write_off
from evaluation.methods import registry
from evaluation.methods.registry import Entry
from evaluation.methods.runner import run_baseline
from evaluation.protocol import PROTOCOL_V1
from evaluation.transforms.motion import recorded_motion, undo

pytestmark = pytest.mark.slow

#: One exact identity class, one noisy identity class, one subset class.
CLASSES = ("isometry", "noise", "holes")
STRENGTHS = (1, 3, 5)


@pytest.fixture(scope="module")
def benches(tmp_path_factory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("chance")
    moved = tmp / "moved"
    datasets.build(moved, classes=CLASSES, strengths=STRENGTHS, previews=False)
    still = tmp / "still"
    shutil.copytree(moved, still)
    bench = BenchmarkDir(moved)
    for e in bench.manifest.shapes:
        if not e.is_null:
            y = bench.load_shape(e.id)
            m = recorded_motion(e.extra["params"])
            write_off(still / "shapes" / f"{e.id}.off", undo(m, y.vertices), y.faces)
    raw = json.loads((still / "benchmark.json").read_text())
    raw["protocol"], raw["placement"] = PROTOCOL_V1, "null-frame"
    (still / "benchmark.json").write_text(json.dumps(raw, indent=1) + "\n")
    return {"moved": moved, "still": still}


@pytest.fixture(scope="module")
def eig(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("eig")


def scored(name: str, root: Path, tmp: Path, eig: Path, entry: Entry | None = None
           ) -> list[dict]:
    sub = run_baseline(entry or registry.get(name), root, tmp / f"{root.name}.{name}.zip",
                       cache_dir=eig).out
    bench = BenchmarkDir(root)
    return evaluate(bench, read_bundle(sub, bench.manifest))["per_shape"]


def mean(rows: list[dict], key: str) -> float:
    vals = [r[key] for r in rows if r.get(key) is not None and math.isfinite(r[key])]
    assert len(vals) == len(rows), f"{len(rows) - len(vals)} shapes without {key}"
    return float(np.mean(vals))


def test_anchor_points_at_chance_only_when_moved(benches, tmp_path, eig):
    moved = scored("anchor-points-250", benches["moved"], tmp_path, eig)
    still = scored("anchor-points-250", benches["still"], tmp_path, eig)
    assert len(moved) == len(STRENGTHS) * len(CLASSES)
    assert abs(mean(moved, "kappa")) <= 0.05
    assert mean(still, "kappa") >= 0.5  # the shared frame: far from chance


def test_random_points_kappa_within_four_standard_errors(benches, tmp_path, eig):
    """Per shape, under the chance model rep ~ Binomial(n_c, c) / n_c, so kappa = (rep - c) /
    (1 - c) has variance c / ((1 - c) n_c); the mean over S shapes has SE sqrt(sum) / S."""
    rows = scored("random-400", benches["moved"], tmp_path, eig)
    for cls in CLASSES:
        r = [x for x in rows if x["class"] == cls]
        var = sum(x["coverage"] / ((1 - x["coverage"]) * x["n_with_gt"]) for x in r)
        se = math.sqrt(var) / len(r)
        assert abs(mean(r, "kappa")) <= 4 * se, (cls, mean(r, "kappa"), se)


def haar_auc(root: Path, sub: Path, n_rot: int = 120) -> tuple[float, float]:
    """Mean and SE of the pooled ROC AUC of centred xyz against itself under random
    rotations: null features against their own rotated rows (negatives: the features more
    than rho away)."""
    import zipfile

    from scipy.spatial.transform import Rotation

    from evaluation.methods.xyz_descriptor import centred_coordinates

    bench = BenchmarkDir(root)
    null_id = bench.manifest.null_ids[0]
    x = bench.load_shape(null_id)
    with zipfile.ZipFile(sub) as z:
        idx = np.array(z.read(f"{null_id}.pts").split(), dtype=np.int64)
    d = centred_coordinates(x).astype(np.float64)[idx]
    far = np.linalg.norm(x.vertices[idx][:, None] - x.vertices[idx][None], axis=2) > \
        bench.manifest.rho
    rng = np.random.default_rng(2011)
    aucs = []
    for _ in range(n_rot):
        q = rng.standard_normal(4)
        rot = Rotation.from_quat(q / np.linalg.norm(q)).as_matrix()
        dist = np.linalg.norm((d @ rot.T)[:, None] - d[None], axis=2)
        pos = np.diag(dist)[:, None]
        aucs.append(float(((pos < dist) & far).sum() / far.sum()))
    return float(np.mean(aucs)), float(np.std(aucs, ddof=1) / math.sqrt(n_rot))


def test_xyz_descriptors_at_chance_only_when_moved(benches, tmp_path, eig):
    at_random = replace(registry.get("xyz-descriptor"),
                        detector=registry.get("random-400").detector)
    moved = scored("xyz-descriptor", benches["moved"], tmp_path, eig, at_random)
    still = scored("xyz-descriptor", benches["still"], tmp_path, eig, at_random)
    expect, expect_se = haar_auc(benches["moved"], tmp_path / "moved.xyz-descriptor.zip")
    assert abs(expect - 0.5) <= 0.05 + 3 * expect_se
    auc = np.array([r["roc_auc"] for r in moved], dtype=np.float64)
    se = auc.std(ddof=1) / math.sqrt(len(auc))
    assert abs(auc.mean() - expect) <= 4 * math.hypot(se, expect_se), (auc.mean(), expect, se)
    assert mean(still, "roc_auc") >= 0.9
    dense_moved = scored("dense-xyz-descriptor", benches["moved"], tmp_path, eig)
    dense_still = scored("dense-xyz-descriptor", benches["still"], tmp_path, eig)
    # mean normalised distance at corresponding vertices: chance is ~1, a match is ~0
    assert mean(dense_moved, "mean_distance") >= 0.7
    assert mean(dense_still, "mean_distance") <= 0.3
