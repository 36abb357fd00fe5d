"""``featbench serve``, ``worker``, ``benchmark add`` and ``submit`` (contract.md)."""

from __future__ import annotations

import argparse
import gc
import json
import signal
import sys
import time
from pathlib import Path
from typing import Any

TERMINAL = ("scored", "failed", "cancelled")


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    s = sub.add_parser("serve", help="run the service (embedded default: no configuration)")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=8000)
    s.add_argument("--no-worker", action="store_true",
                   help="do not start the embedded worker (FEATBENCH_EMBEDDED_WORKER=0)")
    s.add_argument("--no-build", action="store_true",
                   help="do not build the default benchmark on first start "
                   "(FEATBENCH_BUILD_DEFAULT_BENCHMARK=0)")
    s.set_defaults(func=cmd_serve)

    w = sub.add_parser("worker", help="run a Celery worker against the configured broker")
    w.add_argument("--beat", action="store_true", help="also run the reaper schedule")
    w.add_argument("--concurrency", type=int, help="processes (default FEATBENCH_WORKER_CONCURRENCY)")
    w.add_argument("--queues", default="score,rescore,maintenance")
    w.add_argument("--loglevel", default="info")
    w.set_defaults(func=cmd_worker)

    b = sub.add_parser("benchmark", help="manage registered benchmarks (organiser)")
    bsub = b.add_subparsers(dest="benchmark_command", metavar="ACTION")
    add = bsub.add_parser("add", help="register a built benchmark directory")
    add.add_argument("dir", metavar="DIR")
    add.add_argument("--name", help="name on the service (default: the manifest's name)")
    add.add_argument("--baselines", nargs="?", const="all", metavar="NAMES",
                     help="queue the baselines (comma-separated names, default all of the "
                     "tracks the evaluator scores) to run and be scored by a worker")
    add.set_defaults(func=cmd_benchmark_add)

    u = sub.add_parser("user", help="manage accounts (organiser)")
    usub = u.add_subparsers(dest="user_command", metavar="ACTION")
    ua = usub.add_parser("add", help="create an account; the password is read from "
                         "FEATBENCH_PASSWORD or prompted")
    ua.add_argument("email")
    ua.add_argument("--name", default="")
    ua.add_argument("--organiser", action="store_true", help="with the organiser role")
    ua.set_defaults(func=cmd_user_add)

    c = sub.add_parser("submit", help="upload a submission to a server and wait for its score")
    c.add_argument("submission", metavar="SUBMISSION")
    c.add_argument("--server", required=True, metavar="URL")
    c.add_argument("--token", required=True)
    c.add_argument("--benchmark", metavar="NAME", help="default: the server's only benchmark")
    c.add_argument("--method", help="method name (default: the bundle manifest's)")
    c.add_argument("--publish", action="store_true", help="show the method on the board")
    c.add_argument("--timeout", type=float, default=3600.0, help="seconds to wait for the score")
    c.add_argument("--no-wait", action="store_true")
    c.add_argument("--resumable-above", type=int, default=100 * 2**20, metavar="BYTES",
                   help="use a resumable upload session above this size (default 100 MiB)")
    c.set_defaults(func=cmd_submit)


def _prepare(settings: Any) -> None:
    from app.migrate import upgrade

    settings.ensure_home()
    upgrade(settings.database_url)


def register_dir(settings: Any, directory: str | Path, name: str | None = None) -> Any:
    from app.db import make_engine, make_session_factory
    from app.services import benchmarks
    from app.storage import make_storage

    engine = make_engine(settings)
    try:
        with make_session_factory(engine)() as session:
            row = benchmarks.register(session, make_storage(settings), directory,
                                      name)
            session.commit()
            return row
    finally:
        engine.dispose()


def _active_ids(settings: Any) -> list[int]:
    from app.db import make_engine, make_session_factory
    from app.services import benchmarks

    engine = make_engine(settings)
    try:
        with make_session_factory(engine)() as session:
            return [b.id for b in benchmarks.list_active(session)]
    finally:
        engine.dispose()


def _has_benchmark(settings: Any) -> bool:
    from app.db import make_engine, make_session_factory
    from app.services import benchmarks

    engine = make_engine(settings)
    try:
        with make_session_factory(engine)() as session:
            return bool(benchmarks.list_active(session))
    finally:
        engine.dispose()


def queue_baselines(settings: Any, benchmark_id: int, names: list[str] | None = None) -> int:
    """Queue ``featbench.run_baseline`` for each baseline not yet scored (B6)."""
    from app.db import make_engine, make_session_factory
    from app.services import baselines, dispatch

    if names is None:
        from evaluation.evaluate import TABLE_KEYS
        from evaluation.methods import registry

        names = [n for n in registry.names() if registry.get(n).track in TABLE_KEYS]
    engine = make_engine(settings)
    try:
        with make_session_factory(engine)() as session:
            dispatch.bind(session, dispatch.celery_sender(settings))
            n = baselines.enqueue_all(session, settings, benchmark_id, names)
            session.commit()
            return n
    finally:
        engine.dispose()


def cmd_benchmark_add(args: argparse.Namespace) -> int:
    from app.config import get_settings
    from evaluation.errors import BenchmarkError

    settings = get_settings()
    _prepare(settings)
    try:
        row = register_dir(settings, args.dir, args.name)
    except (BenchmarkError, ValueError) as exc:
        print(f"featbench: {exc}", file=sys.stderr)
        return 1
    print(f"registered {row.name} v{row.version} ({row.n_shapes} shapes, "
          f"hash {row.benchmark_hash[:12]})")
    if args.baselines:
        names = None if args.baselines == "all" else args.baselines.split(",")
        from app.services import dispatch

        dispatch.prepare_broker(settings)
        print(f"queued {queue_baselines(settings, row.id, names)} baseline run(s)")
    return 0


def cmd_user_add(args: argparse.Namespace) -> int:
    import getpass
    import os

    from app.config import get_settings
    from app.db import make_engine, make_session_factory
    from app.models import Role
    from app.services import users
    from app.services.errors import ServiceError

    settings = get_settings()
    _prepare(settings)
    password = os.environ.get("FEATBENCH_PASSWORD") or getpass.getpass("password: ")
    engine = make_engine(settings)
    try:
        with make_session_factory(engine)() as session:
            user = users.create_user(session, args.email, password, args.name,
                                     Role.organiser if args.organiser else Role.participant)
            session.commit()
    except ServiceError as exc:
        print(f"featbench: {exc.message}", file=sys.stderr)
        return 1
    finally:
        engine.dispose()
    print(f"created {user.role} {user.email} (id {user.id})")
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from app.config import get_settings
    from app.main import create_app
    from worker import local

    settings = get_settings()
    _prepare(settings)
    if settings.build_default_benchmark and not args.no_build and not _has_benchmark(settings):
        from evaluation.datasets import build

        out = settings.home / "benchmarks" / "default"
        print(f"first start: building the default benchmark in {out} (a few minutes)",
              file=sys.stderr)
        build(out, progress=True)
        register_dir(settings, out)
    if settings.seed_baselines:  # first start, and again after an evaluator upgrade (B6)
        from app.services import dispatch

        dispatch.prepare_broker(settings)
        n = sum(queue_baselines(settings, bid) for bid in _active_ids(settings))
        if n:
            print(f"queued {n} baseline run(s) for the worker", file=sys.stderr)
    proc = None
    if settings.embedded_worker and not args.no_worker:
        proc = local.start(settings)

    def _exit(signum: int, _frame: Any) -> None:
        raise SystemExit(128 + signum)

    # uvicorn re-raises SIGINT/SIGTERM after its shutdown: exit through ``finally`` so the
    # embedded worker is stopped too.
    signal.signal(signal.SIGTERM, _exit)
    signal.signal(signal.SIGINT, _exit)
    try:
        app = create_app(settings)
        # Everything imported or built so far (numpy, scipy, trimesh, the app) lives for the
        # whole process: keep it out of the collector's generations, so that full collections
        # under load stay short instead of walking the whole heap (the API's p99 tail).
        gc.collect()
        gc.freeze()
        from app.http_server import uvicorn_options

        uvicorn.run(app, host=args.host, port=args.port, **uvicorn_options(settings))
    finally:
        if proc is not None:
            local.stop(proc)
    return 0


def cmd_worker(args: argparse.Namespace) -> int:
    from app.config import get_settings
    from worker.celery_app import ConfigError, make_celery

    settings = get_settings()
    settings.ensure_home()
    try:
        app = make_celery(settings)
    except ConfigError as exc:
        print(f"featbench worker: {exc}", file=sys.stderr)
        return 2
    argv = ["worker", "--loglevel", args.loglevel, "--queues", args.queues,
            "--pool", "prefork",
            "--concurrency", str(args.concurrency or settings.worker_concurrency)]
    if args.beat:
        argv += ["--beat", "--schedule", str(settings.home / "celerybeat-schedule")]
    app.worker_main(argv)
    return 0


def submit(server: str, token: str, path: str | Path, benchmark: str | None = None,
           method: str | None = None, publish: bool = False, timeout: float = 3600.0,
           wait: bool = True, poll_s: float = 1.0,
           resumable_above: int = 100 * 2**20) -> dict[str, Any]:
    """Upload ``path`` and (unless ``wait`` is false) poll until the score is terminal."""
    import httpx

    base = server.rstrip("/") + "/api/v1"
    headers = {"Authorization": f"Bearer {token}"}
    with httpx.Client(headers=headers, timeout=httpx.Timeout(60.0, write=600.0)) as http:
        if benchmark is None:
            names = [b["name"] for b in http.get(f"{base}/benchmarks").raise_for_status().json()]
            if len(names) != 1:
                raise SystemExit(f"featbench: pass --benchmark (server has {names})")
            benchmark = names[0]
        data = {"benchmark": benchmark, "publish": str(publish).lower()}
        if method:
            data["method"] = method
        if Path(path).stat().st_size > resumable_above:
            r = _upload_resumable(http, base, Path(path), benchmark, method, publish)
        else:
            with open(path, "rb") as f:
                r = http.post(f"{base}/submissions", data=data,
                              files={"file": (Path(path).name, f, "application/zip")})
        if r.status_code != 202:
            return {"status": "rejected", "http_status": r.status_code, **r.json()}
        sid = r.json()["id"]
        deadline = time.monotonic() + timeout
        while True:
            body = http.get(f"{base}/submissions/{sid}").raise_for_status().json()
            if not wait or body["status"] in TERMINAL or time.monotonic() > deadline:
                return body
            time.sleep(poll_s)


def _upload_resumable(http: Any, base: str, path: Path, benchmark: str, method: str | None,
                      publish: bool, chunk: int = 8 * 2**20, retries: int = 5) -> Any:
    """U2: start a session, PUT 8 MiB chunks (resuming from HEAD's offset), complete."""
    import hashlib

    import httpx

    h = hashlib.sha256()
    with open(path, "rb") as f:
        while data := f.read(2**20):
            h.update(data)
    size = path.stat().st_size
    r = http.post(f"{base}/uploads", json={"benchmark": benchmark, "size": size,
                                           "sha256": h.hexdigest(), "method": method,
                                           "publish": publish})
    if r.status_code != 201:
        return r
    uid, offset, failures = r.json()["id"], 0, 0
    with open(path, "rb") as f:
        while offset < size:
            f.seek(offset)
            data = f.read(chunk)
            end = offset + len(data) - 1
            try:
                r = http.put(f"{base}/uploads/{uid}", content=data,
                             headers={"Content-Range": f"bytes {offset}-{end}/{size}"})
                if r.status_code == 200:
                    offset = r.json()["offset"]
                    print(f"\ruploaded {offset * 100 // size:3d} %", end="", file=sys.stderr)
                    continue
                if r.status_code not in (400, 409):
                    return r
            except httpx.TransportError:
                pass
            failures += 1
            if failures > retries:
                raise SystemExit(f"featbench: upload of {path} failed {failures} times")
            offset = int(http.head(f"{base}/uploads/{uid}").headers["Upload-Offset"])
    print(file=sys.stderr)
    return http.post(f"{base}/uploads/{uid}/complete")


def cmd_submit(args: argparse.Namespace) -> int:
    body = submit(args.server, args.token, args.submission, args.benchmark, args.method,
                  args.publish, args.timeout, wait=not args.no_wait,
                  resumable_above=args.resumable_above)
    status = body.get("status")
    if status == "rejected":
        err = body.get("error", {})
        print(f"rejected ({body['http_status']}): {err.get('message')}", file=sys.stderr)
        for p in err.get("details", {}).get("problems", []):
            print(f"  {p.get('shape_id') or ''} {p.get('file') or ''}:{p.get('line') or ''} "
                  f"{p.get('code')}: {p.get('message')}", file=sys.stderr)
        return 2
    print(f"submission {body['id']}: {status}", file=sys.stderr)
    if status == "scored":
        from app.commands.scoring import _print_table

        _print_table(body["result"], "terminal")
        return 0
    if status == "failed":
        print(f"error: {body.get('error')}", file=sys.stderr)
        return 1
    print(json.dumps({"id": body["id"], "status": status}))
    return 0 if args.no_wait else 1
