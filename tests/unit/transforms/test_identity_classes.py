"""Identity-GT classes (scaling, affine, noise, shotnoise, isometry A): QA §7.2 items 1-5."""

from __future__ import annotations

import numpy as np
import pytest

from evaluation.transforms import affine, isometry, noise, qa, registry, scaling, shotnoise
from evaluation.transforms.base import NullContext
from evaluation.types import Shape

IDENTITY = ("scaling", "affine", "noise", "shotnoise")


@pytest.mark.parametrize("cls", IDENTITY)
@pytest.mark.parametrize("k", [1, 5])
def test_identity_ground_truth_and_qa(star_null: NullContext, cls: str, k: int):
    res = registry.get(cls)(star_null, k, np.random.default_rng(k))
    n = star_null.shape.n_vertices
    np.testing.assert_array_equal(res.y_to_x, np.arange(n))
    np.testing.assert_array_equal(res.x_to_y, np.arange(n))
    assert res.y_to_x.dtype == np.int64 and res.x_to_y.dtype == np.int64
    np.testing.assert_array_equal(res.shape.faces, star_null.shape.faces)
    out = qa.check(star_null, cls, k, res, f"star.{cls}.{k}")
    assert out["x_minus_one"] == 0 and out["y_minus_one"] == 0


def test_scaling_factors_and_exactness(star_null: NullContext):
    c = star_null.centroid
    for k, s in enumerate(scaling.FACTORS, start=1):
        res = scaling.transform(star_null, k, np.random.default_rng(0))
        expect = c + s * (star_null.shape.vertices - c)
        # same formula evaluated twice: bitwise equal; area scales by s^2
        np.testing.assert_array_equal(res.shape.vertices, expect)
        np.testing.assert_allclose(res.shape.area, s**2 * star_null.area, rtol=1e-12)
        t = res.extras["transform"]
        err = np.abs(star_null.shape.vertices @ t[:3, :3].T + t[:3, 3] - res.shape.vertices)
        assert err.max() <= 1e-12 * star_null.L


def test_affine_is_volume_preserving_with_bounded_anisotropy(star_null: NullContext):
    for k, t in enumerate(affine.T_VALUES, start=1):
        res = affine.transform(star_null, k, np.random.default_rng(k))
        a = np.asarray(res.params["A"])
        np.testing.assert_allclose(np.linalg.det(a), 1.0, rtol=1e-12)
        sv = res.params["singular_values"]
        assert sv[0] / sv[-1] <= (1 + t) / (1 - t) + 1e-9  # ||tM||_2 = t bounds the spread
        assert sv[0] / sv[-1] > 1.0


def test_noise_sigma_grows_with_sqrt_k(star_null: NullContext):
    sig = [noise.sigma_of(star_null, k) for k in range(1, 6)]
    np.testing.assert_allclose(sig, 0.0015 * star_null.L * np.sqrt(np.arange(1, 6)), rtol=1e-14)
    res = noise.transform(star_null, 3, np.random.default_rng(7))
    d = res.shape.vertices - star_null.shape.vertices
    # per-coordinate std of 30k N(0, sigma^2) draws: within 2 % (about 4 standard errors)
    np.testing.assert_allclose(d.std(), sig[2], rtol=0.02)


def test_shotnoise_spikes(star_null: NullContext):
    n = star_null.shape.n_vertices
    a = 0.02 * star_null.L
    counts = []
    for k, p in enumerate(shotnoise.FRACTIONS, start=1):
        res = shotnoise.transform(star_null, k, np.random.default_rng(k))
        moved = np.linalg.norm(res.shape.vertices - star_null.shape.vertices, axis=1)
        out = res.extras["outlier"]
        assert int(out.sum()) == round(p * n) == res.params["m"]
        np.testing.assert_array_equal(moved > 0, out)
        assert moved[out].min() >= 0.5 * a * (1 - 1e-12)
        assert moved[out].max() <= 1.5 * a * (1 + 1e-12)
        counts.append(int(out.sum()))
    assert counts == sorted(counts) and counts[0] < counts[-1]


def test_identity_limits(star_null: NullContext):
    x = star_null.shape.vertices
    rng = np.random.default_rng(3)
    np.testing.assert_array_equal(noise.add_noise(star_null, 0.0, rng).shape.vertices, x)
    np.testing.assert_array_equal(shotnoise.add_shot_noise(star_null, 0.0, rng).shape.vertices, x)
    tol = 1e-12 * star_null.L  # c + 1 * (x - c) rounds once per coordinate
    np.testing.assert_allclose(scaling.scale(star_null, 1.0).shape.vertices, x, rtol=0, atol=tol)
    np.testing.assert_allclose(affine.apply_affine(star_null, 0.0, rng).shape.vertices, x,
                               rtol=0, atol=tol)


@pytest.mark.parametrize("cls", ("affine", "noise", "shotnoise"))
def test_same_rng_same_output_new_rng_differs(star_null: NullContext, cls: str):
    fn = registry.get(cls)
    a = fn(star_null, 2, np.random.default_rng(11)).shape.vertices
    b = fn(star_null, 2, np.random.default_rng(11)).shape.vertices
    c = fn(star_null, 2, np.random.default_rng(12)).shape.vertices
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_isometry_recipe_a_uses_pose_with_null_faces(star: Shape):
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    poses = tuple(Shape(star.vertices @ rot.T + i, star.faces[::-1], f"p{i}") for i in range(5))
    null = NullContext(star, "star.null.0", poses)
    for k in range(1, 6):
        res = isometry.transform(null, k, np.random.default_rng(0))
        np.testing.assert_array_equal(res.shape.vertices, poses[k - 1].vertices)
        np.testing.assert_array_equal(res.shape.faces, star.faces)  # the null's faces
        assert res.params["recipe"] == "A"
        # a rigid motion: edge lengths change only by round-off
        assert res.qa["edge_change_p95"] < 1e-12
        assert abs(res.qa["area_change"]) < 1e-12
        qa.check(null, "isometry", k, res, f"star.isometry.{k}")


def test_isometry_rejects_pose_with_other_vertex_count(star: Shape):
    bad = Shape(star.vertices[:-1], star.faces[: 10])
    null = NullContext(star, "star.null.0", (bad,))
    with pytest.raises(ValueError, match="pose 1 has"):
        isometry.transform(null, 1, np.random.default_rng(0))
