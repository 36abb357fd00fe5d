"""The public part of a benchmark directory, packed for participants (never ground truth).

``public.zip`` holds ``benchmark.json`` (without the per-shape ``params``/``qa`` and the
seed, from which the ground truth could be regenerated), ``shapes/*.off`` and, by default,
``previews/*.png``.  The zip is byte-deterministic: sorted members, fixed timestamps.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any

from evaluation.io.benchmark import MANIFEST, BenchmarkDir

#: Manifest keys removed from the public copy: per shape, and at the top level.
PRIVATE_SHAPE_KEYS = ("params", "qa")
PRIVATE_TOP_KEYS = ("seed",)
_DATE = (1980, 1, 1, 0, 0, 0)


def public_manifest(raw: dict[str, Any]) -> dict[str, Any]:
    """A copy of the manifest without the keys that could reveal the ground truth."""
    out = {k: v for k, v in raw.items() if k not in PRIVATE_TOP_KEYS}
    out["shapes"] = [{k: v for k, v in s.items() if k not in PRIVATE_SHAPE_KEYS}
                     for s in raw["shapes"]]
    return out


def _add(zf: zipfile.ZipFile, name: str, data: bytes) -> None:
    info = zipfile.ZipInfo(name, date_time=_DATE)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = 0o644 << 16
    zf.writestr(info, data)


def pack_public(root: str | os.PathLike[str], out: str | os.PathLike[str], *,
                previews: bool = True) -> Path:
    """Write the public zip of the benchmark directory ``root`` to ``out``.

    Returns
    -------
    Path
        ``out``.  Members: ``benchmark.json``, ``shapes/<id>.off`` for every manifest
        shape, ``previews/<id>.png`` where present.  ``groundtruth/`` is never included.
    """
    bench = BenchmarkDir(root)
    out_p = Path(out)
    if out_p.resolve().is_relative_to(bench.root.resolve() / "groundtruth"):
        raise ValueError("the public zip must not be written inside groundtruth/")
    out_p.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_p.with_name(out_p.name + ".tmp")
    with zipfile.ZipFile(tmp, "w") as zf:
        manifest = public_manifest(dict(bench.manifest.raw))
        _add(zf, MANIFEST, (json.dumps(manifest, indent=1) + "\n").encode("utf-8"))
        for sid in sorted(bench.manifest.shape_ids):
            _add(zf, f"shapes/{sid}.off", bench.shape_path(sid).read_bytes())
        if previews:
            for sid in sorted(bench.manifest.shape_ids):
                p = bench.root / "previews" / f"{sid}.png"
                if p.is_file():
                    _add(zf, f"previews/{sid}.png", p.read_bytes())
    os.replace(tmp, out_p)
    return out_p
