"""``random-N``: N distinct valid vertices drawn uniformly (spec baselines.md §2.1).

The chance-level sanity baseline.  It is the only baseline whose output depends on the rng.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evaluation.methods.base import MethodConfig, PointFeatures
from evaluation.methods.cache import mesh_data
from evaluation.types import Shape


@dataclass(frozen=True)
class RandomPoints:
    """Uniform random valid vertices; ``config['n']`` points (fewer on small meshes)."""

    config: MethodConfig

    def detect(self, shape: Shape, rng: np.random.Generator) -> PointFeatures:
        rng = np.random.default_rng(rng)
        valid = mesh_data(shape).valid_idx
        n = min(int(self.config["n"]), len(valid))
        idx = rng.choice(valid, size=n, replace=False) if n else valid[:0]
        # score = draw order, so that the first N' of a bundle are a random N' subset
        return PointFeatures(idx, np.arange(n, 0, -1, dtype=np.float64))
