"""Occupancy of a mesh on a voxel grid by the fast winding number (used by rasterize, §3.12).

``occupancy`` gives ``fwn > 0.5`` (libigl ``fast_winding_number``, robust to open meshes)
at every grid point, evaluating the winding number exactly only where it can change:

* a **narrow band** — grid points within ``BAND`` voxels (Chebyshev) of a dense sampling of
  the surface (spacing ≤ v/2) — is evaluated point by point;
* the rest splits into 6-connected **far components** (outside, inside, enclosed pockets).
  Off the surface the winding number of a closed mesh is constant on each, so it is
  evaluated at up to ``FAR_SAMPLES`` points spread over the component; if they all agree
  clearly (< 0.25 or > 0.75) the component takes that value, otherwise (open meshes with
  large holes) every point of it is evaluated.

On the TOSCA and built-in nulls this evaluates 5–10 % of the grid and gives the same
occupancy as the full evaluation (checked in the tests).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from evaluation.types import Shape

#: Half-width of the exactly evaluated band, in voxels.
BAND = 3
#: Points evaluated per far component before trusting its value.
FAR_SAMPLES = 256
#: A far component is uniform when all its samples are below/above these.
CLEAR = (0.25, 0.75)
#: Surface samples are at most this many voxels apart.
SAMPLE_SPACING = 0.5


def surface_samples(shape: Shape, spacing: float) -> npt.NDArray[np.float64]:
    """(m, 3) points on every face on a barycentric grid at most ``spacing`` apart."""
    p = shape.vertices[shape.faces]
    edge = np.max(np.linalg.norm(p - np.roll(p, 1, axis=1), axis=2), axis=1)
    n_sub = np.maximum(np.ceil(edge / spacing).astype(np.int64), 1)
    out = [shape.vertices]
    for n in np.unique(n_sub):
        sel = p[n_sub == n]
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        ok = (i + j) <= n
        a = i[ok] / n
        b = j[ok] / n
        w = np.stack([1.0 - a - b, a, b], axis=1)  # (q, 3)
        out.append(np.einsum("qk,fkd->fqd", w, sel).reshape(-1, 3))
    return np.concatenate(out)


def grid_points(lo: npt.NDArray[np.float64], voxel: float, dims: tuple[int, int, int],
                index: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
    """(m, 3) positions of the grid points with flat indices ``index``."""
    ijk = np.stack(np.unravel_index(index, dims), axis=1)
    return lo + ijk * voxel


def occupancy(shape: Shape, lo: npt.NDArray[np.float64], voxel: float,
              dims: tuple[int, int, int]) -> tuple[npt.NDArray[np.bool_], dict[str, int]]:
    """Boolean grid ``fwn(p) > 0.5`` over ``lo + voxel * ijk``, and evaluation counts.

    Parameters
    ----------
    shape : Shape
    lo : (3,) float64
        Position of grid point (0, 0, 0).
    voxel : float
        Grid step.
    dims : (3,) int
        Grid points per axis.
    """
    import igl

    def fwn(index: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
        q = np.ascontiguousarray(grid_points(lo, voxel, dims, index))
        return np.asarray(igl.fast_winding_number(shape.vertices, shape.faces, q))

    pts = surface_samples(shape, SAMPLE_SPACING * voxel)
    ijk = np.rint((pts - lo) / voxel).astype(np.int64)
    ijk = np.clip(ijk, 0, np.asarray(dims) - 1)
    band = np.zeros(dims, dtype=bool)
    band[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    band = ndimage.binary_dilation(band, structure=np.ones((3, 3, 3), dtype=bool),
                                   iterations=BAND)
    occ = np.zeros(dims, dtype=bool)
    flat = occ.reshape(-1)
    band_idx = np.flatnonzero(band)
    flat[band_idx] = fwn(band_idx) > 0.5
    labels, n_comp = ndimage.label(~band, structure=ndimage.generate_binary_structure(3, 1))
    lab = labels.reshape(-1)
    order = np.argsort(lab, kind="stable")
    counts = np.bincount(lab, minlength=n_comp + 1)
    starts = np.concatenate([[0], np.cumsum(counts)])
    evaluated = len(band_idx)
    # one winding-number call for the samples of every far component (each call rebuilds
    # libigl's tree), then one for the components whose samples disagree
    members = [order[starts[c]:starts[c + 1]] for c in range(1, n_comp + 1)]
    samples = [m[::max(1, len(m) // FAR_SAMPLES)] for m in members]
    if samples:
        w_all = fwn(np.concatenate(samples))
        evaluated += len(w_all)
        bounds = np.cumsum([0] + [len(smp) for smp in samples])
        mixed = []
        for c, m in enumerate(members):
            w = w_all[bounds[c]:bounds[c + 1]]
            if (w > CLEAR[1]).all():
                flat[m] = True
            elif not (w < CLEAR[0]).all():
                mixed.append(m)
        if mixed:
            idx = np.concatenate(mixed)
            flat[idx] = fwn(idx) > 0.5
            evaluated += len(idx)
    return occ, {"grid_points": int(flat.size), "fwn_evaluations": int(evaluated),
                 "far_components": int(n_comp)}
