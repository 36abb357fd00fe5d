"""Mesh files: OFF, PLY and OBJ through trimesh, never merging or reordering vertices."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from evaluation.types import Shape

SUPPORTED_SUFFIXES = (".off", ".ply", ".obj")


def load_mesh(path: str | os.PathLike[str], shape_id: str | None = None) -> Shape:
    """Load a triangle mesh with its vertex order kept exactly.

    Parameters
    ----------
    path : path-like
        An ``.off``, ``.ply`` or ``.obj`` file.
    shape_id : str, optional
        Recorded on the returned :class:`Shape`.

    Returns
    -------
    Shape
        ``vertices`` (V, 3) float64 in file order, ``faces`` (F, 3) int64.

    Raises
    ------
    ValueError
        If the file cannot be read as a triangle mesh; the message names the file.
    """
    import trimesh

    p = Path(path)
    if p.suffix.lower() not in SUPPORTED_SUFFIXES:
        raise ValueError(f"{p}: unsupported mesh format {p.suffix!r}; use OFF, PLY or OBJ")
    try:
        mesh = trimesh.load(
            p, process=False, maintain_order=True, force="mesh", skip_materials=True
        )
    except Exception as exc:  # trimesh raises many exception types on broken files
        raise ValueError(f"{p}: cannot read mesh: {exc}") from exc
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    try:
        return Shape(vertices, faces, shape_id=shape_id)
    except ValueError as exc:
        raise ValueError(f"{p}: {exc}") from exc


def write_off(path: str | os.PathLike[str], vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write an OFF file with 17 significant digits, so positions round-trip exactly.

    Parameters
    ----------
    path : path-like
    vertices : (V, 3) float64
    faces : (F, 3) int64
    """
    shape = Shape(vertices, faces)
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    with open(tmp, "w", encoding="ascii", newline="\n") as fh:
        fh.write(f"OFF\n{shape.n_vertices} {shape.n_faces} 0\n")
        if shape.n_vertices:
            np.savetxt(fh, shape.vertices, fmt="%.17g")
        if shape.n_faces:
            np.savetxt(fh, np.column_stack([np.full(shape.n_faces, 3), shape.faces]), fmt="%d")
    os.replace(tmp, p)
