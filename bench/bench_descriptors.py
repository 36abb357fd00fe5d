"""Benchmark: scoring description tracks on the TOSCA michael benchmark (56 shapes).

Reuses (or builds once) ``bench/out/tosca-michael-all`` and measures, on every shape:

* **point descriptors**: N random features (default 3,600) x D dimensions (96), descriptor
  ``Z[c(y)] + noise`` from a seeded random table ``Z`` of the null vertices.  Timed apart:
  reading the bundle, the null side (exact geodesic balls of the null features, shared with
  point detection), and the descriptor scoring of all transformed shapes (labels, mu, ROC);
  the latter is repeated and its median printed.
* **dense descriptors**: every vertex (52k) x 32 dimensions, float32 in the bundle, sampled
  mu (1e6 pairs per shape); reading and scoring timed apart (median of the repeats).
* **exact mu** on one dense shape (52k x 52k pairs, blocked), the cost the sampled mu avoids.

Prints medians and the peak RSS.

    .venv/bin/python bench/bench_descriptors.py [--repeat 3] [--jobs 2] [--skip-exact]
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from bench_point_detection import OUT, ensure_benchmark  # noqa: E402


def rss_mb() -> str:
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    return f"{own:.0f} MB (largest forked worker {kids:.0f} MB)"


def cpu_s() -> float:
    """CPU seconds of this process and its finished children (the forked scorers)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def point_bundle(bench, n_feat: int, dim: int, path: Path) -> Path:
    from evaluation.io.formats import write_bundle

    man = bench.manifest
    rng = np.random.default_rng(0)
    null = man.null_ids[0]
    n_x = man.shape(null).n_vertices
    z = rng.normal(size=(n_x, dim))
    pts, desc = {}, {}
    for s in man.shapes:
        idx = rng.choice(s.n_vertices, min(n_feat, s.n_vertices), replace=False)
        pts[s.id] = idx
        if s.is_null:
            desc[s.id] = z[idx]
        else:
            y_to_x = bench.load_ground_truth(s.id).y_to_x[idx]
            d = rng.normal(size=(len(idx), dim))
            ok = y_to_x >= 0
            d[ok] = z[y_to_x[ok]] + 0.7 * rng.normal(size=(int(ok.sum()), dim))
            desc[s.id] = d
    return write_bundle(path, "point-description", f"noisy-{n_feat}x{dim}", points=pts,
                        descriptors=desc)


def dense_bundle(bench, dim: int, path: Path) -> Path:
    from evaluation.io.formats import write_bundle

    man = bench.manifest
    rng = np.random.default_rng(1)
    null = man.null_ids[0]
    z = rng.normal(size=(man.shape(null).n_vertices, dim)).astype(np.float32)
    desc = {}
    for s in man.shapes:
        if s.is_null:
            desc[s.id] = z
            continue
        y_to_x = bench.load_ground_truth(s.id).y_to_x
        d = rng.normal(size=(s.n_vertices, dim)).astype(np.float32)
        ok = y_to_x >= 0
        d[ok] = z[y_to_x[ok]] + 0.5 * rng.normal(size=(int(ok.sum()), dim)).astype(np.float32)
        desc[s.id] = d
    return write_bundle(path, "dense-description", f"noisy-dense-{dim}", descriptors=desc)


def bench_points(bench, args) -> None:
    from evaluation.evaluate import _score_point_descriptors
    from evaluation.geometry.geodesics import GeodesicSolver
    from evaluation.io.formats import read_bundle
    from evaluation.metrics.repeatability import prepare_null_points

    man = bench.manifest
    t = time.perf_counter()
    sub = point_bundle(bench, args.features, args.dim, OUT / "desc-points.zip")
    print(f"[points] wrote {sub.name} in {time.perf_counter() - t:.1f} s")
    t = time.perf_counter()
    bundle = read_bundle(sub, man)
    t_read = time.perf_counter() - t
    assert not bundle.errors, bundle.errors[:3]
    null_id = man.null_ids[0]
    t = time.perf_counter()
    solver = GeodesicSolver(bench.load_shape(null_id))
    cache = OUT / f"balls-{args.features}.npz"
    if args.reuse_balls and cache.exists():  # the null side of an earlier run (same seed)
        from evaluation.geometry.geodesics import GeodesicBalls
        from evaluation.metrics.repeatability import NullPoints

        z = np.load(cache)
        balls = GeodesicBalls(float(z["radius"]), z["indptr"], z["vertices"], z["distances"],
                              int(z["n_vertices"]))
        null = NullPoints(bundle.points[null_id], man.rho, balls, balls.field(),
                          solver.shape.vertex_areas)
        print("[points] null-side balls reused from the cache (not timed)")
    else:
        null = prepare_null_points(solver, bundle.points[null_id], man.rho, n_jobs=args.jobs)
        b = null.balls
        np.savez(cache, radius=b.radius, indptr=b.indptr, vertices=b.vertices,
                 distances=b.distances, n_vertices=b.n_vertices)
    t_balls = time.perf_counter() - t
    print(f"[points] read bundle {t_read:.1f} s; null side (load + exact balls of "
          f"{null.n_features} features, {null.balls.nnz:,} entries, --jobs {args.jobs}) "
          f"{t_balls:.1f} s", flush=True)

    import evaluation.evaluate as ev

    orig = ev.prepare_null_points
    ev.prepare_null_points = lambda *a, **k: null  # reuse the null side: time the rest
    try:
        times, cpu = [], []
        for _ in range(args.repeat):
            t, c = time.perf_counter(), cpu_s()
            per_shape, _ = _score_point_descriptors(bench, bundle, None, {null_id: solver},
                                                      n_jobs=args.jobs)
            times.append(time.perf_counter() - t)
            cpu.append(cpu_s() - c)
    finally:
        ev.prepare_null_points = orig
    med = statistics.median(times)
    n_pairs = sum(r["n_with_gt"] * r["n_null_features"] for r in per_shape)
    auc = np.mean([r["roc_auc"] for r in per_shape])
    md = np.mean([r["mean_distance"] for r in per_shape])
    print(f"[points] descriptor scoring of {len(per_shape)} shapes ({n_pairs:,} pairs, "
          f"{args.dim} dims): median {med:.1f} s of {args.repeat} "
          f"({', '.join(f'{x:.1f}' for x in times)}; CPU {statistics.median(cpu):.1f} s); "
          f"mean AUC {auc:.3f}, mean "
          f"distance {md:.3f}")
    print(f"[points] total = read + null side + scoring = {t_read + t_balls + med:.1f} s; "
          f"peak RSS so far {rss_mb()}", flush=True)


def bench_dense(bench, args) -> None:
    from evaluation.evaluate import _score_dense
    from evaluation.io.formats import read_bundle
    from evaluation.metrics.dense import dense_distance

    man = bench.manifest
    t = time.perf_counter()
    sub = dense_bundle(bench, args.dense_dim, OUT / "desc-dense.zip")
    print(f"[dense] wrote {sub.name} ({sub.stat().st_size / 2**20:.0f} MiB) in "
          f"{time.perf_counter() - t:.1f} s", flush=True)
    reads, times, cpu = [], [], []
    for _ in range(args.repeat):
        t = time.perf_counter()
        bundle = read_bundle(sub, man)
        reads.append(time.perf_counter() - t)
        assert not bundle.errors, bundle.errors[:3]
        t, c = time.perf_counter(), cpu_s()
        per_shape, _ = _score_dense(bench, bundle, None, None, n_jobs=args.jobs)
        times.append(time.perf_counter() - t)
        cpu.append(cpu_s() - c)
    med_r, med_s = statistics.median(reads), statistics.median(times)
    se = np.mean([r["mu_se"] / r["mu"] for r in per_shape])
    print(f"[dense] {len(per_shape)} shapes x {args.dense_dim} dims, sampled mu: read "
          f"median {med_r:.1f} s, scoring median {med_s:.1f} s "
          f"({', '.join(f'{x:.1f}' for x in times)}; CPU {statistics.median(cpu):.1f} s); "
          f"total {med_r + med_s:.1f} s; mean relative SE(mu) {se:.2e}; "
          f"mean D {np.mean([r['mean_distance'] for r in per_shape]):.3f}")
    print(f"[dense] peak RSS so far {rss_mb()}", flush=True)
    if args.skip_exact:
        return
    entry = next(s for s in man.shapes if s.cls == "noise")
    corr = bench.load_ground_truth(entry.id)
    g = bundle.descriptors[man.null_ids[0]]
    f = bundle.descriptors[entry.id]
    t, c = time.perf_counter(), cpu_s()
    ex = dense_distance(f, g, corr, exact_limit=10**18)
    t_ex = time.perf_counter() - t
    c_ex = cpu_s() - c
    sm = next(r for r in per_shape if r["shape"] == entry.id)
    n_tr = len(per_shape)
    print(f"[dense] exact mu on {entry.id} ({corr.n_y:,} x {corr.n_x:,} pairs): {t_ex:.1f} s (CPU {c_ex:.1f} s) "
          f"(x {n_tr} shapes ~ {t_ex * n_tr / 60:.0f} min); exact mu {ex['mu']:.6f} vs sampled "
          f"{sm['mu']:.6f} +- {sm['mu_se']:.6f} ({(sm['mu'] - ex['mu']) / sm['mu_se']:+.2f} SE)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--features", type=int, default=3600)
    ap.add_argument("--dim", type=int, default=96)
    ap.add_argument("--dense-dim", type=int, default=32)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=len(os.sched_getaffinity(0)))
    ap.add_argument("--skip-exact", action="store_true")
    ap.add_argument("--reuse-balls", action="store_true",
                    help="reuse the null-side balls cached by an earlier run")
    ap.add_argument("--only", choices=["points", "dense"], default=None)
    args = ap.parse_args()

    from evaluation.io.benchmark import BenchmarkDir

    bench = BenchmarkDir(ensure_benchmark(None))
    print(f"benchmark {bench.name}: {len(bench.manifest.shapes)} shapes, rho "
          f"{bench.manifest.rho:.4f}; {len(os.sched_getaffinity(0))} cores")
    if args.only in (None, "points"):
        bench_points(bench, args)
    if args.only in (None, "dense"):
        bench_dense(bench, args)
    print(f"peak RSS: {rss_mb()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
