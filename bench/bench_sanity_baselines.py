"""Sanity baselines and rigid-motion invariance on the built-in benchmark, per class.

Builds the built-in human benchmark twice with the same seed, with the random rigid motion
of featbench-2 (``moved``) and without it (``still``, a featbench-1-style directory whose
shapes share the null's frame), runs baselines on both and prints, per class, the mean
kappa (point detection) or grouped ROC AUC (description tracks) side by side.  The sanity
baselines (``anchor-points-250``, ``xyz-descriptor``, ...) must sit at chance on ``moved``
and are far from it on ``still``; rotation-invariant detectors (``harris3d-ring1``,
``meshdog-mean``) must barely change.  Results are kept under ``--work`` and reused.

    nice .venv/bin/python bench/bench_sanity_baselines.py --work /tmp/sanity \\
        [--classes isometry,noise] [--methods anchor-points-250,dense-xyz-descriptor] \\
        [--only-classes noise,holes]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

DEFAULT_METHODS = ("anchor-points-250", "random-400", "dense-xyz-descriptor", "xyz-descriptor",
                   "region-xyz-descriptor", "harris3d-ring1", "meshdog-mean")
PLACEMENTS = (("moved", True), ("still", False))
#: Per-shape record keys tabulated per track (chance: kappa 0, AUC 0.5, mean distance ~1).
KEYS = {"point-detection": ("kappa", "repeatability"),
        "region-detection": ("repeatability", "auc"),
        "point-description": ("roc_auc", "mean_distance"),
        "region-description": ("roc_auc", "mean_distance"),
        "dense-description": ("mean_distance",)}


def build_pair(work: Path, classes: list[str] | None) -> dict[str, Path]:
    from evaluation import datasets

    out = {}
    for tag, motion in PLACEMENTS:
        root = work / tag
        if not (root / "benchmark.json").exists():
            t = time.perf_counter()
            datasets.build(root, classes=classes, motion=motion, previews=False)
            print(f"built {tag} in {time.perf_counter() - t:.1f} s", file=sys.stderr)
        out[tag] = root
    return out


def subset(root: Path, classes: list[str]) -> Path:
    """A copy of ``root`` restricted to ``classes`` (manifest filtered, files linked): for
    the costly methods, on fewer shapes of the same build."""
    out = root.with_name(f"{root.name}-{'-'.join(classes)}")
    if (out / "benchmark.json").exists():
        return out
    raw = json.loads((root / "benchmark.json").read_text())
    raw["shapes"] = [s for s in raw["shapes"] if s["class"] in ("null", *classes)]
    raw["classes"] = [c for c in raw["classes"] if c in classes]
    for sub in ("shapes", "groundtruth"):
        (out / sub).mkdir(parents=True, exist_ok=True)
        for s in raw["shapes"]:
            ext = ".off" if sub == "shapes" else ".npz"
            src = root / sub / f"{s['id']}{ext}"
            if src.exists() and not (out / sub / src.name).exists():
                (out / sub / src.name).symlink_to(src.resolve())
    (out / "benchmark.json").write_text(json.dumps(raw, indent=1) + "\n")
    return out


def score(name: str, root: Path, work: Path, cache: Path) -> dict:
    """Run the baseline on ``root`` and score it (reusing earlier files)."""
    from evaluation.evaluate import evaluate
    from evaluation.io.benchmark import BenchmarkDir
    from evaluation.io.formats import read_bundle
    from evaluation.methods import registry
    from evaluation.methods.runner import run_baseline

    sub = work / f"{root.name}.{name}.zip"
    res = work / f"{root.name}.{name}.result.json"  # root.name tells a subset apart
    if res.exists():
        return json.loads(res.read_text())
    t = time.perf_counter()
    run_baseline(registry.get(name), root, sub, cache_dir=cache)
    t_run = time.perf_counter() - t
    bench = BenchmarkDir(root)
    t = time.perf_counter()
    result = evaluate(bench, read_bundle(sub, bench.manifest))
    result["_seconds"] = {"run": t_run, "evaluate": time.perf_counter() - t}
    res.write_text(json.dumps(result, allow_nan=True))
    print(f"{root.name} {name}: run {t_run:.1f} s, evaluate "
          f"{result['_seconds']['evaluate']:.1f} s", file=sys.stderr)
    return result


def per_class(result: dict, key: str) -> dict[str, float]:
    vals: dict[str, list[float]] = {}
    for r in result["per_shape"]:
        v = r.get(key)
        if v is not None and math.isfinite(v):
            vals.setdefault(r["class"], []).append(float(v))
    out = {c: sum(v) / len(v) for c, v in vals.items()}
    every = [x for v in vals.values() for x in v]
    out["all"] = sum(every) / len(every) if every else float("nan")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--classes", help="comma-separated (default: the 11 SHREC'11 classes)")
    ap.add_argument("--methods", default=",".join(DEFAULT_METHODS))
    ap.add_argument("--cache", type=Path, help="eigenpair cache (default WORK/eig)")
    ap.add_argument("--only-classes", help="score on these classes of the builds only "
                    "(comma-separated; a filtered copy of each build)")
    args = ap.parse_args(argv)
    from evaluation.methods import registry
    from evaluation.protocol import TABLE_ROW_ORDER

    args.work.mkdir(parents=True, exist_ok=True)
    roots = build_pair(args.work, args.classes.split(",") if args.classes else None)
    if args.only_classes:
        roots = {t: subset(r, args.only_classes.split(",")) for t, r in roots.items()}
    cache = args.cache or args.work / "eig"
    for name in args.methods.split(","):
        entry = registry.get(name)
        keys = KEYS[entry.track]
        results = {tag: score(name, roots[tag], args.work, cache) for tag, _ in PLACEMENTS}
        tables = {(tag, k): per_class(results[tag], k) for tag, _ in PLACEMENTS for k in keys}
        print(f"\n{name} ({entry.track}{', sanity' if entry.sanity else ''}): per-class "
              "means over strengths 1-5 (kappa in points)")
        print(f"{'class':<12}" + "".join(f" {k[:8] + '/' + t:>16}" for k in keys
                                         for t, _ in PLACEMENTS))
        classes = [c for c in TABLE_ROW_ORDER if c in tables[("moved", keys[0])]] + ["all"]
        for c in classes:
            cells = []
            for k in keys:
                for t, _ in PLACEMENTS:
                    v = tables[(t, k)].get(c, float("nan"))
                    cells.append(f"{100 * v:16.1f}" if k == "kappa" else f"{v:16.3f}")
            print(f"{c:<12} " + " ".join(cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
