"""The streaming index parser against the whole-file reference rules it replaced.

The reference (below) reads the whole text: lines as ``str.splitlines`` counts them, '#'
comments, commas as blanks, tokens as ``str.split``, integers or float-written integers,
problems in file order up to a budget.  The streaming parser must give the same problems,
rows, kept rows and deduplicated detections for any text, cut into chunks anywhere at line
ends, through its vectorised path and its reference path alike.
"""

from __future__ import annotations

import io
import re

import numpy as np
import pytest

from evaluation.io.index_text import line_chunks, scan_indices

_INT = re.compile(r"^[+-]?\d+$")


def _tokens(text: str):  # type: ignore[no-untyped-def]
    for ln, line in enumerate(text.splitlines(), start=1):
        for col, tok in enumerate(line.split("#", 1)[0].replace(",", " ").split(), start=1):
            yield ln, col, tok


def _value(tok: str) -> tuple[int | None, bool]:
    if _INT.match(tok):
        return int(tok), False
    try:
        v = float(tok)
    except ValueError:
        return None, False
    if np.isfinite(v) and v == int(v):
        return int(v), True
    return None, False


def reference(text: str, nv: int, base: int, budget: int, regions: bool) -> tuple:
    problems, lines, floats = [], {}, 0
    for ln, col, tok in _tokens(text):
        val, was_float = _value(tok)
        if (val is None or not 0 <= val - base < nv) and len(problems) >= budget:
            continue
        if val is None:
            problems.append(("NOT_AN_INTEGER", ln, col))
            continue
        floats += was_float
        if not 0 <= val - base < nv:
            problems.append(("INDEX_OUT_OF_RANGE", ln, col))
            continue
        lines.setdefault(ln, []).append(val - base)
    ordered = [v for _, v in sorted(lines.items())]
    if regions:
        n_rows = len({ln for ln, _, _ in _tokens(text)})
        seen, keep, kept, dup_v = set(), [], [], 0
        for i, r in enumerate(ordered):
            arr = np.asarray(r, dtype=np.int64)
            _, first = np.unique(arr, return_index=True)
            dup_v += len(arr) - len(first)
            arr = arr[np.sort(first)]
            key = np.sort(arr).tobytes()
            if key not in seen:
                seen.add(key)
                keep.append(i)
                kept.append(arr.tolist())
        return problems, floats, n_rows, keep, kept, len(ordered) - len(kept), dup_v
    arr = np.asarray([i for r in ordered for i in r], dtype=np.int64)
    _, first = np.unique(arr, return_index=True)
    k = np.sort(first)
    return (problems, floats, sum(1 for _ in _tokens(text)), k.tolist(), arr[k].tolist(),
            len(arr) - len(k), 0)


def streamed(text: str, nv: int, base: int, budget: int, regions: bool, chunk: int) -> tuple:
    r = scan_indices(line_chunks(io.BytesIO(text.encode()).read, 10**9, chunk), "f", "s",
                     nv, base, budget, regions)
    probs = [(p.code, p.line, p.column) for p in r.problems]
    assert r.kept_rows is not None
    if regions:
        assert r.regions is not None
        return (probs, r.n_floats, r.n_rows, r.kept_rows.tolist(),
                [x.tolist() for x in r.regions], r.n_duplicates, r.n_duplicate_vertices)
    assert r.points is not None
    return (probs, r.n_floats, r.n_rows, r.kept_rows.tolist(), r.points.tolist(),
            r.n_duplicates, 0)


ATOMS = ["0", "1", "5", "12", "-0", "+3", "-4", "9999", "1.0", "2e0", "nan", "abc", "#c 7",
         "# x\n", " ", "  ", "\t", ",", "\n", "\n", "\n", "\r\n", "\r", "\x0b", "\x85",
         "\u2028", "é", "１", "٣", "0" * 22 + "7", "1" * 22, "+", "-", "5-", "--5", "1_0",
         "\x1f", "\x1c", "\x00", " # 3 4\n", "8", "7", "3 3 3"]


@pytest.mark.parametrize("seed", range(4))
def test_any_text_gives_the_reference_results(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(400):
        text = "".join(ATOMS[j] for j in rng.integers(0, len(ATOMS), rng.integers(0, 60)))
        nv, base = int(rng.integers(1, 15)), int(rng.integers(0, 2))
        budget = int(rng.integers(0, 6)) if rng.random() < 0.3 else 1000
        for regions in (False, True):
            want = reference(text, nv, base, budget, regions)
            for chunk in (1, 3, 1000):
                assert streamed(text, nv, base, budget, regions, chunk) == want, (
                    text, nv, base, budget, regions, chunk)


@pytest.mark.parametrize("seed", range(3))
def test_long_integer_files_give_the_reference_results(seed: int) -> None:
    """The vectorised path: integers and blanks only, some out of range or past int64."""
    rng = np.random.default_rng(100 + seed)
    for _ in range(40):
        nv, n = int(rng.integers(5, 3000)), int(rng.integers(0, 3000))
        vals = rng.integers(-2, nv + 3, n)
        seps = rng.choice(["\n", " ", "\t", "\r\n", "  \n"], n)
        text = "".join(f"{v if v >= 0 else 10 ** int(rng.integers(1, 25))}{sp}"
                       for v, sp in zip(vals, seps, strict=True))
        for regions in (False, True):
            want = reference(text, nv, 0, 1000, regions)
            for chunk in (7, 100, 10**6):
                assert streamed(text, nv, 0, 1000, regions, chunk) == want


def test_not_utf8_is_reported_at_its_position_in_the_whole_file() -> None:
    text = b"1\n2\n" * 10 + b"\xff\n"
    r = scan_indices(line_chunks(io.BytesIO(text).read, 10**9, 4), "f", "s", 5, 0, 1000,
                     False)
    try:
        text.decode("utf-8")
    except UnicodeDecodeError as exc:
        assert r.not_text == str(exc)
    assert r.problems == []
