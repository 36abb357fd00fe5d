"""Benchmark: the upload validator against hostile bundles (throughput and memory).

Builds a synthetic benchmark (a ``--grid`` x ``--grid`` grid null and its 11 classes x 5
strengths: 56 shapes) and three point-detection bundles:

- ``line16``: one ``.pts`` member of 16 MiB, one index per line, made invalid by one bad
  index at its end (it costs no quota), the other shapes' files small and valid;
- ``valid16``: the same member without the bad index (a valid bundle);
- ``zeros55``: 55 members of 1 MiB of ``0\\n`` each (a 62 KiB zip).

Part 1 validates each bundle with the web process's check (``app.services.uploads.validate``)
in a fresh child process and prints the wall time, the throughput in MB/s of index text and
the child's peak RSS growth over its RSS before the call.  Part 2 (``--serve``) starts a real
``featbench serve --no-worker --no-build`` on the same benchmark, samples its RSS every
20 ms and sends three ``line16`` uploads at once, with ``/health`` polled meanwhile; it prints
each upload's status and time, the server's peak RSS growth and the slowest ``/health``.

    .venv/bin/python bench/bench_validator.py [--grid 150] [--serve] [--cases a,b] [--json OUT]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out"
sys.path.insert(0, str(ROOT / "bench"))

from bench_api import free_port, stop, wait_up, write_grid_benchmark  # noqa: E402

MiB = 2**20
CASES = ("line16", "valid16", "zeros55")


def _member_of_lines(n_bytes: int, n_vertices: int, bad: bool) -> bytes:
    """About ``n_bytes`` of one vertex index per line (cycling through the shape)."""
    out = io.BytesIO()
    i = 0
    while out.tell() < n_bytes:
        block = "\n".join(str((i + k) % n_vertices) for k in range(100_000)) + "\n"
        out.write(block.encode())
        i += 100_000
    if bad:
        out.write(f"{n_vertices + 7}\n".encode())  # one index out of range: invalid, free
    return out.getvalue()


def build(case: str, bench_dir: Path, path: Path) -> int:
    """Write ``case``'s zip at ``path``; returns the bytes of index text inside."""
    shapes = json.loads((bench_dir / "benchmark.json").read_text())["shapes"]
    man = {"track": "point-detection", "method": f"bench-{case}", "index_base": 0}
    text = 0
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("manifest.json", json.dumps(man))
        for k, s in enumerate(shapes):
            if case == "zeros55":
                data = b"0\n" * (MiB // 2) if k < 55 else b"0\n"
            elif k == 0:
                data = _member_of_lines(16 * MiB, s["n_vertices"], bad=case == "line16")
            else:
                data = b"0\n1\n2\n"
            text += len(data)
            z.writestr(f"{s['id']}.pts", data)
    return text


CHILD = r"""
import json, resource, sys, time
from pathlib import Path
from app.services import uploads
from app.services.errors import InvalidSubmission
from evaluation.io.benchmark import BenchmarkDir
bench = BenchmarkDir(Path(sys.argv[1]))
man = bench.manifest
path = Path(sys.argv[2])
def rss():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
before = rss()
t = time.perf_counter()
try:
    uploads.validate(uploads.Staged(path, path.stat().st_size, ""), man)
    outcome, n = "valid", 0
except InvalidSubmission as exc:
    outcome, n = "invalid", exc.details.get("total")
dt = time.perf_counter() - t
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({"seconds": dt, "rss_before_mb": before, "rss_peak_mb": peak,
                  "outcome": outcome, "errors": n}))
"""


def run_case(case: str, bench_dir: Path, work: Path, timeout: float) -> dict[str, object]:
    path = work / f"{case}.zip"
    text = build(case, bench_dir, path)
    try:
        proc = subprocess.run([sys.executable, "-c", CHILD, str(bench_dir), str(path)],
                              cwd=os.getcwd(), capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"case": case, "zip_bytes": path.stat().st_size, "text_bytes": text,
                "timeout_s": timeout}
    if proc.returncode != 0:
        raise SystemExit(f"{case}: child failed:\n{proc.stderr[-3000:]}")
    rec = json.loads(proc.stdout.strip().splitlines()[-1])
    rec.update(case=case, zip_bytes=path.stat().st_size, text_bytes=text,
               mb_per_s=text / 1e6 / rec["seconds"],
               rss_growth_mb=rec["rss_peak_mb"] - rec["rss_before_mb"])
    return rec


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def seed(home: Path, bench_dir: Path) -> tuple[str, str]:
    from app.commands.service import register_dir
    from app.config import Settings
    from app.db import make_engine, make_session_factory
    from app.migrate import upgrade
    from app.models import Role
    from app.services import users

    settings = Settings(home=home, build_default_benchmark=False, embedded_worker=False)
    settings.ensure_home()
    upgrade(settings.database_url)
    row = register_dir(settings, bench_dir)
    engine = make_engine(settings)
    try:
        with make_session_factory(engine)() as session:
            user = users.create_user(session, "validator@example.org", "bench password 1",
                                     "validator", Role.participant)
            token = users.issue_token(session, user)
            session.commit()
    finally:
        engine.dispose()
    return row.name, token


def serve_attack(bench_dir: Path, work: Path, n_uploads: int) -> dict[str, object]:
    """Three (``n_uploads``) concurrent ``line16`` uploads against a real ``serve``."""
    import httpx

    home = work / "serve-home"
    shutil.rmtree(home, ignore_errors=True)
    name, token = seed(home, bench_dir)
    zpath = work / "line16.zip"
    build("line16", bench_dir, zpath)
    env = {**os.environ, "FEATBENCH_HOME": str(home), "FEATBENCH_SEED_BASELINES": "0",
           "FEATBENCH_EMBEDDED_WORKER": "0", "FEATBENCH_BUILD_DEFAULT_BENCHMARK": "0",
           "FEATBENCH_RATE_API_ANONYMOUS": "0", "FEATBENCH_RATE_API_PER_TOKEN": "0"}
    env.pop("FEATBENCH_DATABASE_URL", None)
    port = free_port()
    log = open(work / "serve.log", "w")  # noqa: SIM115 - closed below
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--no-worker",
                             "--no-build", "--port", str(port)], env=env, cwd=os.getcwd(),
                            stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}/api/v1"
    results: list[tuple[int, float]] = []
    health: list[float] = []
    peak = 0.0
    try:
        wait_up(f"{base}/health", proc)
        time.sleep(1.0)
        before = rss_mb(proc.pid)
        halt = threading.Event()

        def sample() -> None:
            nonlocal peak
            while not halt.is_set():
                peak = max(peak, rss_mb(proc.pid))
                time.sleep(0.02)

        def poll_health() -> None:
            with httpx.Client(timeout=120) as c:
                while not halt.is_set():
                    t = time.perf_counter()
                    try:
                        c.get(f"{base}/health")
                    except httpx.HTTPError:
                        break  # the server is stopping
                    health.append(time.perf_counter() - t)
                    time.sleep(0.05)

        def one() -> None:
            t = time.perf_counter()
            with httpx.Client(timeout=600) as c, open(zpath, "rb") as f:
                r = c.post(f"{base}/submissions", headers={"Authorization": f"Bearer {token}"},
                           data={"benchmark": name}, files={"file": ("s.zip", f)})
            results.append((r.status_code, time.perf_counter() - t))

        threads = [threading.Thread(target=sample), threading.Thread(target=poll_health)]
        ups = [threading.Thread(target=one) for _ in range(n_uploads)]
        for th in threads + ups:
            th.start()
        for th in ups:
            th.join()
        halt.set()
        for th in threads:
            th.join()
    finally:
        stop(proc)
        log.close()
    return {"uploads": n_uploads, "statuses": sorted(s for s, _ in results),
            "seconds": sorted(round(t, 2) for _, t in results), "rss_before_mb": before,
            "rss_peak_mb": peak, "rss_growth_mb": peak - before,
            "health_max_s": max(health) if health else None, "health_n": len(health),
            "n_500": sum(1 for s, _ in results if s >= 500)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--grid", type=int, default=150, help="grid side of the null")
    ap.add_argument("--cases", default=",".join(CASES), help=f"of {', '.join(CASES)}")
    ap.add_argument("--serve", action="store_true", help="also the concurrent-upload attack")
    ap.add_argument("--uploads", type=int, default=3, help="concurrent uploads with --serve")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per case")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    work = OUT / "validator"
    work.mkdir(parents=True, exist_ok=True)
    bench_dir = write_grid_benchmark(OUT / "validator-bench-grid", n=args.grid)
    summary: dict[str, object] = {"load_before": os.getloadavg(), "cases": {}}
    print(f"load average {os.getloadavg()[0]:.2f}; benchmark grid {args.grid}x{args.grid}",
          flush=True)
    for case in [c for c in args.cases.split(",") if c]:
        rec = run_case(case, bench_dir, work, args.timeout)
        summary["cases"][case] = rec  # type: ignore[index]
        if "timeout_s" in rec:
            print(f"{case}: zip {rec['zip_bytes'] / MiB:.2f} MiB, index text "
                  f"{rec['text_bytes'] / MiB:.0f} MiB: not done after {args.timeout:.0f} s",
                  flush=True)
            continue
        print(f"{case}: zip {rec['zip_bytes'] / MiB:.2f} MiB, index text "
              f"{rec['text_bytes'] / MiB:.0f} MiB -> {rec['outcome']} ({rec['errors']} errors) "
              f"in {rec['seconds']:.2f} s = {rec['mb_per_s']:.1f} MB/s; peak RSS growth "
              f"{rec['rss_growth_mb']:.0f} MB (goals: >= 50 MB/s, < 200 MB)", flush=True)
    if args.serve:
        rec = serve_attack(bench_dir, work, args.uploads)
        summary["serve"] = rec
        print(f"serve: {rec['uploads']} concurrent line16 uploads -> {rec['statuses']} in "
              f"{rec['seconds']} s; server RSS before {rec['rss_before_mb']:.0f} MB, peak "
              f"growth {rec['rss_growth_mb']:.0f} MB; 500s: {rec['n_500']}; /health answered "
              f"{rec['health_n']} times meanwhile, slowest {rec['health_max_s']:.2f} s",
              flush=True)
    summary["load_after"] = os.getloadavg()
    print(f"load average after {os.getloadavg()[0]:.2f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
