"""Score a submission bundle against a benchmark directory: ``evaluate(benchmark, bundle)``.

Follows the evaluate / accumulate / summarise split: per-shape records first (one metric
module per track), then the class x strength tables, then the summary.  The null side of
each method (geodesic balls of its null features) is computed once per null and shared by
all transformed shapes of that null.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from evaluation.errors import BenchmarkError, InvalidInput
from evaluation.geometry.geodesics import GeodesicSolver
from evaluation.io.benchmark import BenchmarkDir, ShapeEntry
from evaluation.io.formats import Bundle
from evaluation.metrics.regions import NullRegions, region_repeatability
from evaluation.metrics.repeatability import point_repeatability, prepare_null_points
from evaluation.protocol import PROTOCOL, overlap_grid, parse_protocol_id, rho_grid
from evaluation.tables import build_table
from evaluation.version import EVALUATOR_VERSION

#: Callback ``progress(event, **info)``; events: "null" (null_id, n_runs), "balls" (done,
#: total), "shape" (shape_id, done, total).
Progress = Callable[..., None]

#: Per-shape keys tabulated for each track, with their scale (percent for detection).
TABLE_KEYS = {
    "point-detection": {"repeatability": 100.0, "kappa": 100.0, "repeatability_1to1": 100.0,
                        "auc": 100.0, "coverage": 100.0},
    "region-detection": {"repeatability": 100.0, "repeatability_1to1": 100.0, "auc": 100.0},
}


def _clean(obj: Any) -> Any:
    """JSON-safe copy: NaN/inf floats become None, numpy scalars become Python numbers."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def check_protocol(benchmark: BenchmarkDir) -> None:
    """Refuse a benchmark built for another protocol (results are never mixed)."""
    pid = benchmark.manifest.protocol
    try:
        parse_protocol_id(pid)
    except ValueError as exc:
        raise BenchmarkError(f"{benchmark.root}: {exc}") from exc
    if pid != PROTOCOL:
        raise BenchmarkError(
            f"{benchmark.root}: benchmark protocol {pid!r} differs from this evaluator's "
            f"{PROTOCOL!r}; results with different protocol ids are never compared"
        )


def _shape_info(entry: ShapeEntry) -> dict[str, Any]:
    return {"shape": entry.id, "null": entry.null, "class": entry.cls,
            "strength": entry.strength}


def _mean(values: list[float]) -> float | None:
    vals = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(vals)) if vals else None


def _class_curves(per_shape: list[dict[str, Any]], key: str = "curve") -> dict[str, list]:
    """Mean curve per class over its shapes (NaN curves skipped)."""
    out: dict[str, list] = {}
    for cls in dict.fromkeys(r["class"] for r in per_shape):
        curves = [r[key] for r in per_shape if r["class"] == cls and r.get(key)
                  and r[key][0] is not None and not math.isnan(r[key][0])]
        out[cls] = np.mean(np.array(curves), axis=0).tolist() if curves else []
    return out


def evaluate(benchmark: BenchmarkDir, bundle: Bundle, *,
             progress: Progress | None = None,
             solvers: dict[str, GeodesicSolver] | None = None,
             n_jobs: int = 1) -> dict[str, Any]:
    """Score a validated bundle.

    Parameters
    ----------
    benchmark : BenchmarkDir
        With its ``groundtruth/``.
    bundle : Bundle
        From :func:`evaluation.io.formats.read_bundle`, without errors.
    progress : callable, optional
        See :data:`Progress`.
    solvers : dict, optional
        Cache of exact solvers by null id, reused across calls (worker cache).
    n_jobs : int
        Processes for the null-side geodesic balls (results do not depend on it).

    Returns
    -------
    dict
        The result JSON of contract.md (NaN stored as null).
    """
    if bundle.errors:
        raise InvalidInput(bundle.errors)
    check_protocol(benchmark)
    if not benchmark.has_ground_truth:
        raise BenchmarkError(f"{benchmark.root}: no groundtruth/ (this is a public bundle)")
    track = bundle.track
    if track == "point-detection":
        per_shape, nulls = _score_points(benchmark, bundle, progress, solvers, n_jobs)
    elif track == "region-detection":
        per_shape, nulls = _score_regions(benchmark, bundle, progress, solvers)
    else:
        raise NotImplementedError(f"track {track!r} is not scored by this evaluator version")
    man = benchmark.manifest
    keys = TABLE_KEYS[track]
    tables = {k: build_table(per_shape, k, scale=s, strengths=man.strengths)
              for k, s in keys.items()}
    summary = {
        "headline": tables["repeatability"]["average"].get(tables["repeatability"]["columns"][-1]),
        "mean_n_features": _mean([r.get("n_features", r.get("n_regions")) for r in per_shape]),
        "mean_n_with_gt": _mean([r["n_with_gt"] for r in per_shape]),
        "mean_n_repeatable": _mean([r["n_repeatable"] for r in per_shape]),
        "n_null_features": {n["shape"]: n.get("n_null_features", n.get("n_null_regions"))
                            for n in nulls},
        "n_shapes": len(per_shape),
        "n_no_corr": sum("NO_CORR" in r["flags"] for r in per_shape),
    }
    if "kappa" in tables:
        summary["kappa"] = tables["kappa"]["average"].get(tables["kappa"]["columns"][-1])
    result = {
        "track": track, "protocol": PROTOCOL, "evaluator_version": EVALUATOR_VERSION,
        "benchmark": man.name, "rho": man.rho, "region_overlap": man.region_overlap,
        "method": bundle.method, "index_base": bundle.index_base,
        "per_shape": per_shape, "nulls": nulls,
        "table": {"rows": tables["repeatability"]["rows"],
                  "average": tables["repeatability"]["average"],
                  "counts": tables["repeatability"]["counts"],
                  "average_skipped": tables["repeatability"]["average_skipped"],
                  "columns": tables["repeatability"]["columns"],
                  "row_order": tables["repeatability"]["row_order"]},
        "tables": tables, "summary": summary,
        "curves": {"grid": rho_grid(man.rho) if track == "point-detection" else overlap_grid(),
                   "by_class": _class_curves(per_shape)},
        "warnings": [p.to_dict() for p in bundle.warnings],
    }
    return _clean(result)


def _solver(benchmark: BenchmarkDir, null_id: str,
            solvers: dict[str, GeodesicSolver] | None) -> GeodesicSolver:
    if solvers is not None and null_id in solvers:
        return solvers[null_id]
    s = GeodesicSolver(benchmark.load_shape(null_id))
    if solvers is not None:
        solvers[null_id] = s
    return s


def _score_points(benchmark: BenchmarkDir, bundle: Bundle, progress: Progress | None,
                  solvers: dict[str, GeodesicSolver] | None, n_jobs: int = 1,
                  ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    man = benchmark.manifest
    per_shape: list[dict[str, Any]] = []
    nulls: list[dict[str, Any]] = []
    total = sum(1 for s in man.shapes if not s.is_null)
    done = 0
    for null_id in man.null_ids:
        solver = _solver(benchmark, null_id, solvers)
        feats = bundle.points[null_id]
        if progress:
            progress("null", null_id=null_id, n_features=len(feats))
        null = prepare_null_points(
            solver, feats, man.rho,
            progress=(lambda d, t: progress("balls", done=d, total=t)) if progress else None,
            n_jobs=n_jobs,
        )
        nulls.append({"shape": null_id, "n_null_features": null.n_features,
                      "n_duplicates": bundle.n_duplicates.get(null_id, 0),
                      "coverage": null.coverage(man.rho),
                      "ball_entries": null.balls.nnz})
        for entry in man.transformed_of(null_id):
            corr = benchmark.load_ground_truth(entry.id)
            rec = point_repeatability(null, bundle.points[entry.id], corr,
                                      bundle.n_duplicates.get(entry.id, 0))
            per_shape.append({**_shape_info(entry), **rec})
            done += 1
            if progress:
                progress("shape", shape_id=entry.id, done=done, total=total)
    return per_shape, nulls


def _score_regions(benchmark: BenchmarkDir, bundle: Bundle, progress: Progress | None,
                   solvers: dict[str, GeodesicSolver] | None,
                   ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    man = benchmark.manifest
    per_shape: list[dict[str, Any]] = []
    nulls: list[dict[str, Any]] = []
    total = sum(1 for s in man.shapes if not s.is_null)
    done = 0
    for null_id in man.null_ids:
        null_shape = benchmark.load_shape(null_id)
        null = NullRegions.build(bundle.regions[null_id], null_shape.vertex_areas)
        nulls.append({"shape": null_id, "n_null_regions": null.n_regions,
                      "n_duplicates": bundle.n_duplicates.get(null_id, 0),
                      "covered_area": null.covered_area_fraction})
        cache: dict[str, GeodesicSolver] = solvers if solvers is not None else {}

        def factory(nid: str = null_id, cache: dict[str, GeodesicSolver] = cache
                    ) -> GeodesicSolver:
            return _solver(benchmark, nid, cache)

        for entry in man.transformed_of(null_id):
            corr = benchmark.load_ground_truth(entry.id)
            rec = region_repeatability(null, bundle.regions[entry.id], corr,
                                       man.region_overlap, solver=factory,
                                       n_duplicates=bundle.n_duplicates.get(entry.id, 0))
            per_shape.append({**_shape_info(entry), **rec})
            done += 1
            if progress:
                progress("shape", shape_id=entry.id, done=done, total=total)
    return per_shape, nulls
