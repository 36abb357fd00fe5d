"""Benchmark: reading OFF meshes (the project's loader, trimesh, a numpy reference reader).

The reference is the fastest plain-numpy reader of the same file: the header parsed by
hand, then ``np.fromstring(..., sep=" ")`` over the rest (numpy's C text parser).  Prints
median seconds over ``--repeat`` reads of each TOSCA mesh and the ratio project / reference
(goal: at most 1.5), and checks the three give the same arrays.

    .venv/bin/python bench/bench_mesh_io.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TOSCA = ROOT.parent / "shared" / "data" / "tosca"


def numpy_reference(path: Path) -> tuple[np.ndarray, np.ndarray]:
    data = path.read_bytes()
    head, _, rest = data.partition(b"\n")
    counts, _, body = rest.partition(b"\n")
    nv, nf, _ = (int(t) for t in counts.split())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        arr = np.fromstring(body, sep=" ")
    v = arr[:3 * nv].reshape(nv, 3)
    f = arr[3 * nv:].reshape(nf, 4)[:, 1:].astype(np.int64)
    return v, f


def timed(fn, repeat: int) -> tuple[float, object]:
    ts, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="3 reads, two meshes")
    args = ap.parse_args()
    repeat = 3 if args.quick else args.repeat
    import trimesh

    from evaluation.io.meshes import load_mesh

    names = ["michael0", "cat0"] if args.quick else sorted(p.stem for p in TOSCA.glob("*.off"))
    worst = 0.0
    print(f"{'mesh':>10} {'V':>7} {'project':>9} {'trimesh':>9} {'numpy ref':>9} {'ratio':>6}")
    for name in names:
        path = TOSCA / f"{name}.off"
        tp, s = timed(lambda p=path: load_mesh(p), repeat)
        tt, m = timed(lambda p=path: trimesh.load(p, process=False, maintain_order=True,
                                                   force="mesh"), repeat)
        tr, (rv, rf) = timed(lambda p=path: numpy_reference(p), repeat)
        assert np.array_equal(s.vertices, np.asarray(m.vertices)) and np.array_equal(s.vertices, rv)
        assert np.array_equal(s.faces, rf)
        worst = max(worst, tp / tr)
        print(f"{name:>10} {s.n_vertices:>7} {tp:9.3f} {tt:9.3f} {tr:9.3f} {tp / tr:6.2f}",
              flush=True)
    print(f"worst ratio project / numpy reference: {worst:.2f} (goal <= 1.5)")
    return 0 if worst <= 1.5 else 1


if __name__ == "__main__":
    sys.exit(main())
