"""Noise (transforms.md §3.7): Y = X + sigma_k xi, variance proportional to the strength."""

from __future__ import annotations

import math

import numpy as np

from evaluation.transforms.base import NullContext, TransformResult
from evaluation.transforms.common import identity_maps
from evaluation.types import Shape

#: sigma_1 / L; sigma_k = sigma_1 sqrt(k) (SHREC: variance proportional to k).
SIGMA1_OVER_L = 0.0015


def sigma_of(null: NullContext, strength: int) -> float:
    """sigma_k = 0.0015 L sqrt(k) in null units."""
    k = int(strength)
    if not 1 <= k <= 5:
        raise ValueError(f"strength must be in 1..5, got {strength}")
    return SIGMA1_OVER_L * null.L * math.sqrt(k)


def add_noise(null: NullContext, sigma: float, rng: np.random.Generator) -> TransformResult:
    """Add i.i.d. N(0, sigma^2 I_3) to every vertex (sigma = 0: the null, bitwise)."""
    if not (sigma >= 0 and np.isfinite(sigma)):
        raise ValueError(f"sigma must be finite and >= 0, got {sigma}")
    rng = np.random.default_rng(rng)
    x = null.shape.vertices
    xi = rng.standard_normal(x.shape)
    y = x + sigma * xi if sigma > 0 else x.copy()
    y_to_x, x_to_y = identity_maps(null.shape.n_vertices)
    return TransformResult(
        Shape(y, null.shape.faces.copy()), y_to_x, x_to_y,
        params={"sigma": float(sigma), "sigma_over_L": float(sigma / null.L)},
        qa={"rms_displacement": float(np.sqrt(((y - x) ** 2).sum(axis=1).mean()))},
    )


def transform(null: NullContext, strength: int, rng: np.random.Generator) -> TransformResult:
    """Noise at ``strength`` 1..5."""
    return add_noise(null, sigma_of(null, strength), rng)
