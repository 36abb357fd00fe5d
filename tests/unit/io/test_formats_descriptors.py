"""Descriptor files of the description tracks: rows, deduplication, widths, located problems."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from evaluation.io.benchmark import Manifest
from evaluation.io.formats import read_bundle, write_bundle

MAN = Manifest.from_dict({
    "name": "t", "rho": 1.0,
    "shapes": [{"id": "m.null.0", "null": "m.null.0", "class": "null", "strength": 0,
                "n_vertices": 10},
               {"id": "m.noise.1", "null": "m.null.0", "class": "noise", "strength": 1,
                "n_vertices": 8}],
})


def npy(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


def make_zip(path: Path, track: str, files: dict[str, str | bytes]) -> Path:
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("manifest.json", json.dumps({"track": track, "method": "m",
                                                "index_base": 0}))
        for name, data in files.items():
            z.writestr(name, data)
    return path


def codes(bundle):
    return [(p.code, p.severity, p.shape_id, p.file, p.line, p.column) for p in bundle.problems]


@pytest.mark.parametrize("fmt", ["npy", "txt"])
def test_point_rows_follow_file_order_and_duplicates_drop(tmp_path: Path, fmt: str) -> None:
    pts = {"m.null.0": [4, 1, 4, 2], "m.noise.1": [0, 7]}
    desc = {"m.null.0": np.array([[0.5, 1.0], [1.5, 2.0], [9.0, 9.0], [3.0, 4.0]]),
            "m.noise.1": np.array([[1.0, 2.0], [3.0, 4.25]], dtype=np.float32)}
    p = write_bundle(tmp_path / "s.zip", "point-description", "m", points=pts,
                     descriptors=desc, descriptor_format=fmt)
    b = read_bundle(p, MAN)
    assert b.errors == []
    assert b.points["m.null.0"].tolist() == [4, 1, 2]
    # the repeated 4 (third row, [9, 9]) is dropped with its row; the first row is kept
    assert b.descriptors["m.null.0"].tolist() == [[0.5, 1.0], [1.5, 2.0], [3.0, 4.0]]
    assert b.descriptors["m.noise.1"].tolist() == [[1.0, 2.0], [3.0, 4.25]]
    assert b.n_duplicates["m.null.0"] == 1 and b.n_invalid_rows == {"m.null.0": 0,
                                                                    "m.noise.1": 0}


def test_region_rows_dedupe_with_their_regions(tmp_path: Path) -> None:
    regs = {"m.null.0": [[1, 2, 3], [3, 2, 1], [5]], "m.noise.1": [[0, 1]]}
    desc = {"m.null.0": np.arange(6.0).reshape(3, 2), "m.noise.1": np.ones((1, 2))}
    p = write_bundle(tmp_path / "s.zip", "region-description", "m", regions=regs,
                     descriptors=desc)
    b = read_bundle(p, MAN)
    assert b.errors == []
    assert len(b.regions["m.null.0"]) == 2
    assert b.descriptors["m.null.0"].tolist() == [[0.0, 1.0], [4.0, 5.0]]


def test_dense_rows_are_vertices(tmp_path: Path) -> None:
    desc = {"m.null.0": np.zeros((10, 3)), "m.noise.1": np.zeros((7, 3))}
    p = write_bundle(tmp_path / "s.zip", "dense-description", "m", descriptors=desc)
    got = codes(read_bundle(p, MAN))
    assert got == [("ROW_COUNT", "error", "m.noise.1", "m.noise.1.desc.npy", None, None)]


def test_every_descriptor_problem_located(tmp_path: Path) -> None:
    p = make_zip(tmp_path / "s.zip", "point-description", {
        "m.null.0.pts": "1 2 3\n",
        "m.noise.1.pts": "0 1\n",
        "m.null.0.desc.txt": "1 2\n3 x\n5 6 7\n",
        "m.noise.1.desc.npy": npy(np.zeros((3, 2))),
        "other.1.desc.npy": npy(np.zeros((1, 2))),
    })
    got = codes(read_bundle(p, MAN))
    assert ("NOT_A_NUMBER", "error", "m.null.0", "m.null.0.desc.txt", 2, 2) in got
    assert ("ROW_WIDTH", "error", "m.null.0", "m.null.0.desc.txt", 3, None) in got
    assert ("ROW_COUNT", "error", "m.noise.1", "m.noise.1.desc.npy", None, None) in got
    assert ("UNKNOWN_FILE", "warning", None, "other.1.desc.npy", None, None) in got


@pytest.mark.parametrize("arr, code", [
    (np.zeros((2, 2), dtype=np.int64), "BAD_DESCRIPTOR"),  # not float
    (np.zeros(2), "BAD_DESCRIPTOR"),  # 1-D
    (np.zeros((2, 0)), "BAD_DESCRIPTOR"),  # no column
    (np.array([{"a": 1}, {"b": 2}], dtype=object), "BAD_DESCRIPTOR"),  # pickled objects
])
def test_bad_npy_headers(tmp_path: Path, arr: np.ndarray, code: str) -> None:
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=True)
    p = make_zip(tmp_path / "s.zip", "point-description", {
        "m.null.0.pts": "1 2\n", "m.noise.1.pts": "0 1\n",
        "m.null.0.desc.npy": buf.getvalue(), "m.noise.1.desc.npy": npy(np.zeros((2, 2))),
    })
    got = codes(read_bundle(p, MAN))
    assert got == [(code, "error", "m.null.0", "m.null.0.desc.npy", None, None)]


def test_truncated_npy_and_missing_and_duplicate_files(tmp_path: Path) -> None:
    p = make_zip(tmp_path / "s.zip", "point-description", {
        "m.null.0.pts": "1 2\n", "m.noise.1.pts": "0 1\n",
        "m.null.0.desc.npy": npy(np.zeros((2, 2)))[:-8],
    })
    got = codes(read_bundle(p, MAN))
    assert ("BAD_DESCRIPTOR", "error", "m.null.0", "m.null.0.desc.npy", None, None) in got
    assert ("MISSING_DESCRIPTOR", "error", "m.noise.1", "m.noise.1.desc.npy", None,
            None) in got
    p2 = make_zip(tmp_path / "s2.zip", "point-description", {
        "m.null.0.pts": "1 2\n", "m.noise.1.pts": "0 1\n",
        "m.null.0.desc.npy": npy(np.zeros((2, 2))), "m.null.0.desc.txt": "0 0\n0 0\n",
        "m.noise.1.desc.npy": npy(np.zeros((2, 2))),
    })
    assert codes(read_bundle(p2, MAN)) == [("DUPLICATE_DESCRIPTOR", "error", "m.null.0",
                                            "m.null.0.desc.txt", None, None)]


def test_widths_must_agree_across_shapes(tmp_path: Path) -> None:
    p = write_bundle(tmp_path / "s.zip", "dense-description", "m",
                     descriptors={"m.null.0": np.zeros((10, 4)), "m.noise.1": np.zeros((8, 3))})
    got = codes(read_bundle(p, MAN))
    assert len(got) == 1 and got[0][0] == "DESCRIPTOR_WIDTH" and got[0][1] == "error"


def test_nan_rows_are_counted_warnings(tmp_path: Path) -> None:
    d = np.zeros((8, 2))
    d[5] = np.nan
    d[6, 0] = -np.inf
    p = write_bundle(tmp_path / "s.zip", "dense-description", "m",
                     descriptors={"m.null.0": np.zeros((10, 2)), "m.noise.1": d},
                     descriptor_format="txt")
    b = read_bundle(p, MAN)
    assert b.errors == []
    assert codes(b) == [("INVALID_ROWS", "warning", "m.noise.1", "m.noise.1.desc.txt", 6, None)]
    assert b.n_invalid_rows["m.noise.1"] == 2
    assert np.isnan(b.descriptors["m.noise.1"][5]).all()


def test_description_track_still_needs_its_detections(tmp_path: Path) -> None:
    p = make_zip(tmp_path / "s.zip", "point-description", {
        "m.null.0.pts": "1 2\n", "m.null.0.desc.npy": npy(np.zeros((2, 2))),
        "m.noise.1.desc.npy": npy(np.zeros((2, 2))),
    })
    got = codes(read_bundle(p, MAN))
    assert got == [("MISSING_SHAPE", "error", "m.noise.1", "m.noise.1.pts", None, None)]


def test_empty_detections_have_empty_descriptor_files(tmp_path: Path) -> None:
    p = make_zip(tmp_path / "s.zip", "point-description", {
        "m.null.0.pts": "1 2\n", "m.null.0.desc.npy": npy(np.zeros((2, 3))),
        "m.noise.1.pts": "", "m.noise.1.desc.txt": "",
    })
    b = read_bundle(p, MAN)
    assert b.errors == []
    assert b.descriptors["m.noise.1"].shape[0] == 0


def test_invalid_rows_are_located_by_file_row(tmp_path: Path) -> None:
    d = np.zeros((4, 2))
    d[2] = np.nan  # the third row of the file, a duplicate's row (dropped)
    d[3, 1] = np.inf
    p = write_bundle(tmp_path / "s.zip", "point-description", "m",
                     points={"m.null.0": [1, 2, 1, 3], "m.noise.1": [0]},
                     descriptors={"m.null.0": d, "m.noise.1": np.zeros((1, 2))})
    b = read_bundle(p, MAN)
    assert codes(b)[-1] == ("INVALID_ROWS", "warning", "m.null.0", "m.null.0.desc.npy", 3, None)
    assert b.n_invalid_rows["m.null.0"] == 1  # after dropping the duplicate's row
