"""Attacks on the running service: each reproduces what broke, against a real
``featbench serve`` where it matters.  Memory and event-loop tests measure (RSS of the
server process, "/health answered while X ran"); none asserts on time."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import threading
import time
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest
import sqlalchemy as sa

from app.config import Settings
from app.migrate import upgrade
from app.models import Score, Submission
from tests.reliability.conftest import PASSWORD, Server, serve_env

pytestmark = pytest.mark.slow
MiB = 2**20


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


class Peak(threading.Thread):
    """Samples a process's RSS every 20 ms until stopped."""

    def __init__(self, pid: int):
        super().__init__(daemon=True)
        self.pid, self.peak, self._halt = pid, 0.0, threading.Event()

    def run(self) -> None:
        while not self._halt.is_set():
            self.peak = max(self.peak, rss_mb(self.pid))
            time.sleep(0.02)

    def stop(self) -> float:
        self._halt.set()
        self.join()
        return self.peak


@dataclass
class Live:
    server: Server
    settings: Settings
    shapes: list[dict[str, object]]
    heads: list[dict[str, str]]  # Authorization headers of 3 users

    def post(self, path: Path, h: dict[str, str] | None = None,
             timeout: float = 300) -> httpx.Response:
        with open(path, "rb") as f:
            return httpx.post(f"{self.server.base}/submissions", headers=h or self.heads[0],
                              data={"benchmark": "tiny"}, timeout=timeout,
                              files={"file": (path.name, f, "application/zip")})


def _users(base: str, n: int) -> list[dict[str, str]]:
    heads = []
    for i in range(n):
        email = f"h{i}@x.org"
        r = httpx.post(f"{base}/users", json={"email": email, "password": PASSWORD,
                                              "name": f"h{i}"}, timeout=60)
        assert r.status_code == 201, r.text
        tok = httpx.post(f"{base}/tokens", json={"email": email, "password": PASSWORD},
                         timeout=60).json()["token"]
        heads.append({"Authorization": f"Bearer {tok}"})
    return heads


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    """``featbench serve --no-worker`` on SQLite with the tiny benchmark, small DB pool."""
    from app.commands.service import register_dir
    from tests.conftest import write_tiny_benchmark

    root = tmp_path_factory.mktemp("hardening")
    bench = write_tiny_benchmark(root)
    settings = Settings(home=root / "home", submissions_per_day=1000, max_active=1000,
                        build_default_benchmark=False, embedded_worker=False)
    settings.ensure_home()
    upgrade(settings.database_url)
    register_dir(settings, bench)
    env = serve_env(settings, featbench_db_pool_size="2", featbench_db_max_overflow="0",
                    featbench_db_pool_timeout="2")
    server = Server(env, root / "serve.log", "--no-worker")
    server.start()
    try:
        shapes = json.loads((bench / "benchmark.json").read_text())["shapes"]
        yield Live(server, settings, shapes, _users(server.base, 3))
    finally:
        server.stop()


def bundle(path: Path, members: dict[str, bytes], track: str = "point-detection",
           stored: bool = False) -> Path:
    comp = zipfile.ZIP_STORED if stored else zipfile.ZIP_DEFLATED
    with zipfile.ZipFile(path, "w", compression=comp) as z:
        z.writestr("manifest.json", json.dumps({"track": track, "method": path.stem,
                                                "index_base": 0}))
        for name, data in members.items():
            z.writestr(name, data)
    return path


def small_points(shapes: list[dict[str, object]], skip: str = "") -> dict[str, bytes]:
    return {f"{s['id']}.pts": b"0\n1\n2\n" for s in shapes if s["id"] != skip}


def line_member(n_bytes: int, n_vertices: int, bad: bool = True) -> bytes:
    """About ``n_bytes`` of one random index per line (deflates about 2:1, within the ratio
    rule), the last one out of range if ``bad`` (invalid: no quota)."""
    idx = np.random.default_rng(n_bytes).integers(0, n_vertices, n_bytes // 4)
    text = ("\n".join(map(str, idx.tolist())) + "\n").encode()
    return text + (f"{n_vertices + 5}\n".encode() if bad else b"")


def _health_while(base: str, busy: threading.Event, answered: list[int]) -> None:
    with httpx.Client(timeout=60) as c:
        while busy.is_set():
            r = c.get(f"{base}/health")
            if busy.is_set():  # still running: the answer came while the attack ran
                answered.append(r.status_code)
            time.sleep(0.05)


# --- 1. validator memory and CPU amplification -----------------------------------------------

def test_three_concurrent_hostile_uploads_keep_the_server_small(live: Live,
                                                                tmp_path: Path) -> None:
    """Three uploads at once, each a 16 MiB member of one index per line made invalid by
    its last line: each is refused with the located index, and the server's RSS grows by
    less than 200 MB (it grew by ~2.7 GB before: a Python object per token)."""
    s0 = live.shapes[0]
    members = small_points(live.shapes, skip=str(s0["id"]))
    members[f"{s0['id']}.pts"] = line_member(16 * MiB, int(s0["n_vertices"]))  # type: ignore[arg-type]
    n_lines = members[f"{s0['id']}.pts"].count(b"\n")
    path = bundle(tmp_path / "line16.zip", members)
    assert path.stat().st_size < 16 * MiB / 2  # an amplification: a smaller upload
    pid = live.server.proc.pid  # type: ignore[union-attr]
    before = rss_mb(pid)
    peak = Peak(pid)
    peak.start()
    busy, answered = threading.Event(), []
    busy.set()
    poller = threading.Thread(target=_health_while, args=(live.server.base, busy, answered))
    results: list[httpx.Response] = []
    ups = [threading.Thread(target=lambda h=h: results.append(live.post(path, h)))
           for h in live.heads]
    poller.start()
    for t in ups:
        t.start()
    for t in ups:
        t.join()
    busy.clear()
    poller.join()
    growth = peak.stop() - before
    print(f"3 x line16: statuses {[r.status_code for r in results]}, server RSS {before:.0f} "
          f"MB + {growth:.0f} MB peak, /health answered {len(answered)} times meanwhile")
    assert [r.status_code for r in results] == [422, 422, 422]
    for r in results:
        [p] = r.json()["error"]["details"]["problems"]
        assert (p["code"], p["line"], p["column"]) == ("INDEX_OUT_OF_RANGE", n_lines, 1)
    assert growth < 200, f"the server grew by {growth:.0f} MB"
    assert answered and set(answered) == {200}


def test_compression_ratio_rule_covers_small_members(live: Live, tmp_path: Path) -> None:
    """55 members of 1 MiB of ``0\\n`` were validated for minutes (the ratio rule skipped
    members of 1 MiB or less); now every member over the ratio is refused before it is
    inflated."""
    members = {f"{s['id']}.pts": b"0\n" * (MiB // 2) for s in live.shapes}
    r = live.post(bundle(tmp_path / "zeros.zip", members))
    assert r.status_code == 422, r.text
    codes = {p["code"] for p in r.json()["error"]["details"]["problems"]}
    assert codes == {"COMPRESSION_RATIO"}


# --- 3. entry count ----------------------------------------------------------------------------

def test_a_bundle_with_many_extra_members_is_refused_and_not_stored(live: Live,
                                                                    tmp_path: Path) -> None:
    """A valid bundle plus 200,000 extra members was accepted and stored; the entry-count
    rule (3 x shapes + 1) refuses it from the zip's end record, before ``zipfile`` builds
    an object per entry."""
    path = tmp_path / "many.zip"
    bundle(path, small_points(live.shapes))
    with zipfile.ZipFile(path, "a", compression=zipfile.ZIP_STORED) as z:
        for i in range(200_000):
            z.writestr(f"x{i}.txt", b"")
    engine = sa.create_engine(live.settings.database_url)
    try:
        with engine.connect() as conn:
            n0 = conn.scalar(sa.select(sa.func.count()).select_from(Submission))
        r = live.post(path)
        assert r.status_code == 422, r.text
        [p] = r.json()["error"]["details"]["problems"]
        assert p["code"] == "TOO_MANY_MEMBERS" and "200005 members" in p["message"]
        with engine.connect() as conn:
            assert conn.scalar(sa.select(sa.func.count()).select_from(Submission)) == n0
    finally:
        engine.dispose()


def test_the_per_track_size_limit_applies_before_validation(tmp_path: Path) -> None:
    """An upload over its track's limit is a 413 before a byte of it is parsed (it was
    validated first, so a large invalid bundle got a 422 and cost the validation)."""
    from fastapi.testclient import TestClient

    from app.commands.service import register_dir
    from app.main import create_app
    from tests.conftest import write_tiny_benchmark
    from tests.service.conftest import Recorder, signup

    settings = Settings(home=tmp_path / "home", max_upload_bytes=64 * 1024,
                        build_default_benchmark=False, rate_api_anonymous=0,
                        rate_api_per_token=0, rate_login_per_ip=0, rate_login_per_account=0)
    settings.ensure_home()
    upgrade(settings.database_url)
    bench = write_tiny_benchmark(tmp_path)
    register_dir(settings, bench)
    shapes = json.loads((bench / "benchmark.json").read_text())["shapes"]
    members = small_points(shapes)
    members[f"{shapes[0]['id']}.pts"] = "\n".join(map(str, np.random.default_rng(0).integers(
        10**6, 10**7, 40_000).tolist())).encode()  # out of range, incompressible
    path = bundle(tmp_path / "big.zip", members, stored=True)
    app = create_app(settings, sender=Recorder())
    with TestClient(app) as c:
        h = signup(c, "big@x.org")
        with open(path, "rb") as f:
            r = c.post("/api/v1/submissions", headers=h, data={"benchmark": "tiny"},
                       files={"file": ("big.zip", f, "application/zip")})
    app.state.engine.dispose()
    assert r.status_code == 413, r.text


# --- 2. connection pool -----------------------------------------------------------------------

def test_slow_uploads_do_not_exhaust_the_connection_pool(live: Live, tmp_path: Path) -> None:
    """Twelve slow uploads at once against a pool of 2 connections (2 s timeout) and another
    user's ``GET /me/quota`` meanwhile: no 500 (each request held its connection through
    validation, so the others timed out with "QueuePool limit ... timed out")."""
    s0 = live.shapes[0]
    members = small_points(live.shapes, skip=str(s0["id"]))
    members[f"{s0['id']}.pts"] = line_member(4 * MiB, int(s0["n_vertices"]))  # type: ignore[arg-type]
    path = bundle(tmp_path / "slow.zip", members)
    codes: list[int] = []
    quota: list[int] = []
    busy = threading.Event()
    busy.set()

    def poll_quota() -> None:
        with httpx.Client(timeout=120) as c:
            while busy.is_set():
                quota.append(c.get(f"{live.server.base}/me/quota",
                                   headers=live.heads[2]).status_code)
                time.sleep(0.1)

    ups = [threading.Thread(target=lambda i=i: codes.append(
        live.post(path, live.heads[i % 2]).status_code)) for i in range(12)]
    q = threading.Thread(target=poll_quota)
    q.start()
    for t in ups:
        t.start()
    for t in ups:
        t.join()
    busy.clear()
    q.join()
    print(f"12 slow uploads: {sorted(codes)}; /me/quota meanwhile: {sorted(set(quota))} "
          f"x{len(quota)}")
    assert codes == [422] * 12
    assert quota and set(quota) == {200}


def test_a_timed_out_pool_is_a_503_with_retry_after(tmp_path: Path) -> None:
    """When every connection is taken (here: held by the test), a request waits
    ``DB_POOL_TIMEOUT`` and answers 503 with Retry-After, not 500."""
    from fastapi.testclient import TestClient

    from app.main import create_app
    from tests.service.conftest import Recorder, signup

    settings = Settings(home=tmp_path / "home", db_pool_size=1, db_max_overflow=0,
                        db_pool_timeout=0.5, build_default_benchmark=False,
                        rate_api_anonymous=0, rate_api_per_token=0, rate_login_per_ip=0,
                        rate_login_per_account=0)
    settings.ensure_home()
    upgrade(settings.database_url)
    app = create_app(settings, sender=Recorder())
    with TestClient(app, raise_server_exceptions=False) as c:
        h = signup(c, "pool@x.org")
        held = app.state.engine.connect()  # the pool's only connection
        try:
            r = c.get("/api/v1/me/quota", headers=h)
        finally:
            held.close()
        assert r.status_code == 503, r.text
        assert r.headers["retry-after"] == "5" and r.json()["error"]["code"] == "unavailable"
        assert c.get("/api/v1/me/quota", headers=h).status_code == 200
    app.state.engine.dispose()


# --- 5. the event loop ------------------------------------------------------------------------

def test_a_chunk_waiting_on_a_database_lock_does_not_freeze_the_server(live: Live) -> None:
    """A resumable-upload PUT whose commit waits on a SQLite write lock: ``/health`` is
    answered while it waits (the PUT ran its database work on the event loop, so the
    whole server froze until the lock was released)."""
    base, h = live.server.base, live.heads[1]
    body = b"x" * 1000
    import hashlib

    r = httpx.post(f"{base}/uploads", headers=h, timeout=30, json={
        "benchmark": "tiny", "size": len(body), "sha256": hashlib.sha256(body).hexdigest()})
    assert r.status_code == 201, r.text
    uid = r.json()["id"]
    locker = sa.create_engine(live.settings.database_url,
                              connect_args={"isolation_level": None})
    done = threading.Event()
    result: list[httpx.Response] = []

    def put() -> None:
        result.append(httpx.put(f"{base}/uploads/{uid}", headers={
            **h, "Content-Range": f"bytes 0-{len(body) - 1}/{len(body)}"},
            content=body, timeout=120))
        done.set()

    answered: list[int] = []
    with locker.connect() as conn:
        conn.exec_driver_sql("BEGIN IMMEDIATE")  # the database's write lock
        conn.exec_driver_sql("UPDATE upload_session SET updated_at = updated_at")
        t = threading.Thread(target=put)
        t.start()
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and len(answered) < 3:
            try:
                rr = httpx.get(f"{base}/health", timeout=1.5)
                if not done.is_set():
                    answered.append(rr.status_code)
            except httpx.TimeoutException:
                pass
            time.sleep(0.2)
        pending = not done.is_set()
        conn.exec_driver_sql("COMMIT")
    t.join()
    locker.dispose()
    assert pending, "the PUT did not wait on the lock: the test shows nothing"
    assert answered == [200, 200, 200]
    assert result[0].status_code == 200 and result[0].json()["offset"] == len(body)


# --- 4. infrastructure errors in the worker -----------------------------------------------------

WORKER_CHILD = r"""
import resource, sys
from app.config import Settings
from worker import tasks
import evaluation.evaluate, evaluation.io.formats  # everything imported before the limit
settings = Settings()
ctx = tasks.Context(settings)
ctx.sender = lambda send: None
ctx.session().close()
with open("/proc/self/status") as f:
    vm = [int(l.split()[1]) * 1024 for l in f if l.startswith("VmSize:")][0]
resource.setrlimit(resource.RLIMIT_AS, (vm + int(sys.argv[2]), resource.RLIM_INFINITY))
print(tasks.run_score(ctx, int(sys.argv[1]), 1))
"""


def test_memory_error_while_the_worker_reads_a_bundle_is_retried(tmp_path: Path) -> None:
    """A worker short of memory while it reads a (valid) bundle: the score is requeued as
    attempt 2 with the reason and nothing charged, never "the submission is invalid"
    (read_bundle turned the MemoryError into a problem of the submission).  The memory
    limit is real (``RLIMIT_AS`` on the worker process), nothing is mocked."""
    from fastapi.testclient import TestClient

    from app.commands.service import register_dir
    from app.main import create_app
    from tests.conftest import write_tiny_benchmark
    from tests.service.conftest import Recorder, signup
    from worker.local import settings_env

    settings = Settings(home=tmp_path / "home", build_default_benchmark=False,
                        rate_api_anonymous=0, rate_api_per_token=0, rate_login_per_ip=0,
                        rate_login_per_account=0, heartbeat_s=60)
    settings.ensure_home()
    upgrade(settings.database_url)
    bench = write_tiny_benchmark(tmp_path)
    register_dir(settings, bench)
    shapes = json.loads((bench / "benchmark.json").read_text())["shapes"]
    rng = np.random.default_rng(0)
    members = {f"{s['id']}.pts": b"0\n1\n2\n" for s in shapes}
    for s in shapes:  # 3 rows x 2M float32 per shape: 24 MB each, stored (incompressible)
        buf = io.BytesIO()
        np.save(buf, rng.random((3, 2_000_000), dtype=np.float32))
        members[f"{s['id']}.desc.npy"] = buf.getvalue()
    path = bundle(tmp_path / "desc.zip", members, track="point-description", stored=True)
    app = create_app(settings, sender=Recorder())
    with TestClient(app) as c:
        h = signup(c, "mem@x.org")
        with open(path, "rb") as f:
            r = c.post("/api/v1/submissions", headers=h, data={"benchmark": "tiny"},
                       files={"file": ("desc.zip", f, "application/zip")})
        assert r.status_code == 202, r.text
        sid = r.json()["id"]
    app.state.engine.dispose()
    env = {**os.environ, **settings_env(settings)}
    proc = subprocess.run([sys.executable, "-c", WORKER_CHILD, str(sid), str(40 * MiB)],
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    engine = sa.create_engine(settings.database_url)
    with engine.connect() as conn:
        state, attempt, error = conn.execute(sa.select(Score.state, Score.attempt,
                                                       Score.traceback)
                                             .where(Score.submission_id == sid)).one()
    engine.dispose()
    print(f"worker under RLIMIT_AS: {proc.stdout.strip()!r}; score {state} attempt {attempt}: "
          f"{error}")
    assert proc.stdout.strip().splitlines()[-1] == "requeued"
    assert (state, attempt) == ("queued", 2)
    assert "MemoryError" in (error or "") and "invalid" not in (error or "")
