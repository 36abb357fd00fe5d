"""Benchmark: the upload validator against hostile bundles (throughput and memory).

Builds a synthetic benchmark (a ``--grid`` x ``--grid`` grid null and its 11 classes x 5
strengths: 56 shapes) and three point-detection bundles:

- ``line16``: one ``.pts`` member of 16 MiB, one index per line, made invalid by one bad
  index at its end (it costs no quota), the other shapes' files small and valid;
- ``valid16``: the same member without the bad index (a valid bundle);
- ``zeros55``: 55 members of 1 MiB of ``0\\n`` each (a 62 KiB zip);
- ``zeros55-stored``: the same members stored uncompressed (within the ratio rule: the
  parser's worst case, a token per two bytes).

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
from bench_upload import seed as upload_seed  # noqa: E402

MiB = 2**20
CASES = ("line16", "valid16", "zeros55", "zeros55-stored")


def _member_of_lines(n_bytes: int, n_vertices: int, bad: bool) -> bytes:
    """About ``n_bytes`` of one vertex index per line (cycling through the shape)."""
    out = io.BytesIO()
    i = 0
    while out.tell() < n_bytes:
        block = "\n".join(str((i + k) % n_vertices) for k in range(100_000)) + "\n"
        out.write(block.encode())
        i += 100_000
    out.truncate(n_bytes)
    out.seek(0, io.SEEK_END)
    if not out.getvalue().endswith(b"\n"):
        out.write(b"\n")
    if bad:
        out.write(f"{n_vertices + 7}\n".encode())  # one index out of range: invalid, free
    return out.getvalue()


def build(case: str, bench_dir: Path, path: Path, mib: int = 16) -> int:
    """Write ``case``'s zip at ``path``; returns the bytes of index text inside."""
    shapes = json.loads((bench_dir / "benchmark.json").read_text())["shapes"]
    man = {"track": "point-detection", "method": f"bench-{case}", "index_base": 0}
    text = 0
    comp = zipfile.ZIP_STORED if case.endswith("-stored") else zipfile.ZIP_DEFLATED
    with zipfile.ZipFile(path, "w", compression=comp) as z:
        z.writestr("manifest.json", json.dumps(man))
        for k, s in enumerate(shapes):
            if case.startswith("zeros55"):
                data = b"0\n" * (MiB // 2) if k < 55 else b"0\n"
            elif k == 0:
                data = _member_of_lines(mib * MiB, s["n_vertices"], bad=case != "valid16")
            else:
                data = b"0\n1\n2\n"
            text += len(data)
            z.writestr(f"{s['id']}.pts", data)
    return text


CHILD = r"""
import json, sys, time
from pathlib import Path
from app.services import uploads
from app.services.errors import InvalidSubmission
from evaluation.io.benchmark import BenchmarkDir
bench = BenchmarkDir(Path(sys.argv[1]))
man = bench.manifest
path = Path(sys.argv[2])
def rss(key="VmRSS:"):
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key):
                return int(line.split()[1]) / 1024
try:  # reset the high-water mark: imports may have peaked above the current RSS
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")
except OSError:
    pass
before = rss()
t, c0 = time.perf_counter(), time.process_time()
try:
    uploads.validate(uploads.Staged(path, path.stat().st_size, ""), man)
    outcome, n = "valid", 0
except InvalidSubmission as exc:
    outcome, n = "invalid", exc.details.get("total")
dt, cpu = time.perf_counter() - t, time.process_time() - c0
peak = rss("VmHWM:")
print(json.dumps({"seconds": dt, "cpu_s": cpu, "rss_before_mb": before, "rss_peak_mb": peak,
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
               mb_per_cpu_s=text / 1e6 / max(rec["cpu_s"], 1e-9),
               rss_growth_mb=rec["rss_peak_mb"] - rec["rss_before_mb"])
    return rec


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def seed(home: Path, bench_dir: Path) -> tuple[str, str]:
    return upload_seed(home, bench_dir, who="validator")


def serve_attack(bench_dir: Path, work: Path, n_uploads: int, n_slow: int,
                 database_url: str, broker_url: str) -> dict[str, object]:
    """``n_uploads`` concurrent ``line16`` uploads against a real ``serve`` (RSS, /health),
    then ``n_slow`` concurrent 4 MiB uploads with another user's ``GET /me/quota`` polled
    meanwhile (the connection-pool attack: counts of 500s)."""

    home = work / "serve-home"
    shutil.rmtree(home, ignore_errors=True)
    env = {**os.environ, "FEATBENCH_HOME": str(home), "FEATBENCH_SEED_BASELINES": "0",
           "FEATBENCH_EMBEDDED_WORKER": "0", "FEATBENCH_BUILD_DEFAULT_BENCHMARK": "0",
           "FEATBENCH_RATE_API_ANONYMOUS": "0", "FEATBENCH_RATE_API_PER_TOKEN": "0",
           "FEATBENCH_RATE_SIGNUP_PER_IP": "0", "FEATBENCH_RATE_PAGES_PER_IP": "0",
           "FEATBENCH_SUBMISSIONS_PER_DAY": "1000", "FEATBENCH_MAX_ACTIVE": "1000"}
    env.pop("FEATBENCH_DATABASE_URL", None)
    if database_url:
        env["FEATBENCH_DATABASE_URL"] = database_url
        env["FEATBENCH_BROKER_URL"] = broker_url
        env["FEATBENCH_BROKER_PREFIX"] = f"bench-validator-{os.getpid()}:"
        os.environ.update({k: env[k] for k in ("FEATBENCH_DATABASE_URL",
                                               "FEATBENCH_BROKER_URL")})
    name, token = seed(home, bench_dir)
    token2 = seed_user(home, "other@example.org")
    zpath = work / "line16.zip"
    build("line16", bench_dir, zpath)
    spath = work / "slow4.zip"
    build("line16", bench_dir, spath, mib=4)
    port = free_port()
    log = open(work / "serve.log", "w")  # noqa: SIM115 - closed below
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--no-worker",
                             "--no-build", "--port", str(port)], env=env, cwd=os.getcwd(),
                            stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}/api/v1"
    out: dict[str, object] = {"database": "postgresql" if database_url else "sqlite"}
    try:
        wait_up(f"{base}/health", proc)
        time.sleep(1.0)
        out["burst"] = _attack(proc.pid, base, zpath, [token] * n_uploads, token2, name)
        if n_slow:
            out["slow"] = _attack(proc.pid, base, spath, [token] * n_slow, token2, name)
    finally:
        stop(proc)
        log.close()
    return out


def _attack(pid: int, base: str, zpath: Path, tokens: list[str], other: str,
            name: str) -> dict[str, object]:
    import httpx

    results: list[tuple[int, float]] = []
    health: list[float] = []
    quota: list[int] = []
    peak = 0.0
    before = rss_mb(pid)
    halt = threading.Event()

    def sample() -> None:
        nonlocal peak
        while not halt.is_set():
            peak = max(peak, rss_mb(pid))
            time.sleep(0.02)

    def poll() -> None:
        with httpx.Client(timeout=120) as c:
            while not halt.is_set():
                t = time.perf_counter()
                try:
                    c.get(f"{base}/health")
                    health.append(time.perf_counter() - t)
                    quota.append(c.get(f"{base}/me/quota", headers={
                        "Authorization": f"Bearer {other}"}).status_code)
                except httpx.HTTPError:
                    break  # the server is stopping
                time.sleep(0.05)

    def one(tok: str) -> None:
        t = time.perf_counter()
        with httpx.Client(timeout=600) as c, open(zpath, "rb") as f:
            r = c.post(f"{base}/submissions", headers={"Authorization": f"Bearer {tok}"},
                       data={"benchmark": name}, files={"file": ("s.zip", f)})
        results.append((r.status_code, time.perf_counter() - t))

    threads = [threading.Thread(target=sample), threading.Thread(target=poll)]
    ups = [threading.Thread(target=one, args=(tok,)) for tok in tokens]
    for th in threads + ups:
        th.start()
    for th in ups:
        th.join()
    halt.set()
    for th in threads:
        th.join()
    secs = sorted(t for _, t in results)
    statuses = [s for s, _ in results]
    return {"uploads": len(tokens), "statuses": {str(k): statuses.count(k)
                                                 for k in sorted(set(statuses))},
            "seconds_min_max": [round(secs[0], 2), round(secs[-1], 2)],
            "rss_before_mb": before, "rss_peak_mb": peak, "rss_growth_mb": peak - before,
            "health_max_s": max(health) if health else None, "health_n": len(health),
            "quota_statuses": {str(k): quota.count(k) for k in sorted(set(quota))},
            "n_500": sum(1 for s in statuses + quota if s >= 500)}


def seed_user(home: Path, email: str) -> str:
    from app.config import Settings
    from app.db import make_engine, make_session_factory
    from app.models import Role
    from app.services import users

    settings = Settings(home=home, build_default_benchmark=False, embedded_worker=False)
    engine = make_engine(settings)
    try:
        with make_session_factory(engine)() as session:
            user = users.create_user(session, email, "bench password 1", "other",
                                     Role.participant)
            token = users.issue_token(session, user)
            session.commit()
    finally:
        engine.dispose()
    return token


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--grid", type=int, default=150, help="grid side of the null")
    ap.add_argument("--cases", default=",".join(CASES), help=f"of {', '.join(CASES)}")
    ap.add_argument("--serve", action="store_true", help="also the concurrent-upload attack")
    ap.add_argument("--uploads", type=int, default=3, help="concurrent uploads with --serve")
    ap.add_argument("--slow", type=int, default=40,
                    help="concurrent 4 MiB uploads with --serve (the pool attack; 0: none)")
    ap.add_argument("--postgres", default="", metavar="URL",
                    help="with --serve: a private database made on this PostgreSQL server "
                    "(e.g. postgresql+psycopg://postgres@127.0.0.1:5432/test) and a Redis "
                    "broker, instead of SQLite")
    ap.add_argument("--broker-url", default="redis://127.0.0.1:6379/0")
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
              f"in {rec['seconds']:.2f} s = {rec['mb_per_s']:.1f} MB/s wall, "
              f"{rec['mb_per_cpu_s']:.1f} MB per CPU second; peak RSS growth "
              f"{rec['rss_growth_mb']:.0f} MB (goals: >= 50 MB/s, < 200 MB)", flush=True)
    if args.serve:
        db_url, admin = "", None
        if args.postgres:
            import sqlalchemy as sa

            dbname = f"fbbench_validator_{os.getpid()}"
            admin = sa.create_engine(args.postgres, isolation_level="AUTOCOMMIT")
            with admin.connect() as conn:
                conn.execute(sa.text(f'CREATE DATABASE "{dbname}"'))
            db_url = args.postgres.rsplit("/", 1)[0] + f"/{dbname}"
        try:
            rec = serve_attack(bench_dir, work, args.uploads, args.slow, db_url,
                               args.broker_url)
        finally:
            if admin is not None:
                with admin.connect() as conn:
                    conn.execute(sa.text(f'DROP DATABASE "{dbname}" WITH (FORCE)'))
                admin.dispose()
        summary["serve"] = rec
        for what in ("burst", "slow"):
            r = rec.get(what)
            if not isinstance(r, dict):
                continue
            print(f"serve ({rec['database']}), {what}: {r['uploads']} concurrent uploads -> "
                  f"{r['statuses']} in {r['seconds_min_max'][0]}-{r['seconds_min_max'][1]} s; "
                  f"server RSS before {r['rss_before_mb']:.0f} MB, peak growth "
                  f"{r['rss_growth_mb']:.0f} MB; another user's /me/quota meanwhile "
                  f"{r['quota_statuses']}; 500s: {r['n_500']}; /health answered "
                  f"{r['health_n']} times, slowest {r['health_max_s']:.2f} s", flush=True)
    summary["load_after"] = os.getloadavg()
    print(f"load average after {os.getloadavg()[0]:.2f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
