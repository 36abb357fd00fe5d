"""Benchmark: an "every vertex" flood costs what a sparse submission costs.

A valid point-detection submission may list every vertex of every shape.  Scored with a
geodesic ball around every null feature, such a flood held a worker for minutes; the
strict 1:1 matching now grows its balls from the transformed features' images when the
null features are dense (``evaluation.metrics.matching``), and the field D_F is one
multi-source run.  This script scores, on the TOSCA michael benchmark (built once under
``bench/out/``), N area-weighted random points per shape and the all-vertices flood, each
from scratch (fresh solver) and prints the medians, their ratio (goal: at most 2) and the
flood's 1:1 path counters.

    .venv/bin/python bench/bench_flood.py [--features 500] [--repeat 3] [--quick]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_point_detection import OUT, ensure_benchmark  # noqa: E402


def score_seconds(bench, bundle) -> tuple[float, dict]:
    from evaluation.evaluate import evaluate

    t = time.perf_counter()
    res = evaluate(bench, bundle)
    return time.perf_counter() - t, res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--features", type=int, default=500)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="one run of each")
    ap.add_argument("--classes", default=None, help="comma-separated classes (default: 11)")
    args = ap.parse_args()
    repeat = 1 if args.quick else args.repeat

    from evaluation.io.benchmark import BenchmarkDir
    from evaluation.io.formats import read_bundle, write_bundle
    from evaluation.io.meshes import load_mesh
    from evaluation.methods.random_points import random_points

    bench = BenchmarkDir(ensure_benchmark(args.classes))
    man = bench.manifest
    rng = np.random.default_rng(0)
    sparse, flood = {}, {}
    for s in man.shapes:
        shape = load_mesh(bench.shape_path(s.id))
        sparse[s.id] = random_points(shape, args.features, rng)  # the random-N sampler
        flood[s.id] = np.arange(s.n_vertices)
    subs = {
        f"random-{args.features}": write_bundle(OUT / f"flood-sparse-{args.features}.zip",
                                                "point-detection", "sparse", points=sparse),
        "every vertex": write_bundle(OUT / "flood-all.zip", "point-detection", "flood",
                                     points=flood),
    }
    times: dict[str, list[float]] = {}
    results: dict[str, dict] = {}
    for name, path in subs.items():
        bundle = read_bundle(path, man)
        assert not bundle.errors, bundle.errors
        times[name] = []
        for _ in range(repeat):
            dt, res = score_seconds(bench, bundle)
            times[name].append(dt)
            results[name] = res
        print(f"{name:>14}: {statistics.median(times[name]):7.1f} s median "
              f"({', '.join(f'{t:.1f}' for t in times[name])}); 1:1 path "
              f"{[n.get('matching') for n in res['nulls']]}; kappa {res['summary']['kappa']:.2f}"
              f"; 1:1 average {res['tables']['repeatability_1to1']['average']['<=5']:.2f}",
              flush=True)
    a, b = (statistics.median(times[k]) for k in subs)
    print(f"ratio flood / sparse: {b / a:.2f} (goal <= 2)")
    print(f"peak RSS: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    return 0 if b / a <= 2.0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
