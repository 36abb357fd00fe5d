"""Descriptor files of a submission bundle (contract.md): ``<shape_id>.desc.npy`` / ``.desc.txt``.

One float row per detection in file order (points or regions, *before* duplicates are
dropped) or per vertex (dense).  ``.npy`` headers are read and checked (float dtype, 2-D,
row count, byte size) before the data, which is loaded with ``allow_pickle=False``.
``.txt`` files hold one whitespace-separated row per line (blank lines and ``#`` comments
skipped).  Rows with NaN or inf are a warning (they score as failures, protocol.md section
4), everything else is a located error.
"""

from __future__ import annotations

import io
from collections import Counter

import numpy as np
import numpy.typing as npt

from evaluation.errors import Problem

NPY, TXT = ".desc.npy", ".desc.txt"
DescArray = npt.NDArray[np.floating]


def _npy_header(raw: bytes) -> tuple[tuple[int, ...], bool, np.dtype, int]:
    bio = io.BytesIO(raw)
    version = np.lib.format.read_magic(bio)
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(bio)
    elif version == (2, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(bio)
    else:
        raise ValueError(f"unsupported .npy format version {version}")
    return shape, fortran, dtype, bio.tell()


def read_npy(raw: bytes, file: str, shape_id: str, expected_rows: int | None,
             problems: list[Problem]) -> DescArray | None:
    """Parse a ``.desc.npy`` member; ``None`` (and located problems) when unusable."""

    def bad(code: str, msg: str) -> None:
        problems.append(Problem(code, msg, shape_id=shape_id, file=file))

    try:
        shape, fortran, dtype, offset = _npy_header(raw)
    except (ValueError, OSError, SyntaxError) as exc:
        bad("BAD_DESCRIPTOR", f"not a readable .npy file: {exc}")
        return None
    if dtype.kind != "f" or dtype.fields is not None:
        bad("BAD_DESCRIPTOR", f"dtype {dtype} is not a float type (use float32 or float64)")
        return None
    if len(shape) != 2:
        bad("BAD_DESCRIPTOR", f"must be 2-D (rows x dimensions), got shape {shape}")
        return None
    if shape[1] < 1:
        bad("BAD_DESCRIPTOR", f"has {shape[1]} columns; descriptors need at least one")
        return None
    if expected_rows is not None and shape[0] != expected_rows:
        bad("ROW_COUNT", f"has {shape[0]} rows, expected {expected_rows}")
        return None
    if len(raw) - offset != shape[0] * shape[1] * dtype.itemsize:
        bad("BAD_DESCRIPTOR", f"holds {len(raw) - offset} data bytes, the header {shape} "
            f"{dtype} needs {shape[0] * shape[1] * dtype.itemsize}")
        return None
    try:
        arr = np.load(io.BytesIO(raw), allow_pickle=False)
    except (ValueError, OSError) as exc:
        bad("BAD_DESCRIPTOR", f"cannot be read: {exc}")
        return None
    return _normalise(arr)


def _normalise(arr: np.ndarray) -> DescArray:
    """Native byte order, C order, float32 or float64 (float16 widened, long double narrowed)."""
    if arr.dtype.itemsize < 4:
        arr = arr.astype(np.float32)
    elif arr.dtype.itemsize > 8:
        arr = arr.astype(np.float64)
    return np.ascontiguousarray(arr, dtype=arr.dtype.newbyteorder("="))


def read_txt(raw: bytes, file: str, shape_id: str, expected_rows: int | None,
             problems: list[Problem]) -> DescArray | None:
    """Parse a ``.desc.txt`` member (one row per non-blank line)."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        problems.append(Problem("NOT_TEXT", f"not UTF-8/ASCII text: {exc}", shape_id=shape_id,
                                file=file))
        return None
    lines: list[int] = []
    tokens: list[list[str]] = []
    for ln, line in enumerate(text.splitlines(), start=1):
        toks = line.split("#", 1)[0].split()
        if toks:
            lines.append(ln)
            tokens.append(toks)
    n_before = len(problems)
    widths = Counter(len(t) for t in tokens)
    width = widths.most_common(1)[0][0] if widths else 0
    for ln, toks in zip(lines, tokens, strict=True):
        if len(toks) != width:
            problems.append(Problem("ROW_WIDTH", f"{len(toks)} values, the other rows have "
                                    f"{width}", shape_id=shape_id, file=file, line=ln))
    flat = [t for toks in tokens for t in toks]
    try:
        values = np.array(flat, dtype=np.float64)
    except ValueError:
        values = None
        for ln, toks in zip(lines, tokens, strict=True):
            for col, tok in enumerate(toks, start=1):
                try:
                    float(tok)
                except ValueError:
                    problems.append(Problem("NOT_A_NUMBER", f"{tok!r} is not a number",
                                            shape_id=shape_id, file=file, line=ln,
                                            column=col))
    if expected_rows is not None and len(lines) != expected_rows:
        problems.append(Problem("ROW_COUNT", f"has {len(lines)} rows, expected "
                                f"{expected_rows}", shape_id=shape_id, file=file))
    if len(problems) > n_before or values is None:
        return None
    if width == 0:
        return np.zeros((0, 0))
    return values.reshape(len(lines), width)


def check_rows(arr: DescArray, file: str, shape_id: str, problems: list[Problem]) -> int:
    """Warn about rows with NaN or inf (located by 1-based data row); returns their number."""
    bad = ~np.isfinite(arr).all(axis=1)
    n_bad = int(bad.sum())
    if n_bad:
        first = int(np.argmax(bad))
        problems.append(Problem(
            "INVALID_ROWS", f"{n_bad} descriptor rows contain NaN or inf (first: row "
            f"{first + 1}); they are scored as failures", severity="warning",
            shape_id=shape_id, file=file, line=first + 1))
    return n_bad


def check_widths(widths: dict[str, tuple[str, int]], problems: list[Problem]) -> None:
    """One descriptor width across all shapes: report the shapes off the most common one."""
    if not widths:
        return
    common = Counter(w for _, w in widths.values()).most_common(1)[0][0]
    for sid, (file, w) in widths.items():
        if w != common:
            problems.append(Problem("DESCRIPTOR_WIDTH", f"{w} dimensions, the other shapes "
                                    f"have {common}", shape_id=sid, file=file))
