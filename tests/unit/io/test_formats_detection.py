"""Submission bundles for the detection tracks: every problem located (file, line, column)."""

from __future__ import annotations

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


def make_zip(path: Path, files: dict[str, str | bytes], manifest: object | None = None) -> Path:
    with zipfile.ZipFile(path, "w") as z:
        if manifest is not None:
            z.writestr("manifest.json", manifest if isinstance(manifest, str | bytes)
                       else json.dumps(manifest))
        for name, data in files.items():
            z.writestr(name, data)
    return path


OK_MAN = {"track": "point-detection", "method": "m", "index_base": 0}


def codes(bundle):
    return [(p.code, p.severity, p.shape_id, p.file, p.line, p.column) for p in bundle.problems]


def test_valid_bundle_roundtrip(tmp_path: Path) -> None:
    p = write_bundle(tmp_path / "s.zip", "point-detection", "m",
                     points={"m.null.0": [1, 2, 3], "m.noise.1": np.array([7, 0])})
    b = read_bundle(p, MAN)
    assert b.problems == []
    assert b.points["m.null.0"].tolist() == [1, 2, 3]
    assert b.points["m.noise.1"].tolist() == [7, 0]


def test_one_based_index_base(tmp_path: Path) -> None:
    p = make_zip(tmp_path / "s.zip", {"m.null.0.pts": "1 2\n10\n", "m.noise.1.pts": "8"},
                 {**OK_MAN, "index_base": 1})
    b = read_bundle(p, MAN)
    assert b.errors == []
    assert b.points["m.null.0"].tolist() == [0, 1, 9]
    assert b.points["m.noise.1"].tolist() == [7]
    # 0 is out of range in 1-based files
    p2 = make_zip(tmp_path / "s2.zip", {"m.null.0.pts": "0 1", "m.noise.1.pts": "1"},
                  {**OK_MAN, "index_base": 1})
    assert codes(read_bundle(p2, MAN))[0][:6] == ("INDEX_OUT_OF_RANGE", "error", "m.null.0",
                                                  "m.null.0.pts", 1, 1)


def test_every_problem_located(tmp_path: Path) -> None:
    p = make_zip(tmp_path / "s.zip", {
        "m.null.0.pts": "1 2 x\n3 10\n# comment 99\n4 4 2.0 2.5\n",
        "extra.txt": "hi",
    }, OK_MAN)
    got = codes(read_bundle(p, MAN))
    assert ("NOT_AN_INTEGER", "error", "m.null.0", "m.null.0.pts", 1, 3) in got
    assert ("INDEX_OUT_OF_RANGE", "error", "m.null.0", "m.null.0.pts", 2, 2) in got
    assert ("NOT_AN_INTEGER", "error", "m.null.0", "m.null.0.pts", 4, 4) in got  # 2.5
    assert ("MISSING_SHAPE", "error", "m.noise.1", "m.noise.1.pts", None, None) in got
    assert ("UNKNOWN_FILE", "warning", None, "extra.txt", None, None) in got
    assert ("FLOAT_INDEX", "warning", "m.null.0", "m.null.0.pts", None, None) in got
    assert ("DUPLICATE_INDEX", "warning", "m.null.0", "m.null.0.pts", None, None) in got


@pytest.mark.parametrize("manifest, code", [
    (None, "MISSING_MANIFEST"),
    ("{not json", "BAD_MANIFEST"),
    ({"track": "points", "index_base": 0}, "UNKNOWN_TRACK"),
    ({"track": "point-detection", "index_base": 2}, "BAD_INDEX_BASE"),
])
def test_manifest_problems(tmp_path: Path, manifest: object, code: str) -> None:
    p = make_zip(tmp_path / "s.zip", {"m.null.0.pts": "1"}, manifest)
    b = read_bundle(p, MAN)
    assert b.errors[0].code == code and b.errors[0].file == "manifest.json"


def test_regions_one_per_line(tmp_path: Path) -> None:
    p = make_zip(tmp_path / "s.zip", {"m.null.0.regions": "1 2 3\n\n4 5\n3 2 1\n",
                                      "m.noise.1.regions": "0 1 9\n"},
                 {**OK_MAN, "track": "region-detection"})
    b = read_bundle(p, MAN)
    assert [r.tolist() for r in b.regions["m.null.0"]] == [[1, 2, 3], [4, 5]]
    got = codes(b)
    assert ("DUPLICATE_REGION", "warning", "m.null.0", "m.null.0.regions", None, None) in got
    assert ("INDEX_OUT_OF_RANGE", "error", "m.noise.1", "m.noise.1.regions", 1, 3) in got


def test_empty_file_is_a_warning(tmp_path: Path) -> None:
    p = make_zip(tmp_path / "s.zip", {"m.null.0.pts": "", "m.noise.1.pts": "1"}, OK_MAN)
    b = read_bundle(p, MAN)
    assert b.errors == []
    assert b.warnings[0].code == "EMPTY_FILE" and b.warnings[0].shape_id == "m.null.0"


@pytest.mark.parametrize("name", ["../m.null.0.pts", "/abs.pts", "dir/m.null.0.pts",
                                  "a\\b.pts"])
def test_unsafe_member_names(tmp_path: Path, name: str) -> None:
    p = make_zip(tmp_path / "s.zip", {name: "1", "m.noise.1.pts": "1"}, OK_MAN)
    got = codes(read_bundle(p, MAN))
    assert ("UNSAFE_MEMBER", "error", None, name, None, None) in got


def test_not_a_zip(tmp_path: Path) -> None:
    p = tmp_path / "s.zip"
    p.write_bytes(b"hello")
    assert read_bundle(p, MAN).errors[0].code == "BAD_ARCHIVE"


def test_directory_bundle(tmp_path: Path) -> None:
    d = tmp_path / "sub"
    d.mkdir()
    (d / "manifest.json").write_text(json.dumps(OK_MAN))
    (d / "m.null.0.pts").write_text("1 2")
    (d / "m.noise.1.pts").write_text("3")
    b = read_bundle(d, MAN)
    assert b.errors == [] and b.points["m.noise.1"].tolist() == [3]
