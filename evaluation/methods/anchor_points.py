"""``anchor-points-N``: vertices nearest to anchors fixed in absolute 3D space (a sanity baseline).

The anchors are a seeded cloud that fills a box given in *absolute* mesh coordinates: the
box is cut into cubic cells of side ``cell`` and, for level l = 0, 1, 2, ..., every cell gets
one anchor, uniform in the cell, drawn from ``default_rng(SeedSequence([seed, l]))`` (one
(n_cells, 3) draw per level, cells in C order).  The cloud is a constant of the method: the
same points of space for every shape, whatever its extent, placement or scale (a cloud
scaled to each shape's bounding box would follow the shape and measure something else).

A shape's points are the nearest valid vertices of the anchors that lie on its surface,
i.e. within ``shell * e_avg`` of a vertex (``e_avg``: the shape's mean edge length), taken
level by level and, within a level, in cell order; repeats are dropped and the first N
distinct vertices are kept (score: that order).  Only the cells that meet the shape's
bounding box grown by the shell are looked at, which changes nothing but the cost.

Why "on the surface": the nearest vertex to a *far* anchor is the shape's extreme point in
that direction, a property of the shape rather than of the frame.  With anchors only in the
null's bounding box (the first version: N anchors, nearest vertex each) a moved shape sees
the anchors from one side, gets its extremities (hands, feet, head), and on the built-in
benchmark scored kappa 40.7 under the random rigid motion against 87.4 without it
(docs/baselines.md): an extreme-point detector, not a frame leak.  Restricted to a thin shell
around the surface, the anchors' nearest vertices are spread over the surface by area, so
the points depend on the frame only.

Registered: N = 250, the box ``[-450, 450] x [-450, 450] x [-350, 550]`` (a cube of side 900
about the built-in human null's centroid, (1.3, -0.4, 101.8); it holds every placement of
that benchmark's shapes: the translation ball of radius bbox_diag = 240, the shapes' own
extent, scaling by 2 included), ``cell = 10``, ``shell = 1`` and at most 400 levels.  A shape
whose shell cannot collect N / 4 hits in 400 levels (expected hits per level:
2 shell e_avg A / cell^3, A its area; a shape much smaller than a cell) falls back to the
nearest vertices of the level-0 anchors of the first N cells meeting its grown bounding box
(counted as ``anchor_fallback``).  On a benchmark in other units, override ``box`` and
``cell`` (``Entry.with_params``).

Where the transformed shapes share the null's frame, the same anchors pick the same surface
points on every shape and this "detector" scores a repeatability as high as real detectors
without looking at the geometry; under the random rigid motion of featbench-2 it must sit at
chance (kappa ~ 0).  The per-shape rng is unused.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from evaluation.methods.base import MethodConfig, PointFeatures
from evaluation.methods.cache import bump, mesh_data
from evaluation.types import Shape


@dataclass(frozen=True)
class AnchorGrid:
    """The cells of the anchor box.

    Attributes
    ----------
    lo : (3,) float64
        Min corner of the box (mesh units).
    cell : float
        Side of a cubic cell (mesh units).
    shape : (3,) int64
        Cells per axis (the box is rounded up to whole cells).
    """

    lo: npt.NDArray[np.float64]
    cell: float
    shape: npt.NDArray[np.int64]

    @classmethod
    def make(cls, box: tuple[float, ...], cell: float) -> AnchorGrid:
        """Raises ``ValueError`` unless ``box`` is 6 finite numbers with x0 < x1 ... and
        ``cell > 0`` gives at most 2^24 cells."""
        b = np.asarray(box, dtype=np.float64)
        if b.shape != (6,) or not (np.isfinite(b).all() and (b[:3] < b[3:]).all()):
            raise ValueError(f"box must be (x0, y0, z0, x1, y1, z1) with x0 < x1, y0 < y1, "
                             f"z0 < z1, got {box}")
        c = float(cell)
        if not (np.isfinite(c) and c > 0):
            raise ValueError(f"cell must be positive, got {cell}")
        shape = np.ceil((b[3:] - b[:3]) / c).astype(np.int64)
        if int(np.prod(shape)) > 1 << 24:
            raise ValueError(f"{int(np.prod(shape))} anchor cells (more than 2^24): raise cell")
        return cls(b[:3], c, shape)

    @property
    def n_cells(self) -> int:
        return int(np.prod(self.shape))

    def cells_meeting(self, lo: npt.ArrayLike, hi: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """Flat (C-order) indices, increasing, of the cells that meet the box [lo, hi]."""
        a = np.floor((np.asarray(lo, dtype=np.float64) - self.lo) / self.cell).astype(np.int64)
        b = np.floor((np.asarray(hi, dtype=np.float64) - self.lo) / self.cell).astype(np.int64)
        a, b = np.maximum(a, 0), np.minimum(b, self.shape - 1)
        if (a > b).any():
            return np.zeros(0, dtype=np.int64)
        ijk = np.meshgrid(*[np.arange(a[d], b[d] + 1) for d in range(3)], indexing="ij")
        return np.ravel_multi_index([g.ravel() for g in ijk], self.shape).astype(np.int64)

    def anchors(self, level: int, seed: int, cells: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """(len(cells), 3) float64: the level-``level`` anchor of each cell."""
        cells = np.asarray(cells, dtype=np.int64)
        u = np.random.default_rng(np.random.SeedSequence([int(seed), int(level)])).random(
            (self.n_cells, 3))[cells]
        corner = np.stack(np.unravel_index(cells, self.shape), axis=1) * self.cell + self.lo
        return corner + self.cell * u


@dataclass(frozen=True)
class AnchorPoints:
    """Nearest valid vertices to the fixed anchors on the surface; ``config``: ``n``,
    ``box``, ``cell``, ``shell`` (x e_avg), ``seed``, ``max_levels``."""

    config: MethodConfig

    def detect(self, shape: Shape, rng: np.random.Generator) -> PointFeatures:
        md = mesh_data(shape)
        valid = md.valid_idx
        n = int(self.config["n"])
        if not len(valid) or n < 1:
            return PointFeatures(valid[:0], np.zeros(0))
        grid = AnchorGrid.make(self.config["box"], float(self.config["cell"]))
        seed, max_levels = int(self.config["seed"]), int(self.config["max_levels"])
        v = shape.vertices[valid]
        delta = float(self.config["shell"]) * md.e_avg
        cells = grid.cells_meeting(v.min(0) - delta, v.max(0) + delta)
        tree = cKDTree(v)
        per_level = 2.0 * delta * md.A_tot / grid.cell**3
        if not len(cells) or per_level * max_levels < n / 4:
            bump("anchor_fallback")
            first = cells[:n] if len(cells) else np.arange(min(n, grid.n_cells))
            _, j = tree.query(grid.anchors(0, seed, first))
            return _ordered(valid, np.asarray(j, dtype=np.int64), n)
        hits: list[npt.NDArray[np.int64]] = []
        n_distinct = 0
        for level in range(max_levels):
            d, j = tree.query(grid.anchors(level, seed, cells), distance_upper_bound=delta)
            hits.append(np.asarray(j, dtype=np.int64)[np.isfinite(d)])
            n_distinct = len(np.unique(np.concatenate(hits)))
            if n_distinct >= n:
                break
        if n_distinct < n:
            bump("anchor_short")
        return _ordered(valid, np.concatenate(hits), n)


def _ordered(valid: npt.NDArray[np.int64], j: npt.NDArray[np.int64], n: int) -> PointFeatures:
    """The first ``n`` distinct entries of ``j`` (indices into ``valid``), scored by order."""
    uniq, first = np.unique(j, return_index=True)
    order = np.argsort(first, kind="stable")[:n]
    return PointFeatures(valid[uniq[order]], (n - np.arange(len(order))).astype(np.float64))
