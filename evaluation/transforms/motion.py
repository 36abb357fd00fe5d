"""The random rigid motion (global placement) of every transformed shape of a benchmark.

Without it every transformed shape Y sits in the null's coordinate frame, so a "method" that
reads raw coordinates (a descriptor made of centred xyz, a detector taking the vertices nearest
to fixed 3D anchors) matches Y to X without any shape analysis.  The builder therefore moves
each transformed shape, as its very last step (after the recipe, the QA checks, the shuffle
and the preview), by

    y <- R (y - c) + c + t,        M = [[R, c + t - R c], [0, 0, 0, 1]]

with R uniform on SO(3) (Haar), c the null's area-weighted centroid (so the rotation alone
does not displace the shape) and t uniform in the ball of radius ``bbox_diag`` of the null.
R comes from a unit quaternion q = g / |g|, g ~ N(0, I_4), which is Haar-uniform; it is drawn
from the shape's own generator stream :data:`MOTION_STREAM` (``seed_entropy(..., 2)``),
independent of the transform's (0) and the shuffle's (1).  Ground truth (vertex maps) is
unchanged: a rigid motion changes no intrinsic quantity, and the scorer works on the null.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from evaluation.transforms.base import NullContext, TransformResult
from evaluation.transforms.qa import AFFINE_TOLERANCE_L, QAError
from evaluation.types import Shape

#: Generator stream of the motion in ``seed_entropy`` (0 transforms, 1 shuffles).
MOTION_STREAM = 2
#: Rotation matrices must be orthonormal with determinant +1 within this.
ORTHONORMAL_TOLERANCE = 1e-12


def random_motion(null: NullContext, rng: np.random.Generator) -> npt.NDArray[np.float64]:
    """(4, 4) float64 rigid map: a Haar rotation about the null's centroid, then a translation.

    Parameters
    ----------
    null : NullContext
        Gives the centre c (area-weighted centroid, mesh units) and the translation radius
        (``bbox_diag`` of the null).
    rng : numpy.random.Generator
        The shape's motion stream; exactly 8 doubles are drawn (4 normal for the quaternion,
        3 normal and 1 uniform for the translation).

    Returns
    -------
    (4, 4) float64
        ``M`` with ``M[:3, :3]`` in SO(3) and ``M[3] == [0, 0, 0, 1]``.
    """
    g = rng.standard_normal(4)
    while not np.linalg.norm(g) > 1e-8:  # measure-zero event; keeps the draw well defined
        g = rng.standard_normal(4)
    rot = Rotation.from_quat(g / np.linalg.norm(g)).as_matrix()
    d = rng.standard_normal(3)
    while not np.linalg.norm(d) > 1e-8:
        d = rng.standard_normal(3)
    t = d / np.linalg.norm(d) * (null.bbox_diag * float(rng.random()) ** (1.0 / 3.0))
    c = np.asarray(null.centroid, dtype=np.float64)
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = c + t - rot @ c
    return m


def apply_rigid(m: npt.ArrayLike, points: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(n, 3) float64 ``M[:3, :3] p + M[:3, 3]`` for each row p of ``points``.

    Written as per-coordinate products and sums (no BLAS), so every row is computed the same
    way whatever its position: a row's result does not depend on the vertex order.
    """
    m = np.asarray(m, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"motion must be (4, 4), got {m.shape}")
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (n, 3), got {p.shape}")
    cols = [p[:, 0] * m[j, 0] + p[:, 1] * m[j, 1] + p[:, 2] * m[j, 2] + m[j, 3]
            for j in range(3)]
    return np.stack(cols, axis=1)


def rotation_angle_deg(m: npt.ArrayLike) -> float:
    """The rotation angle of ``M[:3, :3]`` in degrees, in [0, 180]."""
    r = np.asarray(m, dtype=np.float64)[:3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))))


def motion_record(m: npt.ArrayLike, entropy: list[int]) -> dict[str, Any]:
    """The private manifest record of a motion: the 4x4 map, its entropy, angle and shift."""
    arr = np.asarray(m, dtype=np.float64)
    return {"matrix": [[float(u) for u in row] for row in arr], "entropy": list(entropy),
            "angle_deg": rotation_angle_deg(arr)}


def move(result: TransformResult, m: npt.ArrayLike, entropy: list[int]) -> TransformResult:
    """``result`` with its shape moved by ``M``: same faces, same maps and per-vertex extras.

    ``params['motion']`` gets :func:`motion_record` (the manifest's private per-shape part);
    where the recipe recorded a 4x4 ``transform`` (scaling, affine) the npz extra becomes that
    map composed with the motion (``M @ T``: the map from the null to the moved shape), while
    the recipe's own parameters (``s``, ``A``, ``c``) stay the canonical ones.
    """
    m = np.asarray(m, dtype=np.float64)
    extras = dict(result.extras)
    if "transform" in extras:
        extras["transform"] = m @ np.asarray(extras["transform"], dtype=np.float64)
    shape = Shape(apply_rigid(m, result.shape.vertices), result.shape.faces,
                  result.shape.shape_id)
    return TransformResult(shape, result.y_to_x, result.x_to_y,
                           {**result.params, "motion": motion_record(m, entropy)}, extras,
                           dict(result.qa))


def check_motion(null: NullContext, before: TransformResult, after: TransformResult,
                 m: npt.ArrayLike, shape_id: str) -> None:
    """The QA of the moved shape: a proper rigid map, applied exactly, nothing else changed.

    Raises
    ------
    QAError
        Check ``motion`` (not a rotation, positions off the map, faces or maps changed) or
        ``exactness`` (scaling/affine positions off their composed ``transform``).
    """
    m = np.asarray(m, dtype=np.float64)
    r = m[:3, :3]
    ortho = float(np.abs(r.T @ r - np.eye(3)).max())
    det = float(np.linalg.det(r))
    if not (ortho <= ORTHONORMAL_TOLERANCE and abs(det - 1.0) <= ORTHONORMAL_TOLERANCE
            and np.array_equal(m[3], [0.0, 0.0, 0.0, 1.0])):
        raise QAError(shape_id, "motion", f"not a proper rigid map (|R^T R - I| = {ortho:.2e}, "
                      f"det {det:.15f})")
    if not (np.array_equal(after.shape.faces, before.shape.faces)
            and np.array_equal(after.y_to_x, before.y_to_x)
            and np.array_equal(after.x_to_y, before.x_to_y)):
        raise QAError(shape_id, "motion", "the motion changed the faces or the ground truth")
    tol = AFFINE_TOLERANCE_L * null.L
    back = undo(m, after.shape.vertices)
    err = float(np.abs(back - before.shape.vertices).max()) if len(back) else 0.0
    if not err <= tol:
        raise QAError(shape_id, "motion", f"positions differ from the recorded motion by {err}")
    if "transform" in after.extras:
        t = np.asarray(after.extras["transform"], dtype=np.float64)
        y2x = after.y_to_x
        expect = apply_rigid(t, null.shape.vertices[y2x])
        err = float(np.abs(expect - after.shape.vertices).max())
        if not err <= tol:
            raise QAError(shape_id, "exactness",
                          f"positions differ from the composed recorded map by {err}")


def recorded_motion(params: dict[str, Any]) -> npt.NDArray[np.float64]:
    """(4, 4) float64 motion of a manifest's per-shape ``params`` (identity when none).

    The motion is private (it sits in ``params``, which the public bundle leaves out).
    """
    rec = params.get("motion")
    if rec is None:
        return np.eye(4)
    m = np.asarray(rec["matrix"], dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"params.motion.matrix must be 4x4, got {m.shape}")
    return m


def undo(m: npt.ArrayLike, points: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(n, 3) float64 ``R^T (p - t)``: moved positions back in the null's frame."""
    m = np.asarray(m, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    return (p - m[:3, 3]) @ m[:3, :3]
