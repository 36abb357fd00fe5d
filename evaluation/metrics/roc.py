"""Grouped ROC of positive and negative distances (protocol.md section 4).

A pair is accepted at threshold tau when ``d <= tau``.  The ROC runs over every distinct d
plus (0, 0); ties are grouped, so a positive-negative tie is a diagonal segment, and +inf
(invalid rows) is accepted only at tau = +inf, which closes the curve at (1, 1).

Everything is computed from the *distinct positive values* ``u_1 < ... < u_K`` (with their
multiplicities) and two counts of negatives per value, ``N(< u_i)`` and ``N(<= u_i)``: between
two positive values the curve is horizontal, so the intermediate negative thresholds only add
collinear vertices.  The negatives can thus be streamed through :class:`NegativeCounter`
(one ``searchsorted`` per block) without ever being stored or sorted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: Fixed FPR grid of the macro curves: 0, then 200 log-spaced values from 1e-4 to 1.
FPR_GRID: FloatArray = np.concatenate([[0.0], np.logspace(-4.0, 0.0, 200)])
#: TPR level of ``fpr95``.
TPR_LEVEL = 0.95


class NegativeCounter:
    """Streams negative distances against the sorted distinct positive values ``u``.

    Parameters
    ----------
    positives : (P,) float64
        Positive distances (may contain +inf).
    """

    #: Buckets of the monotone pre-binning in :meth:`add`.
    N_BUCKETS = 2**18

    def __init__(self, positives: npt.ArrayLike):
        pos = np.asarray(positives, dtype=np.float64)
        if np.isnan(pos).any():
            raise ValueError("positive distances contain NaN")
        self.values, self.counts = np.unique(pos, return_counts=True)
        k = len(self.values)
        self._hist_left = np.zeros(k + 1, dtype=np.int64)  # by #u < x
        self._hist_right = np.zeros(k + 1, dtype=np.int64)  # by #u <= x
        self.n_negatives = 0
        fin = self.values[np.isfinite(self.values)]
        self._fin = fin
        self._has_inf = len(fin) < k
        if len(fin):
            # the bucket map t(x) is monotone in x, so a bucket holding no t(u_i) lies
            # strictly between two positive values: all its x share one rank
            self._a = float(fin[0])
            span = float(fin[-1]) - self._a
            s = (self.N_BUCKETS - 1) / span if span > 0 else 1.0
            self._s = s if np.isfinite(s) else 1.0
            tu = self._bucket(fin)
            # rank of a clear bucket b: #u with t(u) < b
            self._rank = np.searchsorted(tu, np.arange(self.N_BUCKETS + 2), side="left")
            self._has_u = np.bincount(tu, minlength=self.N_BUCKETS + 2) > 0

    def _bucket(self, x: FloatArray) -> npt.NDArray[np.int64]:
        # monotone non-decreasing in x (rounded affine map, clip, truncation): that is all
        # the exactness argument needs; 0 and G + 1 collect the values out of range
        t = x * self._s
        t += 1.0 - self._a * self._s
        np.clip(t, 0.0, float(self.N_BUCKETS + 1), out=t)
        return t.astype(np.int64)

    def add(self, negatives: npt.ArrayLike, *, finite: bool = False) -> None:
        """Count a block of negative distances (may contain +inf unless ``finite``)."""
        x = np.asarray(negatives, dtype=np.float64).ravel()
        if not len(x):
            return
        k = len(self.values)
        self.n_negatives += len(x)
        if k == 0:
            return
        if not finite:
            inf = np.isinf(x)
            n_inf = int(np.count_nonzero(inf))
            if n_inf:
                x = x[~inf]
                if self._has_inf:  # ties with the +inf positives
                    self._hist_left[k - 1] += n_inf
                    self._hist_right[k] += n_inf
                else:
                    self._hist_left[k] += n_inf
                    self._hist_right[k] += n_inf
            if not len(x):
                return
        if not len(self._fin):  # every positive is +inf: all finite x rank 0
            self._hist_left[0] += len(x)
            self._hist_right[0] += len(x)
            return
        t = self._bucket(x)
        per_bucket = np.bincount(t, minlength=self.N_BUCKETS + 2)
        per_bucket[self._has_u] = 0  # those are ranked one by one below
        ranks = np.bincount(self._rank, weights=per_bucket, minlength=k + 1).astype(np.int64)
        self._hist_left += ranks
        self._hist_right += ranks
        xa = x[self._has_u[t]]
        if len(xa):
            fin = self._fin
            left = np.searchsorted(fin, xa, side="left")
            eq = fin[np.minimum(left, len(fin) - 1)] == xa
            self._hist_left += np.bincount(left, minlength=k + 1)
            self._hist_right += np.bincount(left + eq, minlength=k + 1)

    def result(self) -> Roc:
        """The grouped ROC of the positives and the negatives counted so far."""
        k = len(self.values)
        n_lt = np.cumsum(self._hist_right)[:k]  # negatives < u_i
        n_le = np.cumsum(self._hist_left)[:k]  # negatives <= u_i
        return Roc(self.values, self.counts, n_lt, n_le, int(self.counts.sum()),
                   self.n_negatives)


@dataclass(frozen=True)
class Roc:
    """A grouped ROC in count form.

    Attributes
    ----------
    values : (K,) float64
        Distinct positive distances, increasing.
    counts : (K,) int64
        Their multiplicities.
    n_lt, n_le : (K,) int64
        Negatives strictly below / at most each value.
    n_positives, n_negatives : int
    """

    values: FloatArray
    counts: npt.NDArray[np.int64]
    n_lt: npt.NDArray[np.int64]
    n_le: npt.NDArray[np.int64]
    n_positives: int
    n_negatives: int

    @property
    def defined(self) -> bool:
        return self.n_positives > 0 and self.n_negatives > 0

    def auc(self) -> float:
        """Mann-Whitney ``(1/(P N)) sum_p sum_n [1(d_p < d_n) + 1/2 1(d_p = d_n)]``, exact.

        Computed in integers (twice the U statistic) and divided once, so the value is the
        correctly rounded rational; NaN without positives or negatives.
        """
        if not self.defined:
            return float("nan")
        n = self.n_negatives
        twice_u = sum(int(c) * (2 * (n - int(le)) + (int(le) - int(lt)))
                      for c, lt, le in zip(self.counts, self.n_lt, self.n_le, strict=True))
        return twice_u / (2 * self.n_positives * n)

    def polyline(self) -> tuple[FloatArray, FloatArray]:
        """(FPR, TPR) vertices from (0, 0) to (1, 1), ties grouped (collinear points dropped)."""
        if not self.defined:
            return np.zeros(0), np.zeros(0)
        p_le = np.cumsum(self.counts)
        p_lt = p_le - self.counts
        fpr = np.empty(2 * len(self.values) + 2)
        tpr = np.empty_like(fpr)
        fpr[0] = tpr[0] = 0.0
        fpr[1:-1:2] = self.n_lt / self.n_negatives
        tpr[1:-1:2] = p_lt / self.n_positives
        fpr[2:-1:2] = self.n_le / self.n_negatives
        tpr[2:-1:2] = p_le / self.n_positives
        fpr[-1] = tpr[-1] = 1.0
        return fpr, tpr

    def trapezoid_auc(self) -> float:
        fpr, tpr = self.polyline()
        if not len(fpr):
            return float("nan")
        return float(np.sum(np.diff(fpr) * (tpr[1:] + tpr[:-1])) / 2.0)

    def eer(self) -> float:
        """The FPR where the polyline meets FPR = 1 - TPR (linear interpolation)."""
        fpr, tpr = self.polyline()
        if not len(fpr):
            return float("nan")
        h = fpr + tpr - 1.0
        i = int(np.argmax(h >= 0.0))  # h[-1] = 1, so a crossing exists
        if h[i] == 0.0 or i == 0:
            return float(fpr[i])
        t = -h[i - 1] / (h[i] - h[i - 1])
        return float(fpr[i - 1] + t * (fpr[i] - fpr[i - 1]))

    def fpr_at_tpr(self, level: float = TPR_LEVEL) -> float:
        """FPR at the first crossing of TPR = level, interpolated linearly."""
        fpr, tpr = self.polyline()
        if not len(fpr):
            return float("nan")
        i = int(np.argmax(tpr >= level))
        if tpr[i] == level or i == 0:
            return float(fpr[i])
        t = (level - tpr[i - 1]) / (tpr[i] - tpr[i - 1])
        return float(fpr[i - 1] + t * (fpr[i] - fpr[i - 1]))

    def tpr_on_grid(self, grid: FloatArray = FPR_GRID) -> FloatArray:
        """TPR on an FPR grid: the highest vertex at FPR <= f, then linear interpolation.

        (Vertical averaging of macro curves uses these values.)
        """
        fpr, tpr = self.polyline()
        if not len(fpr):
            return np.full(len(grid), np.nan)
        i = np.searchsorted(fpr, grid, side="right") - 1  # last vertex with FPR <= f
        nxt = np.minimum(i + 1, len(fpr) - 1)
        span = fpr[nxt] - fpr[i]
        t = np.divide(grid - fpr[i], span, out=np.zeros(len(grid)), where=span > 0)
        return tpr[i] + t * (tpr[nxt] - tpr[i])


def roc_from_scores(positives: npt.ArrayLike, negatives: npt.ArrayLike) -> Roc:
    """The grouped ROC of explicit positive and negative distances (small inputs, tests)."""
    c = NegativeCounter(positives)
    c.add(negatives)
    return c.result()
