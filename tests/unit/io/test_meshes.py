"""Mesh reading: the vectorised OFF reader is bitwise identical to trimesh's loader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from evaluation.io.meshes import load_mesh, read_plain_off, write_off
from tests.conftest import TOSCA_DIR, grid_mesh


def trimesh_load(path: Path) -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.load(path, process=False, maintain_order=True, force="mesh",
                     skip_materials=True)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def assert_bitwise(a: np.ndarray, b: np.ndarray) -> None:
    assert a.shape == b.shape and a.dtype == b.dtype
    assert np.array_equal(a.view(np.uint8), b.view(np.uint8))


def test_written_off_reads_back_bitwise(tmp_path: Path) -> None:
    g = grid_mesh(15)
    r = np.random.default_rng(0)
    scale = 10.0 ** r.integers(-9, 4, (len(g.vertices), 1))  # many magnitudes
    v = g.vertices + r.normal(scale=1e-3, size=g.vertices.shape) * scale
    write_off(tmp_path / "g.off", v, g.faces)
    plain = read_plain_off(tmp_path / "g.off")
    assert plain is not None
    tv, tf = trimesh_load(tmp_path / "g.off")
    assert_bitwise(plain[0], tv)
    assert_bitwise(plain[0], v)  # 17 digits round-trip exactly
    assert np.array_equal(plain[1], tf) and plain[1].dtype == np.int64


@pytest.mark.tosca
@pytest.mark.parametrize("name", ["michael0", "cat0"])
def test_tosca_meshes_read_bitwise_like_trimesh(name: str) -> None:
    path = TOSCA_DIR / f"{name}.off"
    s = load_mesh(path)
    tv, tf = trimesh_load(path)
    assert_bitwise(s.vertices, tv)
    assert np.array_equal(s.faces, tf)


@pytest.mark.parametrize("text", [
    "OFF\n# a comment\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",  # comment
    "OFF\n4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n",  # a quad
    "COFF\n3 1 0\n0 0 0 1 1 1 1\n1 0 0 1 1 1 1\n0 1 0 1 1 1 1\n3 0 1 2\n",  # colours
    "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2 255 0 0\n",  # a face colour
])
def test_other_off_forms_fall_back_to_trimesh(tmp_path: Path, text: str) -> None:
    p = tmp_path / "m.off"
    p.write_text(text)
    assert read_plain_off(p) is None
    s = load_mesh(p)
    tv, tf = trimesh_load(p)
    assert_bitwise(s.vertices, tv)
    assert np.array_equal(s.faces, tf)


def test_truncated_off_is_refused_with_the_file_name(tmp_path: Path) -> None:
    p = tmp_path / "broken.off"
    p.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n")
    with pytest.raises(ValueError, match="broken.off"):
        load_mesh(p)
