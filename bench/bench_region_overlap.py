"""Benchmark: masked against unmasked region overlap, per class, on TOSCA michael.

The headline region overlap is masked to the part C of the null that Y covers; SHREC'11's
is unmasked (the null region keeps its whole area).  This script scores two region
submissions on the TOSCA michael benchmark (built once under ``bench/out/``) and prints both
repeatabilities per class (cumulative column <=5) and their difference:

* ``oracle``: geodesic disks of radius 2 rho around 40 farthest-point samples of the null,
  carried to every Y through the ground truth (``{y : c(y) in X_m}``): a perfect detector,
  so the masked value is 100 % and the unmasked one shows only what the transformation
  removed;
* ``--method NAME`` (optional, e.g. ``shape-mser-ew-hks``): a registered region baseline
  computed with ``featbench baseline``'s runner (slow: eigenpairs per shape).

    .venv/bin/python bench/bench_region_overlap.py [--classes holes,partial,view,microholes]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_point_detection import OUT, ensure_benchmark  # noqa: E402


def oracle_regions(bench, n_regions: int = 40) -> dict[str, list[np.ndarray]]:
    from evaluation.geometry.geodesics import GeodesicSolver

    man = bench.manifest
    out: dict[str, list[np.ndarray]] = {}
    for nid in man.null_ids:
        null = bench.load_shape(nid)
        solver = GeodesicSolver(null)
        seeds = [0]
        d = solver.distances_from(0)
        for _ in range(n_regions - 1):  # farthest-point samples
            seeds.append(int(np.argmax(np.where(np.isfinite(d), d, -1))))
            d = np.minimum(d, solver.distances_from(seeds[-1]))
        balls = solver.balls(np.array(seeds), 2 * man.rho)
        regions = [balls.row(j)[0] for j in range(len(seeds))]
        out[nid] = regions
        for entry in man.transformed_of(nid):
            corr = bench.load_ground_truth(entry.id)
            ys = []
            for r in regions:  # {y : c(y) in X_m}
                inside = np.zeros(corr.n_x, dtype=bool)
                inside[r] = True
                y = np.flatnonzero(inside[np.maximum(corr.y_to_x, 0)] & (corr.y_to_x >= 0))
                if len(y):
                    ys.append(y)
            out[entry.id] = ys
    return out


def table(res: dict, key: str) -> dict[str, float]:
    t = res["tables"][key]
    return {cls: t["rows"][cls][t["columns"][-1]] for cls in t["rows"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--classes", default=None, help="benchmark classes (default: 11)")
    ap.add_argument("--method", default=None, help="also a registered region baseline")
    args = ap.parse_args()

    from evaluation.evaluate import evaluate
    from evaluation.io.benchmark import BenchmarkDir
    from evaluation.io.formats import read_bundle, write_bundle

    bench = BenchmarkDir(ensure_benchmark(args.classes))
    subs = {"oracle": write_bundle(OUT / "regions-oracle.zip", "region-detection", "oracle",
                                   regions=oracle_regions(bench))}
    if args.method:
        from evaluation.methods.registry import get
        from evaluation.methods.runner import run_baseline

        out = OUT / f"{args.method}.zip"
        if not out.exists():
            run_baseline(get(args.method), bench.root, out, cache_dir=OUT / "eigen-cache",
                         progress=lambda sid: print(f"  {args.method}: {sid}", flush=True))
        subs[args.method] = out
    for name, path in subs.items():
        t = time.perf_counter()
        res = evaluate(bench, read_bundle(path, bench.manifest))
        masked, unmasked = table(res, "repeatability"), table(res, "repeatability_unmasked")
        am, au = table(res, "auc"), table(res, "auc_unmasked")
        print(f"\n{name} (scored in {time.perf_counter() - t:.1f} s): column <=5, %")
        print("| class | repeatability masked (headline) | unmasked (paper) | difference "
              "| mean best overlap masked | unmasked |")
        print("|---|---:|---:|---:|---:|---:|")
        for cls in masked:
            m, u = masked[cls], unmasked[cls]
            if m is None or u is None:
                continue
            print(f"| {cls} | {m:.2f} | {u:.2f} | {m - u:+.2f} | {am[cls]:.2f} | {au[cls]:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
