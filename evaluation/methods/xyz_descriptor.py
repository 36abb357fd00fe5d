"""``xyz-descriptor``: the centred vertex coordinates as a descriptor (a sanity baseline).

The row of vertex v is ``x_v - c`` (3 dimensions, mesh units), with c the area-weighted
centroid of the shape's valid vertices (lumped mass of :mod:`evaluation.methods.cache`).
Nothing else: no norm, no normalisation, no other invariant.  Region rows are the
area-weighted mean over the region, i.e. the region's centroid minus c.

It reads the coordinate frame and nothing of the geometry, so it must sit at chance
(grouped ROC AUC ~ 0.5) on a benchmark whose transformed shapes are placed by a random
rigid motion (protocol featbench-2), and it is far from chance where the shapes share the
null's frame: that is what it checks.  It is not rotation-invariant by construction; see
docs/baselines.md for the residual structure under a random rotation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evaluation.methods.base import DescriptorArray, Features, MethodConfig, finite_rows
from evaluation.methods.cache import STATS, mesh_data
from evaluation.methods.hks import describe_from_dense
from evaluation.types import Shape


def centred_coordinates(shape: Shape) -> DescriptorArray:
    """(n, 3) float32 ``x_v - c``; rows of invalid vertices are 0.

    c is the lumped-mass-weighted centroid of the valid vertices (the vertex mean when the
    valid part has no area).
    """
    md = mesh_data(shape)
    out = np.zeros((shape.n_vertices, 3))
    valid = md.valid_idx
    if not len(valid):
        return out.astype(np.float32)
    w = md.mass[valid]
    v = shape.vertices[valid]
    c = (v * w[:, None]).sum(0) / w.sum() if w.sum() > 0 else v.mean(0)
    out[valid] = v - c
    return finite_rows(out, STATS)


@dataclass(frozen=True)
class XYZDescriptor:
    """Centred xyz rows at points, region centroids, or every vertex (no parameters)."""

    config: MethodConfig

    def describe_dense(self, shape: Shape, rng: np.random.Generator) -> DescriptorArray:
        return centred_coordinates(shape)

    def describe(self, shape: Shape, features: Features, rng: np.random.Generator
                 ) -> DescriptorArray:
        return describe_from_dense(centred_coordinates(shape), shape, features)
