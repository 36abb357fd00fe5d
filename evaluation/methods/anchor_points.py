"""``anchor-points-N``: the vertices nearest to N fixed 3D anchors (a sanity baseline).

The anchors are N points drawn once, uniformly, from ``default_rng(SeedSequence([seed]))``
in an axis-aligned box given in *absolute* mesh coordinates (config ``box``: the min corner
then the max corner, ``(x0, y0, z0, x1, y1, z1)``).  They are the same N points of space for every shape, whatever its extent,
placement or scale: the box is a constant of the method, not a function of the shape (a
cloud scaled to each shape's own bounding box would follow the shape and measure something
else).  Each shape gets, for each anchor, its nearest valid vertex (Euclidean, a KD-tree);
repeats are dropped, so a shape gets at most N distinct points, ordered by the first anchor
that chose them.

The registered box (``registry.ANCHOR_BOX``), ``[-80, 80] x [-20, 15] x [0, 180]``, is the bounding box of the
built-in human null (``builtin:human-v1``, x -78..78, y -17..10.5, z 0.1..180) rounded
outward to 5 units; TOSCA michael0 spans about the same (x -92..90, y -29..14, z 0.4..184).
On a benchmark in other units, override it (``Entry.with_params(box=(x0, y0, z0, x1, y1, z1))``).

Where the transformed shapes share the null's frame, anchors fixed in space select the same
surface points on every shape, and this "detector" scores a repeatability as high as real
detectors without looking at the geometry.  Under the random rigid motion of featbench-2 it
must sit at chance (kappa ~ 0); that is what it checks.  The per-shape rng is unused.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from evaluation.methods.base import MethodConfig, PointFeatures
from evaluation.methods.cache import mesh_data
from evaluation.types import Shape


def anchors(n: int, box: tuple[float, ...], seed: int) -> npt.NDArray[np.float64]:
    """(n, 3) float64 anchors, uniform in ``box`` from ``default_rng(SeedSequence([seed]))``.

    Raises
    ------
    ValueError
        ``n < 1`` or a box that is not 6 finite numbers with x0 < x1, y0 < y1, z0 < z1.
    """
    b = np.asarray(box, dtype=np.float64)
    if int(n) < 1:
        raise ValueError(f"anchor count must be >= 1, got {n}")
    if b.shape != (6,) or not (np.isfinite(b).all() and (b[:3] < b[3:]).all()):
        raise ValueError(f"box must be (x0, y0, z0, x1, y1, z1) with x0 < x1, y0 < y1, "
                         f"z0 < z1, got {box}")
    lo, hi = b[:3], b[3:]
    rng = np.random.default_rng(np.random.SeedSequence([int(seed)]))
    return lo + rng.random((int(n), 3)) * (hi - lo)


@dataclass(frozen=True)
class AnchorPoints:
    """Nearest valid vertices to fixed anchors; ``config``: ``n``, ``box``, ``seed``."""

    config: MethodConfig

    def detect(self, shape: Shape, rng: np.random.Generator) -> PointFeatures:
        md = mesh_data(shape)
        valid = md.valid_idx
        if not len(valid):
            return PointFeatures(valid[:0], np.zeros(0))
        a = anchors(int(self.config["n"]), self.config["box"], int(self.config["seed"]))
        _, j = cKDTree(shape.vertices[valid]).query(a)
        chosen, first = np.unique(np.asarray(j, dtype=np.int64), return_index=True)
        # score: earlier anchors first, so that the first N' of a bundle are the first anchors'
        return PointFeatures(valid[chosen], (len(a) - first).astype(np.float64))
