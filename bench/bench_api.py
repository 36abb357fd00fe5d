"""Benchmark: API latency and throughput under load against a real ``featbench serve``.

Sets up a fresh service home under ``bench/out/api-home`` (SQLite, the embedded default),
registers a small synthetic benchmark (a 40 x 40 grid null, the 11 SHREC'11 classes x 5
strengths, so every board row has 11 class cells) and seeds ``--methods`` (50) scored,
public point-detection methods directly through ``app.services`` (``scores.finish`` with a
real ``evaluate`` result, jittered per method).  Then starts ``featbench serve --no-worker
--no-build`` (uvicorn, its default settings) and, as the ceiling, a minimal FastAPI app
served by ``uvicorn.run`` with the same defaults, and loads each with ``wrk`` (one thread,
``--connections`` keep-alive connections, ``--duration`` seconds, repeated ``--repeat``
times).  The server is pinned to CPU 0 and wrk to CPU 1 with ``taskset`` when the machine
has two or more cores, so the load generator does not take the server's core.

Endpoints: the minimal ``GET /ping``; ``/api/v1/health``; the leaderboard JSON
``/api/v1/leaderboards/{benchmark}/point-detection``; the portal page
``/leaderboards/{benchmark}/point-detection`` (measured only when it answers 200); one
submission's status ``/api/v1/submissions/{id}`` (with its owner's token).  Prints the
median requests/s, p50 and p99 latency, non-2xx counts and the ratio to the minimal
endpoint; goal: leaderboard JSON >= 50 % of the minimal rate with p99 < 50 ms.

    .venv/bin/python bench/bench_api.py [--quick] [--duration 10] [--repeat 3]
        [--source DIR]   # serve another checkout (e.g. an export of an older commit)
        [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import socket
import statistics
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out"
TRACK = "point-detection"


# --- the ceiling: a minimal FastAPI app, served like featbench serve serves its app ---------

def minimal_server(port: int) -> None:
    import uvicorn
    from fastapi import FastAPI

    app = FastAPI()

    @app.get("/ping")
    def ping() -> dict[str, str]:
        return {"status": "ok"}

    uvicorn.run(app, host="127.0.0.1", port=port)


# --- setup: benchmark, service home, seeded board ------------------------------------------

def write_grid_benchmark(out: Path, n: int = 40) -> Path:
    """An n x n grid null and vertex-permuted copies for 11 classes x 5 strengths."""
    import numpy as np

    from evaluation.io.benchmark import TransformedSpec, write_benchmark
    from evaluation.protocol import DEFAULT_CLASSES
    from evaluation.types import Shape, make_correspondence

    xs = np.arange(n, dtype=float)
    gx, gy = np.meshgrid(xs, xs, indexing="ij")
    v = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(n * n)])
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = (idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(),
                  idx[:-1, 1:].ravel())
    null = Shape(v, np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]))
    rng = np.random.default_rng(0)
    specs = []
    for cls in DEFAULT_CLASSES:
        for k in range(1, 6):
            perm = rng.permutation(n * n)
            inv = np.argsort(perm)
            y = Shape(null.vertices[perm], inv[null.faces])
            specs.append(TransformedSpec(f"grid.{cls}.{k}", "grid.null.0", cls, k, y,
                                         make_correspondence(perm.copy(), inv.copy())))
    if out.exists():
        shutil.rmtree(out)
    return write_benchmark(out, "grid", {"grid.null.0": null}, specs, rho=2.0)


def seed(home: Path, bench_dir: Path, n_methods: int) -> dict[str, object]:
    """Register the benchmark and ``n_methods`` scored public methods; returns ids/token."""
    import copy

    import numpy as np

    from app.commands.service import register_dir
    from app.config import Settings
    from app.db import make_engine, make_session_factory
    from app.migrate import upgrade
    from app.models import Method, Role, Score, State, Submission
    from app.services import scores, users
    from evaluation.evaluate import evaluate
    from evaluation.io.benchmark import BenchmarkDir
    from evaluation.io.formats import read_bundle, write_bundle
    from evaluation.protocol import PROTOCOL
    from evaluation.version import EVALUATOR_VERSION

    settings = Settings(home=home, build_default_benchmark=False, embedded_worker=False)
    settings.ensure_home()
    upgrade(settings.database_url)
    row = register_dir(settings, bench_dir)
    bench = BenchmarkDir(bench_dir)
    rng = np.random.default_rng(0)
    pts = {s.id: rng.choice(s.n_vertices, 60, replace=False) for s in bench.manifest.shapes}
    sub_path = write_bundle(home / "random.zip", TRACK, "random", points=pts)
    result = evaluate(bench, read_bundle(sub_path, bench.manifest))
    engine = make_engine(settings)
    try:
        with make_session_factory(engine)() as session:
            user = users.create_user(session, "bench@example.org", "bench password 1",
                                     "bench", Role.participant)
            token = users.issue_token(session, user)
            sub_ids = []
            for i in range(n_methods):
                f = float(rng.uniform(0.5, 1.0))
                res = copy.deepcopy(result)
                for vals in res["table"]["rows"].values():
                    for col in vals:
                        vals[col] = None if vals[col] is None else vals[col] * f
                for key in ("headline", "kappa"):
                    if res["summary"].get(key) is not None:
                        res["summary"][key] *= f
                m = Method(owner_id=user.id, name=f"method-{i:02d}", track=TRACK,
                           is_public=True, is_baseline=i < 5)
                session.add(m)
                session.flush()
                sub = Submission(user_id=user.id, method_id=m.id, benchmark_id=row.id,
                                 track=TRACK, size=sub_path.stat().st_size, sha256="0" * 64,
                                 storage_key=None)
                session.add(sub)
                session.flush()
                sc = Score(submission_id=sub.id, state=State.running, attempt=1,
                           evaluator_version=EVALUATOR_VERSION, protocol=PROTOCOL,
                           benchmark_hash=row.benchmark_hash)
                session.add(sc)
                session.flush()
                assert scores.finish(session, sc.id, 1, res)
                sub_ids.append(sub.id)
            session.commit()
    finally:
        engine.dispose()
    return {"benchmark": row.name, "token": token, "submission_id": sub_ids[-1],
            "result_bytes": len(json.dumps(result))}


# --- processes -----------------------------------------------------------------------------

def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_up(url: str, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"server exited with {proc.returncode} before answering {url}")
        try:
            with urllib.request.urlopen(url, timeout=2):
                return
        except OSError:
            time.sleep(0.2)
    raise SystemExit(f"server did not answer {url} within {timeout:.0f} s")


def status_of(url: str, headers: dict[str, str] | None = None) -> int:
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            r.read()
            return int(r.status)
    except urllib.error.HTTPError as e:
        return int(e.code)


def pin(cpu: int, enabled: bool) -> list[str]:
    if enabled and shutil.which("taskset") and len(os.sched_getaffinity(0)) >= 2:
        return ["taskset", "-c", str(cpu)]
    return []


def stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


# --- wrk -----------------------------------------------------------------------------------

_UNITS = {"us": 1e-3, "ms": 1.0, "s": 1e3, "m": 6e4}


def _ms(text: str) -> float:
    m = re.fullmatch(r"([\d.]+)(us|ms|s|m)", text.strip())
    if not m:
        raise ValueError(f"cannot read wrk latency {text!r}")
    return float(m.group(1)) * _UNITS[m.group(2)]


def run_wrk(url: str, connections: int, duration: float, headers: dict[str, str],
            pin_cmd: list[str]) -> dict[str, float]:
    cmd = [*pin_cmd, "wrk", "-t1", f"-c{connections}", f"-d{duration:g}s", "--latency",
           "--timeout", "10s"]
    for k, v in headers.items():
        cmd += ["-H", f"{k}: {v}"]
    out = subprocess.run([*cmd, url], capture_output=True, text=True, check=True).stdout
    rps = float(re.search(r"Requests/sec:\s+([\d.]+)", out).group(1))  # type: ignore[union-attr]
    lat = dict(re.findall(r"^\s+(50|99)%\s+(\S+)", out, re.M))
    total = int(re.search(r"(\d+) requests in", out).group(1))  # type: ignore[union-attr]
    bad = re.search(r"Non-2xx or 3xx responses:\s+(\d+)", out)
    errs = re.search(r"Socket errors:.*", out)
    return {"rps": rps, "p50_ms": _ms(lat["50"]), "p99_ms": _ms(lat["99"]),
            "requests": total, "non_2xx": int(bad.group(1)) if bad else 0,
            "socket_errors": errs.group(0) if errs else ""}


def summarise(name: str, url: str, runs: list[dict[str, float]]) -> dict[str, object]:
    med = statistics.median
    row: dict[str, object] = {
        "endpoint": name, "url": url, "rps": med(r["rps"] for r in runs),
        "p50_ms": med(r["p50_ms"] for r in runs), "p99_ms": med(r["p99_ms"] for r in runs),
        "non_2xx": sum(int(r["non_2xx"]) for r in runs), "runs": runs}
    if "ratio" in runs[0]:
        row["ratio"] = med(r["ratio"] for r in runs)
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--methods", type=int, default=50)
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per wrk run")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--connections", type=int, default=16)
    ap.add_argument("--quick", action="store_true", help="3 s runs, 1 repeat")
    ap.add_argument("--no-pin", action="store_true", help="do not pin server/wrk to CPUs")
    ap.add_argument("--source", type=Path, default=ROOT,
                    help="serve this checkout (default: this one)")
    ap.add_argument("--json", type=Path, default=None, help="write the figures here")
    ap.add_argument("--minimal-server", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--seed-home", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.minimal_server is not None:
        minimal_server(args.minimal_server)
        return 0
    if args.seed_home is not None:  # run with the served checkout's code (its migrations)
        info = seed(args.seed_home, write_grid_benchmark(OUT / "api-bench-grid"), args.methods)
        print(json.dumps(info))
        return 0
    if args.quick:
        args.duration, args.repeat = 3.0, 1
    if not shutil.which("wrk"):
        print("bench_api: wrk is not installed (deps/apt.txt; ./dev setup installs it)",
              file=sys.stderr)
        return 2

    home = OUT / "api-home"
    if home.exists():
        shutil.rmtree(home)
    t = time.perf_counter()
    src_env = {**os.environ, "PYTHONPATH": str(args.source)}
    src_env.pop("FEATBENCH_DATABASE_URL", None)
    info = json.loads(subprocess.run(
        [sys.executable, __file__, "--seed-home", str(home), "--methods", str(args.methods)],
        env=src_env, cwd=args.source, capture_output=True, text=True, check=True
    ).stdout.strip().splitlines()[-1])
    print(f"seeded {args.methods} scored methods on {info['benchmark']} in "
          f"{time.perf_counter() - t:.1f} s (result JSON {info['result_bytes'] / 1024:.0f} kB "
          f"each)", flush=True)

    env = {**os.environ, "FEATBENCH_HOME": str(home), "FEATBENCH_SEED_BASELINES": "0",
           "FEATBENCH_EMBEDDED_WORKER": "0", "FEATBENCH_BUILD_DEFAULT_BENCHMARK": "0",
           "FEATBENCH_RATE_API_ANONYMOUS": "0", "FEATBENCH_RATE_API_PER_TOKEN": "0",
           "FEATBENCH_RATE_PAGES_PER_IP": "0", "FEATBENCH_RATE_SIGNUP_PER_IP": "0",
           "PYTHONPATH": str(args.source)}
    env.pop("FEATBENCH_DATABASE_URL", None)
    results: dict[str, object] = {
        "load_before": os.getloadavg(), "cores": len(os.sched_getaffinity(0)),
        "connections": args.connections, "duration_s": args.duration, "repeat": args.repeat,
        "methods": args.methods, "source": str(args.source), "endpoints": []}
    rows: list[dict[str, object]] = results["endpoints"]  # type: ignore[assignment]
    print(f"load average {os.getloadavg()[0]:.2f}; wrk -t1 -c{args.connections} "
          f"-d{args.duration:g}s, median of {args.repeat}")

    # both servers run side by side (pinned to the same CPU; the idle one costs nothing) and
    # the endpoints are loaded in turn, round after round: each round's rates are divided
    # by the same round's minimal rate, so a change of the machine's load hits both sides.
    mport, port = free_port(), free_port()
    mini = subprocess.Popen([*pin(0, not args.no_pin), sys.executable, __file__,
                             "--minimal-server", str(mport)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    log = open(OUT / "api-serve.log", "w")  # noqa: SIM115 - closed below
    proc = subprocess.Popen([*pin(0, not args.no_pin), sys.executable, "-m", "app.cli", "serve",
                             "--no-worker", "--no-build", "--port", str(port)],
                            env=env, cwd=args.source, stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    try:
        wait_up(f"http://127.0.0.1:{mport}/ping", mini)
        wait_up(f"{base}/api/v1/health", proc)
        auth = {"Authorization": f"Bearer {info['token']}"}
        board = f"{base}/api/v1/leaderboards/{info['benchmark']}/{TRACK}"
        body = json.loads(urllib.request.urlopen(board, timeout=10).read())
        assert len(body["rows"]) == args.methods, len(body["rows"])
        targets: list[tuple[str, str, dict[str, str]]] = [
            ("minimal /ping", f"http://127.0.0.1:{mport}/ping", {}),
            ("health", f"{base}/api/v1/health", {}), ("leaderboard JSON", board, {})]
        page = f"{base}/leaderboards/{info['benchmark']}/{TRACK}"
        code = status_of(page)
        if code == 200:
            targets.append(("leaderboard page", page, {}))
        else:
            print(f"  leaderboard page: not measured, {page} answers {code}")
            rows.append({"endpoint": "leaderboard page", "url": page, "status": code})
        sub = f"{base}/api/v1/submissions/{info['submission_id']}"
        assert status_of(sub, auth) == 200
        targets.append(("submission status", sub, auth))
        runs: dict[str, list[dict[str, float]]] = {name: [] for name, _, _ in targets}
        for k in range(args.repeat):
            for name, url, hdr in targets:
                r = run_wrk(url, args.connections, args.duration, hdr, pin(1, not args.no_pin))
                if name != "minimal /ping":
                    r["ratio"] = r["rps"] / runs["minimal /ping"][k]["rps"]
                runs[name].append(r)
                print(f"  round {k + 1} {name:<20} {r['rps']:8.0f} req/s  p50 "
                      f"{r['p50_ms']:6.2f} ms  p99 {r['p99_ms']:7.2f} ms  non-2xx "
                      f"{r['non_2xx']}", flush=True)
        measured = [summarise(name, url, runs[name]) for name, url, _ in targets]
        # latency without queueing: one connection (a request at a time)
        for row, (name, url, hdr) in zip(measured, targets, strict=True):
            if name in ("minimal /ping", "leaderboard JSON"):
                one = [run_wrk(url, 1, args.duration, hdr, pin(1, not args.no_pin))
                       for _ in range(args.repeat)]
                row["one_connection"] = {
                    "rps": statistics.median(r["rps"] for r in one),
                    "p50_ms": statistics.median(r["p50_ms"] for r in one),
                    "p99_ms": statistics.median(r["p99_ms"] for r in one), "runs": one}
                print(f"  1 connection {name:<18} p50 {row['one_connection']['p50_ms']:6.2f} "
                      f"ms  p99 {row['one_connection']['p99_ms']:7.2f} ms", flush=True)
    finally:
        stop(proc)
        stop(mini)
        log.close()
    rows[:0] = measured

    print(f"medians of {args.repeat} rounds (ratio: median of the per-round ratios to the "
          f"minimal endpoint):")
    for r in rows:
        if "rps" in r:
            ratio = f"{100 * r['ratio']:6.1f} %" if "ratio" in r else "  (ceiling)"  # type: ignore[operator]
            print(f"  {r['endpoint']:<20} {r['rps']:8.0f} req/s  p50 {r['p50_ms']:6.2f} ms  "
                  f"p99 {r['p99_ms']:7.2f} ms  {ratio}")
    lb = next(r for r in rows if r["endpoint"] == "leaderboard JSON")
    ok = lb["ratio"] >= 0.5 and float(lb["p99_ms"]) < 50  # type: ignore[arg-type, operator]
    one_p99 = lb["one_connection"]["p99_ms"]  # type: ignore[index]
    print(f"goal leaderboard JSON >= 50 % of minimal and p99 < 50 ms: "
          f"{100 * lb['ratio']:.1f} %, p99 {lb['p99_ms']:.1f} ms at {args.connections} "  # type: ignore[operator]
          f"connections ({one_p99:.1f} ms at 1) -> {'met' if ok else 'MISSED'}")
    results["load_after"] = os.getloadavg()
    results["goal_met"] = bool(ok)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
