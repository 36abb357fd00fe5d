"""Point detector repeatability (protocol.md section 2).

The null side -- the features F(X), their geodesic balls ``B_rho(x_j)`` and the truncated
multi-source field ``D_F`` -- is computed once per null and submission
(:func:`prepare_null_points`) and shared by every transformed shape of that null
(:func:`point_repeatability`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from evaluation.geometry.geodesics import GeodesicBalls, GeodesicSolver, MultiSourceField
from evaluation.metrics.chance import coverage_at, kappa
from evaluation.protocol import rho_grid
from evaluation.types import Correspondence, IndexArray, as_index_array

NAME = "repeatability"
HIGHER_IS_BETTER = True
UNIT = "fraction"

#: Flags of protocol.md section 2.
EMPTY = "EMPTY"  # F(Y) is empty: repeatability 0
NO_CORR = "NO_CORR"  # no feature of Y has ground truth: NaN, excluded from means
NULL_EMPTY = "NULL_EMPTY"  # F(X) is empty: repeatability 0


def dedupe(indices: object, name: str = "features") -> tuple[IndexArray, int]:
    """Drop repeated indices keeping the first occurrence (protocol.md section 1).

    Parameters
    ----------
    indices : (n,) int64

    Returns
    -------
    unique : (k,) int64
        The indices in order of first occurrence.
    n_duplicates : int
        ``n - k``.
    """
    arr = as_index_array(indices, name)
    _, first = np.unique(arr, return_index=True)
    keep = np.sort(first)
    return arr[keep], int(len(arr) - len(keep))


@dataclass(frozen=True)
class NullPoints:
    """Null-side geometry of one method's null features, shared by all its Y shapes.

    Attributes
    ----------
    features : (m,) int64
        F(X), deduplicated, in submission order (``j`` indexes it).
    rho : float
    balls : GeodesicBalls
        ``B_rho(x_j)`` for every feature.
    field : MultiSourceField
        ``D_F`` truncated at rho, Voronoi label ``lambda`` (ties: lowest ``j``).
    vertex_areas : (V,) float64
        Null vertex areas a(x).
    """

    features: IndexArray
    rho: float
    balls: GeodesicBalls
    field: MultiSourceField
    vertex_areas: npt.NDArray[np.float64]

    @property
    def n_features(self) -> int:
        return int(len(self.features))

    def coverage(self, t: float) -> float:
        """c(t): area fraction of the null within ``t <= rho`` of a feature."""
        return coverage_at(self.field.distance, self.vertex_areas, t)


def prepare_null_points(solver: GeodesicSolver, features: object, rho: float,
                        progress: Any = None, n_jobs: int = 1) -> NullPoints:
    """Compute the null side for a method's null features.

    Parameters
    ----------
    solver : GeodesicSolver
        Exact solver of the null shape.
    features : (m,) int64
        Distinct null feature vertices F(X) (deduplicate with :func:`dedupe` first).
    rho : float
        Ball radius (null units).
    progress : callable, optional
        ``progress(done, total)`` while the balls are computed.
    n_jobs : int
        Processes for the ball computation (identical results for any value).
    """
    feats = as_index_array(features, "null features", upper=solver.shape.n_vertices)
    balls = solver.balls(feats, rho, progress=progress, n_jobs=n_jobs)
    return NullPoints(feats, float(rho), balls, balls.field(), solver.shape.vertex_areas)


def greedy_one_to_one(y_ids: IndexArray, x_ids: IndexArray,
                      distance: npt.NDArray[np.float64]) -> int:
    """Size of the greedy matching over edges sorted by (distance, y, x).

    Parameters
    ----------
    y_ids, x_ids : (k,) int64
        Edge end points (any integer labels).
    distance : (k,) float64
        Edge lengths.
    """
    if not len(distance):
        return 0
    order = np.lexsort((x_ids, y_ids, distance))
    used_y: set[int] = set()
    used_x: set[int] = set()
    for e in order:
        y, x = int(y_ids[e]), int(x_ids[e])
        if y in used_y or x in used_x:
            continue
        used_y.add(y)
        used_x.add(x)
    return len(used_y)


def point_repeatability(null: NullPoints, y_features: object, corr: Correspondence,
                        n_duplicates: int = 0) -> dict[str, Any]:
    """Per-shape point repeatability record (protocol.md section 2).

    Parameters
    ----------
    null : NullPoints
        From :func:`prepare_null_points` for Y's null.
    y_features : (n,) int64
        F(Y), distinct vertex indices of Y (0-based).
    corr : Correspondence
        Ground truth of Y.
    n_duplicates : int
        Duplicates dropped from Y's file (reported).

    Returns
    -------
    dict
        ``repeatability`` (headline, rep(rho)), ``curve`` (rep at rho*i/20), ``auc``,
        ``coverage``, ``kappa``, ``repeatability_1to1`` and the counts ``n_features``,
        ``n_with_gt``, ``n_null_features``, ``n_repeatable``, ``n_matched_1to1``,
        ``n_duplicates``, plus ``flags``.
    """
    fy = as_index_array(y_features, "features of Y", upper=corr.n_y)
    grid = rho_grid(null.rho)
    cov = null.coverage(null.rho)
    rec: dict[str, Any] = {
        "n_features": int(len(fy)), "n_null_features": null.n_features,
        "n_duplicates": int(n_duplicates), "coverage": cov,
        "coverage_curve": [null.coverage(t) for t in grid], "flags": [],
    }
    targets = corr.y_to_x[fy]
    with_gt = targets >= 0
    fc, tc = fy[with_gt], targets[with_gt]
    n_c = int(len(fc))
    rec["n_with_gt"] = n_c
    nan = float("nan")
    if len(fy) == 0 or (n_c > 0 and null.n_features == 0):
        flag = EMPTY if len(fy) == 0 else NULL_EMPTY
        rec.update(repeatability=0.0, curve=[0.0] * len(grid), auc=0.0, n_repeatable=0,
                   kappa=kappa(0.0, cov), repeatability_1to1=0.0, n_matched_1to1=0)
        rec["flags"].append(flag)
        return rec
    if n_c == 0:
        rec.update(repeatability=nan, curve=[nan] * len(grid), auc=nan, n_repeatable=0,
                   kappa=nan, repeatability_1to1=nan, n_matched_1to1=0)
        rec["flags"].append(NO_CORR)
        return rec
    delta = null.field.distance[tc]  # +inf beyond rho
    rho = null.rho
    n_rep = int(np.count_nonzero(delta <= rho))
    rep = n_rep / n_c
    rec["repeatability"] = rep
    rec["n_repeatable"] = n_rep
    rec["curve"] = [float(np.count_nonzero(delta <= t)) / n_c for t in grid]
    rec["auc"] = float(np.sum(1.0 - np.minimum(delta, rho) / rho) / n_c)
    rec["kappa"] = kappa(rep, cov)
    # strict 1:1: greedy matching over edges d(c(y), x_j) <= rho, sorted by (d, y, x)
    q, j, d = null.balls.at_vertices(tc)
    n_match = greedy_one_to_one(fc[q], null.features[j], d)
    in_c = int(np.count_nonzero(corr.covered[null.features]))
    den = min(n_c, in_c)
    rec["n_matched_1to1"] = int(n_match)
    rec["repeatability_1to1"] = n_match / den if den > 0 else 0.0
    return rec

