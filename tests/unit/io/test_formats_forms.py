"""Every submission form (zip text/csv, directory, .npz, .h5) against the same expectations.

One builder writes the same content in each form; each case asserts the same Bundle contents
and the same located problems (code, severity, shape id, row), with the file named as the
form names it (``m.null.0.pts`` in a zip, the key ``m.null.0/points`` in .npz/.h5).
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from evaluation.io.benchmark import Manifest
from evaluation.io.formats import read_bundle

MAN = Manifest.from_dict({
    "name": "t", "rho": 1.0,
    "shapes": [{"id": "m.null.0", "null": "m.null.0", "class": "null", "strength": 0,
                "n_vertices": 10},
               {"id": "m.noise.1", "null": "m.null.0", "class": "noise", "strength": 1,
                "n_vertices": 8}],
})
FORMS = ["zip", "zip-csv", "dir", "npz", "h5"]
SUFFIX = {"points": ".pts", "regions": ".regions"}


def _tok(v: object) -> str:
    return repr(float(v)) if isinstance(v, float) else str(v)


def _npy(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    return buf.getvalue()


def build(form: str, path: Path, track: str, *, points=None, regions=None, descriptors=None,
          index_base: int = 0, extra: dict | None = None) -> Path:
    """The same submission in ``form``; points/regions may hold floats (written as such)."""
    man = {"track": track, "method": "m", "index_base": index_base}
    points, regions, descriptors = points or {}, regions or {}, descriptors or {}
    if form in ("npz", "h5"):
        arrays: dict[str, np.ndarray] = {}
        for sid, p in points.items():
            arrays[f"{sid}/points"] = np.asarray(p, dtype=None if p else np.int64)
        for sid, regs in regions.items():
            flat = [v for r in regs for v in r]
            arrays[f"{sid}/regions"] = np.asarray(flat, dtype=None if flat else np.int64)
            arrays[f"{sid}/regions_offsets"] = np.cumsum([0] + [len(r) for r in regs])
        for sid, d in descriptors.items():
            arrays[f"{sid}/descriptors"] = np.asarray(d)
        arrays.update(extra or {})
        out = path / f"s.{form}"
        if form == "npz":
            np.savez(out, manifest=np.asarray(json.dumps(man)), **arrays)
        else:
            import h5py

            with h5py.File(out, "w") as f:
                f["manifest"] = json.dumps(man)
                for k, a in arrays.items():
                    f[k] = a
        return out
    files: dict[str, bytes] = {"manifest.json": json.dumps(man).encode()}
    sep = "," if form == "zip-csv" else " "
    for sid, p in points.items():
        files[f"{sid}.pts"] = "".join(_tok(v) + "\n" for v in p).encode()
    for sid, regs in regions.items():
        files[f"{sid}.regions"] = "".join(sep.join(map(_tok, r)) + "\n" for r in regs).encode()
    for sid, d in descriptors.items():
        if form == "zip-csv":
            files[f"{sid}.desc.csv"] = "".join(
                ",".join(repr(float(v)) for v in row) + "\n" for row in np.asarray(d).tolist()
            ).encode()
        else:
            files[f"{sid}.desc.npy"] = _npy(np.asarray(d))
    for k, v in (extra or {}).items():
        files[k] = v
    if form == "dir":
        out = path / "sub"
        out.mkdir()
        for k, v in files.items():
            (out / k).write_bytes(v)
        return out
    out = path / "s.zip"
    with zipfile.ZipFile(out, "w") as z:
        for k, v in files.items():
            z.writestr(k, v)
    return out


def fname(form: str, sid: str, kind: str) -> str:
    if form in ("npz", "h5"):
        return f"{sid}/{kind}"
    if kind == "descriptors":
        return f"{sid}.desc.csv" if form == "zip-csv" else f"{sid}.desc.npy"
    return sid + SUFFIX[kind]


def located(bundle) -> set[tuple]:
    return {(p.code, p.severity, p.shape_id, p.file, p.line) for p in bundle.problems}


@pytest.fixture(params=FORMS)
def form(request) -> str:
    return request.param


def test_same_bundle_contents(tmp_path: Path, form: str) -> None:
    d0 = np.array([[0.5, 1.0], [1.5, 2.0], [9.0, 9.0], [3.0, 4.0]])
    b = read_bundle(build(form, tmp_path, "point-description",
                          points={"m.null.0": [4, 1, 4, 2], "m.noise.1": [0, 7]},
                          descriptors={"m.null.0": d0, "m.noise.1": np.ones((2, 2))}), MAN)
    assert b.problems == [] or {p.code for p in b.problems} == {"DUPLICATE_INDEX"}
    assert located(b) == {("DUPLICATE_INDEX", "warning", "m.null.0",
                           fname(form, "m.null.0", "points"), None)}
    assert (b.track, b.method, b.index_base) == ("point-description", "m", 0)
    assert b.points["m.null.0"].tolist() == [4, 1, 2]
    assert b.descriptors["m.null.0"].tolist() == [[0.5, 1.0], [1.5, 2.0], [3.0, 4.0]]
    assert b.n_duplicates == {"m.null.0": 1, "m.noise.1": 0}


def test_regions_contents(tmp_path: Path, form: str) -> None:
    b = read_bundle(build(form, tmp_path, "region-detection",
                          regions={"m.null.0": [[1, 2, 3], [4, 5], [3, 2, 1]],
                                   "m.noise.1": [[0, 7]]}), MAN)
    assert [r.tolist() for r in b.regions["m.null.0"]] == [[1, 2, 3], [4, 5]]
    assert located(b) == {("DUPLICATE_REGION", "warning", "m.null.0",
                           fname(form, "m.null.0", "regions"), None)}


def test_matlab_index_base_one(tmp_path: Path, form: str) -> None:
    b = read_bundle(build(form, tmp_path, "point-detection", index_base=1,
                          points={"m.null.0": [1, 10], "m.noise.1": [8, 0]}), MAN)
    assert b.points["m.null.0"].tolist() == [0, 9]
    assert located(b) == {("INDEX_OUT_OF_RANGE", "error", "m.noise.1",
                           fname(form, "m.noise.1", "points"), 2)}


def test_detection_problems_located_by_row(tmp_path: Path, form: str) -> None:
    b = read_bundle(build(form, tmp_path, "point-detection",
                          points={"m.null.0": [1, 2.5, 10, -1, 3]}), MAN)
    f = fname(form, "m.null.0", "points")
    assert located(b) >= {
        ("NOT_AN_INTEGER", "error", "m.null.0", f, 2),
        ("INDEX_OUT_OF_RANGE", "error", "m.null.0", f, 3),
        ("INDEX_OUT_OF_RANGE", "error", "m.null.0", f, 4),
        ("MISSING_SHAPE", "error", "m.noise.1", fname(form, "m.noise.1", "points"), None),
    }


def test_region_index_out_of_range_row(tmp_path: Path, form: str) -> None:
    b = read_bundle(build(form, tmp_path, "region-detection",
                          regions={"m.null.0": [[1, 2], [3, 11]], "m.noise.1": [[0]]}), MAN)
    assert located(b) == {("INDEX_OUT_OF_RANGE", "error", "m.null.0",
                           fname(form, "m.null.0", "regions"), 2)}


def test_empty_detections_warn(tmp_path: Path, form: str) -> None:
    b = read_bundle(build(form, tmp_path, "point-detection",
                          points={"m.null.0": [], "m.noise.1": [1]}), MAN)
    assert b.errors == []
    assert located(b) == {("EMPTY_FILE", "warning", "m.null.0",
                           fname(form, "m.null.0", "points"), None)}


def test_descriptor_rows_must_match_detections(tmp_path: Path, form: str) -> None:
    b = read_bundle(build(form, tmp_path, "point-description",
                          points={"m.null.0": [1, 2, 3], "m.noise.1": [0, 1]},
                          descriptors={"m.null.0": np.ones((2, 4)),
                                       "m.noise.1": np.ones((2, 4))}), MAN)
    assert located(b) == {("ROW_COUNT", "error", "m.null.0",
                           fname(form, "m.null.0", "descriptors"), None)}


def test_dimensions_agree_across_shapes(tmp_path: Path, form: str) -> None:
    b = read_bundle(build(form, tmp_path, "point-description",
                          points={"m.null.0": [1, 2], "m.noise.1": [0, 1], },
                          descriptors={"m.null.0": np.ones((2, 4)),
                                       "m.noise.1": np.ones((2, 3))}), MAN)
    assert len(b.errors) == 1 and b.errors[0].code == "DESCRIPTOR_WIDTH"
    assert b.errors[0].shape_id in ("m.null.0", "m.noise.1")
    assert b.errors[0].file == fname(form, b.errors[0].shape_id, "descriptors")


@pytest.mark.parametrize("track", ["point-description", "dense-description"])
def test_nan_inf_rows_counted_and_located(tmp_path: Path, form: str, track: str) -> None:
    d = np.zeros((8, 2))
    d[4, 1] = np.nan
    d[6, 0] = np.inf
    pts = {"m.null.0": list(range(10)), "m.noise.1": list(range(8))} \
        if track == "point-description" else None
    b = read_bundle(build(form, tmp_path, track, points=pts,
                          descriptors={"m.null.0": np.zeros((10, 2)), "m.noise.1": d}), MAN)
    assert located(b) == {("INVALID_ROWS", "warning", "m.noise.1",
                           fname(form, "m.noise.1", "descriptors"), 5)}
    assert b.n_invalid_rows == {"m.null.0": 0, "m.noise.1": 2}
    assert np.isnan(b.descriptors["m.noise.1"][4, 1])


def test_dense_row_count_is_vertices(tmp_path: Path, form: str) -> None:
    b = read_bundle(build(form, tmp_path, "dense-description",
                          descriptors={"m.null.0": np.zeros((10, 2)),
                                       "m.noise.1": np.zeros((9, 2))}), MAN)
    assert located(b) == {("ROW_COUNT", "error", "m.noise.1",
                           fname(form, "m.noise.1", "descriptors"), None)}


def test_missing_descriptor_and_extra_shape(tmp_path: Path, form: str) -> None:
    extra = ({"other.1/points": np.array([1])} if form in ("npz", "h5")
             else {"other.1.pts": b"1\n"})
    b = read_bundle(build(form, tmp_path, "point-description",
                          points={"m.null.0": [1], "m.noise.1": [1]},
                          descriptors={"m.null.0": np.ones((1, 2))}, extra=extra), MAN)
    other = "other.1/points" if form in ("npz", "h5") else "other.1.pts"
    missing = (fname(form, "m.noise.1", "descriptors") if form in ("npz", "h5")
               else "m.noise.1.desc.npy")
    assert located(b) == {("MISSING_DESCRIPTOR", "error", "m.noise.1", missing, None),
                          ("UNKNOWN_FILE", "warning", None, other, None)}


def test_unknown_track(tmp_path: Path, form: str) -> None:
    p = build(form, tmp_path, "points", points={"m.null.0": [1]})
    b = read_bundle(p, MAN)
    assert [(e.code, e.file) for e in b.errors] == [
        ("UNKNOWN_TRACK", "manifest" if form in ("npz", "h5") else "manifest.json")]


@pytest.mark.parametrize("single", ["npz", "h5"])
def test_single_files_are_recognised_by_content(tmp_path: Path, single: str) -> None:
    """Uploads are staged under any name: a .npz or .h5 renamed .zip reads the same."""
    p = build(single, tmp_path, "point-detection", points={"m.null.0": [1, 11],
                                                           "m.noise.1": [2]})
    staged = p.rename(tmp_path / "staged.zip")
    b = read_bundle(staged, MAN)
    assert b.points["m.noise.1"].tolist() == [2]
    assert located(b) == {("INDEX_OUT_OF_RANGE", "error", "m.null.0", "m.null.0/points", 2)}
