"""Bootstrap confidence intervals and the paired test of protocol.md section 7.

Each replicate (B = 2000, 95 % percentile intervals)

1. resamples the column's shapes with replacement within each (null, class) stratum,
2. resamples each drawn shape's units with replacement, and
3. recomputes the cells (per null, then the mean over nulls) and the Average row.

For the detection tracks a shape's units are its features with ground truth (or its counted
regions) and the per-shape value is the fraction of repeatable ones, so resampling the n
units of a shape with k repeatable ones draws its repeatable count from Binomial(n, k/n):
that is what step 2 does, exactly in distribution and without storing the units.

The shape draws come from their own generator, seeded from (protocol id, benchmark) only, so
they are identical for every method (paired intervals); unit draws use a second stream.
Feature resampling ignores spatial correlation, so the intervals are labelled optimistic.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from evaluation.tables import column_keys

N_BOOTSTRAP = 2000
LEVEL = 0.95
LABEL = ("95% percentile bootstrap over shapes (within null x class) and units; optimistic: "
         "ignores spatial correlation of features")


def _seed(protocol: str, benchmark: str, stream: str) -> np.random.Generator:
    digest = hashlib.sha256(f"{protocol}|{benchmark}|bootstrap|{stream}".encode()).digest()
    return np.random.Generator(np.random.PCG64(int.from_bytes(digest[:16], "little")))


def bootstrap_detection_table(per_shape: Sequence[Mapping[str, Any]], *, protocol: str,
                              benchmark: str, strengths: Sequence[int],
                              successes: str = "n_repeatable", trials: str = "n_with_gt",
                              value: str = "repeatability", scale: float = 100.0,
                              n_boot: int = N_BOOTSTRAP, level: float = LEVEL,
                              ) -> dict[str, Any]:
    """Percentile intervals for the cells and the Average row of a detection table.

    Parameters
    ----------
    per_shape : sequence of dict
        Records with ``null``, ``class``, ``strength``, the per-shape ``value`` (NaN or None
        when the shape has no ground-truth unit) and the unit counts ``successes`` and
        ``trials``.
    protocol, benchmark : str
        Seed the generators (shape draws are shared across methods).
    strengths : sequence of int
        The benchmark's strengths (columns ``1, <=2, ...``).

    Returns
    -------
    dict
        ``rows`` {class: {column: [lo, hi] or None}}, ``average`` {column: [lo, hi] or None},
        ``n_boot``, ``level``, ``label``.
    """
    ks = sorted(strengths)
    cols = column_keys(ks)
    shape_rng = _seed(protocol, benchmark, "shapes")
    unit_rng = _seed(protocol, benchmark, "units")
    nulls = sorted({str(r["null"]) for r in per_shape})
    classes = list(dict.fromkeys(str(r["class"]) for r in per_shape))
    alpha = (1.0 - level) / 2.0
    rows: dict[str, dict[str, list[float] | None]] = {c: {} for c in classes}
    average: dict[str, list[float] | None] = {}
    for kmax, col in zip(ks, cols, strict=True):
        cell_reps: dict[str, np.ndarray] = {}
        for c in classes:
            per_null = []
            for nid in nulls:
                recs = [r for r in per_shape if r["class"] == c and r["null"] == nid
                        and int(r["strength"]) <= kmax]
                if not recs:
                    continue
                n = np.array([int(r.get(trials) or 0) for r in recs])
                k = np.array([int(r.get(successes) or 0) for r in recs])
                v = np.array([np.nan if r.get(value) is None else float(r[value]) for r in recs])
                valid = np.isfinite(v)
                # shape draws: always made (even for NaN shapes) so that they are paired
                idx = shape_rng.integers(0, len(recs), size=(n_boot, len(recs)))
                if not valid.any():
                    continue
                nn, kk = n[idx], k[idx]
                p = np.divide(kk, nn, out=np.zeros(kk.shape), where=nn > 0)
                draws = unit_rng.binomial(nn, p)
                vals = np.where(nn > 0, draws / np.maximum(nn, 1), np.nan)
                # shapes whose value is not a unit fraction (EMPTY: 0 with no units) keep it
                fixed = ~(n[idx] > 0) & valid[idx]
                vals = np.where(fixed, v[idx], vals)
                with np.errstate(invalid="ignore"):
                    counts = np.isfinite(vals).sum(axis=1)
                    means = np.where(counts > 0, np.nansum(vals, axis=1) / np.maximum(counts, 1),
                                     np.nan)
                per_null.append(means)
            if per_null:
                stack = np.vstack(per_null)
                ok = np.isfinite(stack).sum(axis=0)
                cell = np.where(ok > 0, np.nansum(stack, axis=0) / np.maximum(ok, 1), np.nan)
                cell_reps[c] = cell * scale
        for c in classes:
            rows[c][col] = _interval(cell_reps.get(c), alpha)
        if cell_reps:
            stack = np.vstack(list(cell_reps.values()))
            ok = np.isfinite(stack).sum(axis=0)
            avg = np.where(ok > 0, np.nansum(stack, axis=0) / np.maximum(ok, 1), np.nan)
            average[col] = _interval(avg, alpha)
        else:
            average[col] = None
    return {"rows": rows, "average": average, "n_boot": n_boot, "level": level,
            "label": LABEL}


def _interval(reps: np.ndarray | None, alpha: float) -> list[float] | None:
    if reps is None:
        return None
    r = reps[np.isfinite(reps)]
    if not len(r):
        return None
    lo, hi = np.quantile(r, [alpha, 1.0 - alpha])
    return [float(lo), float(hi)]


def paired_wilcoxon(a: Mapping[str, float | None], b: Mapping[str, float | None]
                    ) -> dict[str, Any]:
    """Two-sided Wilcoxon signed-rank test of two methods over their common shapes.

    Parameters
    ----------
    a, b : mapping of shape id -> per-shape value (None/NaN = no value)

    Returns
    -------
    dict
        ``n`` (shapes where both have a value), ``median_difference`` (a - b), ``p`` (Pratt
        zero handling; None when fewer than one non-zero difference).
    """
    from scipy.stats import wilcoxon

    common = [s for s in a if s in b and a[s] is not None and b[s] is not None
              and math.isfinite(a[s]) and math.isfinite(b[s])]  # type: ignore[arg-type]
    d = np.array([float(a[s]) - float(b[s]) for s in common])  # type: ignore[arg-type]
    out: dict[str, Any] = {"n": len(common),
                           "median_difference": float(np.median(d)) if len(d) else None,
                           "p": None}
    if len(d) and np.any(d != 0):
        res = wilcoxon(d, zero_method="pratt", alternative="two-sided")
        out["p"] = float(res.pvalue)
    return out
