"""Property test: random corruptions of a valid bundle never raise; problems stay located."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from evaluation.io.benchmark import Manifest
from evaluation.io.formats import read_bundle

MAN = Manifest.from_dict({
    "name": "t", "rho": 1.0,
    "shapes": [{"id": "m.null.0", "null": "m.null.0", "class": "null", "strength": 0,
                "n_vertices": 30},
               {"id": "m.holes.1", "null": "m.null.0", "class": "holes", "strength": 1,
                "n_vertices": 25}],
})


def valid_members(track: str) -> dict[str, bytes]:
    suffix = ".pts" if track == "point-detection" else ".regions"
    sep = " " if suffix == ".pts" else "\n"
    return {
        "manifest.json": json.dumps({"track": track, "method": "m", "index_base": 0}).encode(),
        f"m.null.0{suffix}": sep.join(str(i) for i in range(0, 30, 3)).encode(),
        f"m.holes.1{suffix}": sep.join(str(i) for i in range(0, 25, 4)).encode(),
    }


corruption = st.one_of(
    st.tuples(st.just("replace_bytes"), st.integers(0, 10_000), st.binary(min_size=1,
                                                                           max_size=8)),
    st.tuples(st.just("truncate"), st.integers(0, 10_000), st.just(b"")),
    st.tuples(st.just("insert_text"), st.integers(0, 10_000),
              st.sampled_from([b"-1", b"1e400", b"nan", b"\x00", b"\xff\xfe", b"99999999999999999999999",
                               b"#", b"\n\n", b"3.5", b" , ", b"{", b"\"track\": 5"])),
    st.tuples(st.just("drop_member"), st.integers(0, 2), st.just(b"")),
    st.tuples(st.just("rename_member"), st.integers(0, 2),
              st.sampled_from([b"../x.pts", b"/abs", b"a/b.pts", b"M.NULL.0.PTS", b"x.zip"])),
)


def apply(members: dict[str, bytes], ops: list[tuple[str, int, bytes]]) -> dict[str, bytes]:
    names = list(members)
    out = dict(members)
    for kind, pos, payload in ops:
        name = names[pos % len(names)]
        if name not in out:
            continue
        data = out[name]
        if kind == "replace_bytes" and data:
            i = pos % len(data)
            out[name] = data[:i] + payload + data[i + len(payload):]
        elif kind == "truncate":
            out[name] = data[: pos % (len(data) + 1)]
        elif kind == "insert_text":
            i = pos % (len(data) + 1)
            out[name] = data[:i] + payload + data[i:]
        elif kind == "drop_member":
            del out[name]
        elif kind == "rename_member":
            out[payload.decode()] = out.pop(name)
    return out


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                   HealthCheck.function_scoped_fixture])
# found by this test: a damaged central directory gave a member an empty name, and
# zipfile's own ZipInfo.is_dir() raised IndexError on it
@example(track="region-detection", ops=[("truncate", 0, b""), ("rename_member", 2, b"../x.pts")],
         as_bytes_damage=3)
@given(track=st.sampled_from(["point-detection", "region-detection"]),
       ops=st.lists(corruption, min_size=1, max_size=4), as_bytes_damage=st.integers(0, 3))
def test_random_corruptions_never_raise(tmp_path_factory, track, ops, as_bytes_damage) -> None:
    members = apply(valid_members(track), ops)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
    raw = buf.getvalue()
    if as_bytes_damage:  # also damage the archive itself
        i = (len(raw) * as_bytes_damage) // 4
        raw = raw[:i] + b"\x00\x13\x37" + raw[i + 3:]
    path = tmp_path_factory.mktemp("fuzz") / "s.zip"
    path.write_bytes(raw)
    bundle = read_bundle(path, MAN)  # must not raise
    for p in bundle.problems:
        assert p.code and p.message and p.severity in {"error", "warning"}
        assert p.file is not None  # every problem names a file
    if not bundle.errors:
        for pts in bundle.points.values():
            assert pts.dtype == np.int64 and (pts >= 0).all()


def _valid_single_file(kind: str) -> bytes:
    """A valid .npz (point-description) or a dense-description zip, as bytes."""
    buf = io.BytesIO()
    if kind == "npz":
        np.savez(buf, manifest=np.asarray(json.dumps({"track": "point-description",
                                                      "method": "m", "index_base": 0})),
                 **{"m.null.0/points": np.arange(0, 30, 3), "m.null.0/descriptors":
                    np.ones((10, 3)), "m.holes.1/points": np.arange(0, 25, 4),
                    "m.holes.1/descriptors": np.ones((7, 3))})
    else:
        with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as z:
            z.writestr("manifest.json", json.dumps({"track": "dense-description",
                                                    "method": "m", "index_base": 0}))
            for sid, n in (("m.null.0", 30), ("m.holes.1", 25)):
                b = io.BytesIO()
                np.save(b, np.ones((n, 3)))
                z.writestr(f"{sid}.desc.npy", b.getvalue())
    return buf.getvalue()


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                   HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(["npz", "dense-zip"]),
       damage=st.lists(st.tuples(st.floats(0, 1), st.binary(min_size=1, max_size=6)),
                       min_size=1, max_size=4),
       cut=st.one_of(st.none(), st.floats(0, 1)))
def test_random_damage_of_npz_and_dense_never_raises(tmp_path_factory, kind, damage,
                                                     cut) -> None:
    raw = bytearray(_valid_single_file(kind))
    for where, payload in damage:
        i = int(where * (len(raw) - 1))
        raw[i:i + len(payload)] = payload
    if cut is not None:
        raw = raw[: int(cut * len(raw))]
    path = tmp_path_factory.mktemp("fuzz") / ("s.npz" if kind == "npz" else "s.zip")
    path.write_bytes(bytes(raw))
    bundle = read_bundle(path, MAN)  # must not raise
    for p in bundle.problems:
        assert p.code and p.message and p.severity in {"error", "warning"}
        assert p.file is not None
    if not bundle.errors:
        for sid in bundle.descriptors:
            assert bundle.descriptors[sid].ndim == 2
