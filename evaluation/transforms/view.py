"""View (transforms.md §3.11): the part of the null seen by a few pinhole cameras.

* **Axis.** The principal axis of the area-weighted face centroids, tilted by U(±20°)
  towards a random perpendicular direction.
* **Cameras.** On a circle about that axis through the centroid c, radius 2·bbox_diag, with
  a seeded phase and the class's angular spacing; pinholes aimed at c whose image covers a
  half-width of 0.6·bbox_diag at c, the axis being the image's up direction.
* **Resolution.** R × R rays, R = clamp(⌈2.4·bbox_diag/h⌉, 1024, 4096).
* **Visibility.** A face is seen if it is the first hit of a ray (trimesh + embreex) with
  |n_f·v̂| ≥ cos 80°, united over the cameras.  The vertices of the seen faces are kept, then
  ``submesh`` and ``largest_comp``.  (Ours: keeping the seen faces alone leaves the unhit
  faces between them — sub-pixel or grazing — as pinholes that split the seen part of the
  built-in null into 300–800 edge-connected pieces, and ``largest_comp`` then dropped whole
  limbs, up to 11 % of A.  ``submesh`` restores a face whose three corners are all seen.)
* **Retry (ours).** Strength k targets the kept area of the §3.11 table; a camera draw whose
  kept area is more than 0.07 off is redrawn (at most 6 draws, then the closest draw).  This
  keeps each strength's severity comparable across nulls and seeds, and the kept area
  decreasing in k; the table's QA band is ±0.10.

Ground truth: subset (kept null indices).
"""

from __future__ import annotations

import weakref
from typing import Any

import numpy as np
import numpy.typing as npt

from evaluation.transforms.base import NullContext, TransformResult
from evaluation.transforms.common import subset_keep, subset_maps
from evaluation.types import Shape

#: strength -> (number of cameras, angular spacing in degrees).
CAMERAS: dict[int, tuple[int, float]] = {1: (4, 90.0), 2: (3, 120.0), 3: (2, 180.0),
                                         4: (2, 90.0), 5: (1, 0.0)}
#: Expected kept area on the built-in null (spec §3.11 table; QA band ±0.10).
KEPT_AREA_BUILTIN: dict[int, float] = {1: 0.94, 2: 0.90, 3: 0.80, 4: 0.61, 5: 0.38}
AXIS_TILT_DEG = 20.0        # axis tilt ~ U(−20°, 20°)
RADIUS_OVER_DIAG = 2.0      # camera circle radius / bbox_diag
HALF_WIDTH_OVER_DIAG = 0.6  # image half-width at c / bbox_diag
RES_FACTOR = 2.4            # R = ceil(2.4 bbox_diag / h) ...
RES_RANGE = (1024, 4096)    # ... clamped
GRAZING_DEG = 80.0          # keep hits with |n_f . v| >= cos 80°
RETRY_TOLERANCE = 0.07      # redraw the cameras when |kept − table| exceeds this
MAX_DRAWS = 6               # camera draws per strength
_RAY_CHUNK = 1 << 20        # rays per embree call (bounds the memory of one call)
_CASTERS: weakref.WeakKeyDictionary[Shape, Any] = weakref.WeakKeyDictionary()


def principal_axis(shape: Shape) -> npt.NDArray[np.float64]:
    """(3,) unit principal axis of the area-weighted face centroids (sign: +largest coord)."""
    cen = shape.vertices[shape.faces].mean(axis=1)
    w = shape.face_areas / shape.face_areas.sum()
    mu = w @ cen
    d = cen - mu
    cov = (d * w[:, None]).T @ d
    _, vecs = np.linalg.eigh(cov)
    a = vecs[:, -1]
    return a if a[np.argmax(np.abs(a))] > 0 else -a


def _perpendicular_basis(a: npt.NDArray[np.float64]) -> tuple[np.ndarray, np.ndarray]:
    ref = np.eye(3)[int(np.argmin(np.abs(a)))]
    u = np.cross(a, ref)
    u /= np.linalg.norm(u)
    return u, np.cross(a, u)


def resolution(null: NullContext) -> int:
    """R = clamp(⌈2.4·bbox_diag/h⌉, 1024, 4096)."""
    r = int(np.ceil(RES_FACTOR * null.bbox_diag / null.h))
    return int(np.clip(r, *RES_RANGE))


def camera_rays(centre: npt.NDArray[np.float64], origin: npt.NDArray[np.float64],
                up: npt.NDArray[np.float64], half_width: float,
                res: int) -> npt.NDArray[np.float64]:
    """(res², 3) unit ray directions of a pinhole at ``origin`` aimed at ``centre``."""
    fwd = centre - origin
    fwd /= np.linalg.norm(fwd)
    up = up - (up @ fwd) * fwd
    up /= np.linalg.norm(up)
    right = np.cross(fwd, up)
    s = (np.arange(res) + 0.5) / res * 2.0 - 1.0
    sx, sy = np.meshgrid(s, s, indexing="xy")
    target = (centre + half_width * (sx.reshape(-1, 1) * right + sy.reshape(-1, 1) * up))
    d = target - origin
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _caster(shape: Shape) -> Any:
    """The embree ray caster of ``shape`` (built once per Shape object, cached weakly)."""
    caster = _CASTERS.get(shape)
    if caster is None:
        import trimesh
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        caster = RayMeshIntersector(trimesh.Trimesh(shape.vertices, shape.faces, process=False))
        _CASTERS[shape] = caster
    return caster


def visible_faces(shape: Shape, origins: list[np.ndarray], centre: np.ndarray,
                  up: np.ndarray, half_width: float, res: int) -> npt.NDArray[np.bool_]:
    """(F,) bool: first hit of some ray with |n_f·v̂| ≥ cos 80°, over all cameras."""
    caster = _caster(shape)
    p = shape.vertices[shape.faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    cos_min = np.cos(np.radians(GRAZING_DEG))
    seen = np.zeros(shape.n_faces, dtype=bool)
    for o in origins:
        dirs = camera_rays(centre, o, up, half_width, res)
        for c0 in range(0, len(dirs), _RAY_CHUNK):
            d = dirs[c0:c0 + _RAY_CHUNK]
            hit = np.asarray(caster.intersects_first(np.broadcast_to(o, d.shape), d))
            ok = hit >= 0
            fi, di = hit[ok], d[ok]
            good = np.abs(np.einsum("ij,ij->i", n[fi], di)) >= cos_min
            seen[fi[good]] = True
    return seen


def camera_setup(null: NullContext, n_cams: int, spacing_deg: float,
                 rng: np.random.Generator) -> dict[str, Any]:
    """Tilted axis, camera origins and the random draws that made them."""
    a0 = principal_axis(null.shape)
    u, v = _perpendicular_basis(a0)
    tilt = float(rng.uniform(-AXIS_TILT_DEG, AXIS_TILT_DEG))
    psi = float(rng.uniform(0.0, 2.0 * np.pi))
    phase = float(rng.uniform(0.0, 360.0))
    t = np.radians(tilt)
    tilt_dir = np.cos(psi) * u + np.sin(psi) * v
    axis = np.cos(t) * a0 + np.sin(t) * tilt_dir
    axis /= np.linalg.norm(axis)
    e1, e2 = _perpendicular_basis(axis)
    radius = RADIUS_OVER_DIAG * null.bbox_diag
    c = null.centroid
    angles = [phase + j * spacing_deg for j in range(n_cams)]
    origins = [c + radius * (np.cos(np.radians(g)) * e1 + np.sin(np.radians(g)) * e2)
               for g in angles]
    return {"axis": axis, "origins": origins, "tilt_deg": tilt, "tilt_azimuth": psi,
            "phase_deg": phase, "angles_deg": angles, "radius": radius}


def _kept_view(null: NullContext, seen: npt.NDArray[np.bool_]) -> tuple[Shape, np.ndarray]:
    """Y and its kept null indices: vertices of the seen faces, submesh, largest_comp."""
    shape = null.shape
    mask = np.zeros(shape.n_vertices, dtype=bool)
    mask[shape.faces[seen].ravel()] = True
    return subset_keep(shape, mask)


def transform(null: NullContext, strength: int, rng: np.random.Generator) -> TransformResult:
    """View at ``strength`` 1..5: 4, 3, 2, 2, 1 cameras (spacing 90°, 120°, 180°, 90°)."""
    k = int(strength)
    if k not in CAMERAS:
        raise ValueError(f"strength must be in 1..5, got {strength}")
    rng = np.random.default_rng(rng)
    n_cams, spacing = CAMERAS[k]
    res = resolution(null)
    half = HALF_WIDTH_OVER_DIAG * null.bbox_diag
    shape = null.shape
    target = KEPT_AREA_BUILTIN[k]
    best: tuple[float, Any, Any, Any, Any] | None = None
    draws = 0
    for _ in range(MAX_DRAWS):
        draws += 1
        setup = camera_setup(null, n_cams, spacing, rng)
        seen = visible_faces(shape, setup["origins"], null.centroid, setup["axis"], half, res)
        if not seen.any():
            continue
        y_shape, kept = _kept_view(null, seen)
        kept_area = float(y_shape.area / shape.area)
        if best is None or abs(kept_area - target) < abs(best[0] - target):
            best = (kept_area, setup, seen, y_shape, kept)
        if abs(kept_area - target) <= RETRY_TOLERANCE:
            break
    if best is None:
        raise ValueError(f"{null.null_id}: view {k} sees no face")
    kept_area, setup, seen, y_shape, kept = best
    y_to_x, x_to_y = subset_maps(kept, shape.n_vertices)
    params = {
        "cameras": n_cams, "spacing_deg": spacing, "resolution": res,
        "radius": float(setup["radius"]), "half_width": float(half),
        "axis": [float(x) for x in setup["axis"]], "tilt_deg": setup["tilt_deg"],
        "tilt_azimuth_rad": setup["tilt_azimuth"], "phase_deg": setup["phase_deg"],
        "grazing_deg": GRAZING_DEG, "target_kept_area": target, "draws": draws,
    }
    qa = {"kept_area_fraction": kept_area,
          "seen_area_fraction": float(shape.face_areas[seen].sum() / shape.area)}
    return TransformResult(y_shape, y_to_x, x_to_y, params, {}, qa)
