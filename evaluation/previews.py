"""Headless preview images of shapes: a numpy z-buffer splatting renderer, no display, no GL.

Each face is sampled on a barycentric grid fine enough for its projected size; samples are
depth-sorted per pixel (nearest wins) and flat shaded by the face normal.  The camera looks
along +y at the figure (the built-in and TOSCA humans face -y, z is up).  Output PNGs are
byte-deterministic.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from evaluation.types import Shape

#: Light direction (towards the light), camera at -y: from the front, above, left.
LIGHT = np.array([-0.35, -0.8, 0.5]) / np.linalg.norm([-0.35, -0.8, 0.5])
FRONT_RGB = np.array([150.0, 180.0, 215.0])
BACK_RGB = np.array([220.0, 120.0, 80.0])  # inside of a cut or hole
BACKGROUND = 255
#: Fraction of the image the shape's bounding box fills.
FILL = 0.92


def _bary_grid(g: int) -> npt.NDArray[np.float64]:
    """Barycentric sample points: the centroid for g = 0, else the order-g triangular grid."""
    if g == 0:
        return np.full((1, 3), 1.0 / 3.0)
    i, j = np.meshgrid(np.arange(g + 1), np.arange(g + 1), indexing="ij")
    ok = i + j <= g
    a, b = i[ok] / g, j[ok] / g
    return np.column_stack([1.0 - a - b, a, b])


def render(shape: Shape, size: int = 256) -> npt.NDArray[np.uint8]:
    """Render ``shape`` to a (size, size, 3) uint8 RGB image.

    Parameters
    ----------
    shape : Shape
    size : int
        Image width and height in pixels.
    """
    img = np.full((size, size, 3), BACKGROUND, dtype=np.uint8)
    v, f = shape.vertices, shape.faces
    if len(f) == 0:
        return img
    lo, hi = v.min(axis=0), v.max(axis=0)
    extent = max(hi[0] - lo[0], hi[2] - lo[2], 1e-12)
    scale = FILL * size / extent
    mid = 0.5 * (lo + hi)
    px = (v[:, 0] - mid[0]) * scale + size / 2.0     # image column
    py = (mid[2] - v[:, 2]) * scale + size / 2.0     # image row (z up)
    scr = np.column_stack([px, py])
    depth = v[:, 1]                                   # smaller y is nearer the camera
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    nn = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, nn, out=np.zeros_like(n), where=nn > 0)
    front = n[:, 1] <= 0
    shade = 0.3 + 0.7 * np.abs(n @ LIGHT)
    rgb = np.where(front[:, None], FRONT_RGB, BACK_RGB) * shade[:, None]
    corners = scr[f]                                  # (F, 3, 2)
    edge = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2).max(axis=1)
    g = np.clip(np.ceil(edge * 1.5 - 0.5), 0, 200).astype(np.int64)
    pix_all, dep_all, face_all = [], [], []
    for level in np.unique(g):
        sel = np.flatnonzero(g == level)
        b = _bary_grid(int(level))                    # (m, 3)
        pts = np.einsum("mk,fkd->fmd", b, corners[sel])
        dep = b @ depth[f[sel]].T                     # (m, F_sel)
        col = np.floor(pts[..., 0]).astype(np.int64).ravel()
        row = np.floor(pts[..., 1]).astype(np.int64).ravel()
        ok = (col >= 0) & (col < size) & (row >= 0) & (row < size)
        pix_all.append((row * size + col)[ok])
        dep_all.append(dep.T.ravel()[ok])
        face_all.append(np.repeat(sel, len(b))[ok])
    pix, dep, face = (np.concatenate(a) for a in (pix_all, dep_all, face_all))
    order = np.lexsort((face, dep, pix))
    first = np.r_[True, pix[order][1:] != pix[order][:-1]]
    win = order[first]
    flat = img.reshape(-1, 3)
    flat[pix[win]] = np.clip(np.rint(rgb[face[win]]), 0, 255).astype(np.uint8)
    return img


def write_preview(shape: Shape, path: str | os.PathLike[str], size: int = 256) -> Path:
    """Render ``shape`` and save it as a PNG at ``path``."""
    from PIL import Image

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(render(shape, size), mode="RGB").save(p, format="PNG", optimize=True)
    return p


def contact_sheet(paths: Sequence[str | os.PathLike[str]], out: str | os.PathLike[str], *,
                  labels: Sequence[str] | None = None, columns: int = 8, thumb: int = 128,
                  palette: bool = True) -> Path:
    """Tile preview PNGs into one labelled sheet (a palette PNG keeps it small).

    Parameters
    ----------
    paths : sequence of path-like
        Preview images, in reading order.
    out : path-like
        The sheet's PNG path.
    labels : sequence of str, optional
        A caption under each tile (e.g. the shape id).
    columns, thumb : int
        Tiles per row and tile size in pixels.
    """
    from PIL import Image, ImageDraw

    if not paths:
        raise ValueError("contact_sheet needs at least one image")
    label_h = 12 if labels else 0
    rows = -(-len(paths) // columns)
    sheet = Image.new("RGB", (columns * thumb, rows * (thumb + label_h)), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for i, path in enumerate(paths):
        with Image.open(path) as im:
            tile = im.convert("RGB").resize((thumb, thumb), Image.Resampling.LANCZOS)
        x, y = (i % columns) * thumb, (i // columns) * (thumb + label_h)
        sheet.paste(tile, (x, y))
        if labels:
            draw.text((x + 2, y + thumb), str(labels[i])[:24], fill=(40, 40, 40))
    if palette:
        sheet = sheet.quantize(colors=128, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    p = Path(out)
    p.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(p, format="PNG", optimize=True)
    return p
