"""View (transforms.md §3.11) and the §7.2 checklist items for it."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.optimize import brentq

from evaluation.builtin import human_null
from evaluation.datasets import seed_entropy, shape_rng
from evaluation.transforms import view
from evaluation.transforms.base import NullContext
from evaluation.types import Shape


@pytest.fixture(scope="module")
def human() -> NullContext:
    return NullContext(human_null(), "human.null.0")


@pytest.fixture(scope="module")
def human_views(human: NullContext):
    return {k: view.transform(human, k, shape_rng(seed_entropy(0, "view", k, human.null_id, 0)))
            for k in range(1, 6)}


def _check_subset(null: NullContext, r) -> None:
    x, y = null.shape, r.shape
    assert r.y_to_x.dtype == np.int64 and r.x_to_y.dtype == np.int64
    assert r.y_to_x.min() >= 0 and r.y_to_x.max() < x.n_vertices
    # exactness: kept vertices keep their null positions bitwise
    assert y.vertices.tobytes() == x.vertices[r.y_to_x].tobytes()
    np.testing.assert_array_equal(r.x_to_y[r.y_to_x], np.arange(y.n_vertices))
    assert int((r.x_to_y < 0).sum()) == x.n_vertices - y.n_vertices
    assert int(y.components.max()) == 0
    assert len(np.unique(y.faces)) == y.n_vertices
    # every Y face is a null face
    null_faces = {tuple(f) for f in np.sort(x.faces, axis=1)}
    mapped = np.sort(r.y_to_x[y.faces], axis=1)
    assert all(tuple(f) in null_faces for f in mapped[:: max(1, len(mapped) // 2000)])


@pytest.mark.slow
def test_builtin_kept_area_table(human: NullContext, human_views) -> None:
    kept = [human_views[k].qa["kept_area_fraction"] for k in range(1, 6)]
    for k, got in zip(range(1, 6), kept, strict=True):
        assert abs(got - view.KEPT_AREA_BUILTIN[k]) <= 0.10, (k, got)
        assert got == pytest.approx(human_views[k].shape.area / human.area, rel=1e-12)
    assert all(a >= b for a, b in zip(kept, kept[1:], strict=False)), kept


@pytest.mark.slow
def test_builtin_subset_invariants(human: NullContext, human_views) -> None:
    for k in range(1, 6):
        _check_subset(human, human_views[k])
        assert human_views[k].params["cameras"] == view.CAMERAS[k][0]


@pytest.mark.slow
def test_deterministic(human: NullContext, human_views) -> None:
    # one camera keeps this cheap; the other strengths share the code path
    r = view.transform(human, 5, shape_rng(seed_entropy(0, "view", 5, human.null_id, 0)))
    np.testing.assert_array_equal(r.y_to_x, human_views[5].y_to_x)
    np.testing.assert_array_equal(r.shape.faces, human_views[5].shape.faces)
    other = view.transform(human, 5, shape_rng(seed_entropy(1, "view", 5, human.null_id, 0)))
    assert other.params["phase_deg"] != human_views[5].params["phase_deg"]


def test_resolution_clamp(human: NullContext) -> None:
    # 2.4 bbox_diag / h = 2.4 * 239.7 / 0.739 = 779 -> clamped up to 1024
    assert view.resolution(human) == 1024


def test_single_camera_on_sphere_matches_geometry() -> None:
    r = 10.0
    ico = trimesh.creation.icosphere(subdivisions=5, radius=r)
    null = NullContext(Shape(np.asarray(ico.vertices), np.asarray(ico.faces)), "s.null.0")
    res = view.transform(null, 5, np.random.default_rng(3))
    # a camera at distance D sees the points whose normal is within 80 deg of the view ray:
    # with polar angle a from the camera direction, cos(angle) = (D cos a - r)/|p - o|
    dist = view.RADIUS_OVER_DIAG * null.bbox_diag

    def grazing(a: float) -> float:
        p = r * np.array([np.sin(a), 0.0, np.cos(a)])
        v = np.array([0.0, 0.0, dist]) - p
        return float(p @ v / (r * np.linalg.norm(v))) - np.cos(np.radians(view.GRAZING_DEG))

    a_max = brentq(grazing, 0.0, np.pi / 2)
    expected = (1.0 - np.cos(a_max)) / 2.0
    # the kept edge is ragged by about one triangle (edge 0.49 at radius 10): ±0.01 of A
    assert res.qa["kept_area_fraction"] == pytest.approx(expected, abs=0.01)
    _check_subset(null, res)


def test_invalid_strength(human: NullContext) -> None:
    with pytest.raises(ValueError, match="strength"):
        view.transform(human, 0, np.random.default_rng(0))
