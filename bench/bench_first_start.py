"""First start of ``featbench serve`` from an empty home, as a new user meets it.

Starts ``featbench serve`` (embedded default: SQLite, local storage, the two embedded
workers) on a fresh ``FEATBENCH_HOME`` and measures, against the real server:

- the first HTTP answer (any page) after the process started;
- the first-start build's progress as ``/health`` reports it, and when the benchmark is
  registered;
- a participant's point-detection submission (random 400 vertices per shape) uploaded
  ``--submit-after`` seconds after the start (or as soon as the benchmark exists, if later),
  and a second one a minute after the benchmark exists (the house worker is then deep in
  the baselines): seconds from upload to scored, the queue positions and stages each went
  through, and the baselines' state at that moment (how many scored, which are running);

then stops the server.  Prints the figures (and writes them with ``--json``).

    .venv/bin/python bench/bench_first_start.py [--submit-after 60] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_api import free_port  # noqa: E402

from evaluation.io.benchmark import BenchmarkDir  # noqa: E402
from evaluation.io.formats import write_bundle  # noqa: E402

PASSWORD = "correct horse battery"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", default=str(ROOT / "bench" / "out" / "first-start"),
                    help="scratch directory (its home/ is wiped first)")
    ap.add_argument("--submit-after", type=float, default=60.0, metavar="S",
                    help="upload this many seconds after the start (default 60)")
    ap.add_argument("--features", type=int, default=400, help="random points per shape")
    ap.add_argument("--timeout", type=float, default=900.0, help="give up after (s)")
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args()

    work = Path(args.work)
    home = work / "home"
    shutil.rmtree(home, ignore_errors=True)
    work.mkdir(parents=True, exist_ok=True)
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    env = {**os.environ, "FEATBENCH_HOME": str(home), "FEATBENCH_RATE_API_PER_TOKEN": "0",
           "FEATBENCH_RATE_API_ANONYMOUS": "0"}
    for k in ("FEATBENCH_DATABASE_URL", "FEATBENCH_BROKER_URL", "FEATBENCH_STORAGE_URL"):
        env.pop(k, None)
    log = open(work / "serve.log", "wb")  # noqa: SIM115
    load0 = os.getloadavg()
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--port", str(port)],
                            env=env, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    fig: dict[str, object] = {"load_before": [round(x, 2) for x in load0]}

    def since() -> float:
        return round(time.monotonic() - t0, 1)

    try:
        http = httpx.Client(base_url=base, timeout=30)
        while True:  # first HTTP answer, any page
            try:
                r = http.get("/")
                fig["first_answer_s"] = since()
                fig["first_answer_status"] = r.status_code
                fig["home_shows_preparing"] = "Preparing the benchmark" in r.text
                break
            except httpx.TransportError:
                if proc.poll() is not None:
                    raise SystemExit(f"serve exited with {proc.returncode}") from None
                if since() > 60:
                    raise SystemExit("no HTTP answer within 60 s") from None
                time.sleep(0.1)
        print(f"first HTTP answer after {fig['first_answer_s']} s "
              f"(status {fig['first_answer_status']}, preparing banner: "
              f"{fig['home_shows_preparing']})", flush=True)
        last_print = -1e9
        while True:  # the first-start build, as /health reports it
            h = http.get("/api/v1/health").json()
            h = h.get("error", {}).get("details", h)
            p = h.get("preparing")
            if p is None and http.get("/api/v1/benchmarks").json():
                fig["benchmark_ready_s"] = since()
                break
            if p is not None and p.get("state") == "failed":
                raise SystemExit(f"first start failed: {p.get('error')}")
            if time.monotonic() - last_print > 15:
                print(f"  {since():6.1f} s  health: preparing {p}", flush=True)
                last_print = time.monotonic()
            if since() > args.timeout:
                raise SystemExit("the benchmark was not ready in time")
            time.sleep(0.5)
        print(f"benchmark registered after {fig['benchmark_ready_s']} s", flush=True)

        assert http.post("/api/v1/users", json={"email": "ada@example.org",
                                                "password": PASSWORD}).status_code == 201
        token = http.post("/api/v1/tokens", json={"email": "ada@example.org",
                                                  "password": PASSWORD}).json()["token"]
        bench = BenchmarkDir(home / "benchmarks" / "default")
        rng = np.random.default_rng(0)
        pts = {s.id: rng.choice(s.n_vertices, min(args.features, s.n_vertices), replace=False)
               for s in bench.manifest.shapes}
        zpath = write_bundle(work / "participant.zip", "point-detection",
                             f"participant-random-{args.features}", points=pts)
        auth = {"Authorization": f"Bearer {token}"}

        def one(label: str, at_s: float) -> dict[str, object]:
            wait = at_s - since()
            if wait > 0:
                time.sleep(wait)
            out: dict[str, object] = {"upload_at_s": since()}
            t_up = time.monotonic()
            with open(zpath, "rb") as f:
                r = http.post("/api/v1/submissions", headers=auth,
                              data={"benchmark": bench.manifest.name},
                              files={"file": (zpath.name, f, "application/zip")})
            assert r.status_code == 202, r.text
            sid = r.json()["id"]
            seen: list[str] = []
            while True:
                body = http.get(f"/api/v1/submissions/{sid}", headers=auth).json()
                what = body["status"] + (f" position {body['position']}" if body.get("position")
                                         else "") + (f" ({body['stage']})" if body.get("stage")
                                                     else "")
                if not seen or seen[-1] != what:
                    seen.append(what)
                    print(f"  [{label}] {time.monotonic() - t_up:6.1f} s after upload: {what}",
                          flush=True)
                if body["status"] in ("scored", "failed", "cancelled"):
                    break
                if time.monotonic() - t_up > args.timeout:
                    raise SystemExit("the submission was not scored in time")
                time.sleep(0.25)
            out["upload_to_scored_s"] = round(time.monotonic() - t_up, 1)
            out["status"] = body["status"]
            out["kappa"] = body["result"]["summary"].get("kappa") if body.get("result") else None
            out["states_seen"] = seen
            h = http.get("/api/v1/health").json()
            out["health_at_scored"] = h.get("error", {}).get("details", h)
            home_html = http.get("/").text
            start = home_html.find("Baselines ")
            line = " ".join(home_html[start:start + 600].split()) if start >= 0 else ""
            out["home_baselines_line"] = (line.split("</p>")[0].replace("<strong>", "")
                                          .replace("</strong>", "").split("<span")[0]
                                          if line else None)
            q = out["health_at_scored"].get("queue", {})  # type: ignore[union-attr]
            print(f"[{label}] uploaded {out['upload_at_s']} s after start; {out['status']} "
                  f"after {out['upload_to_scored_s']} s (kappa {out['kappa']}); at that "
                  f"moment the home page said: {out['home_baselines_line']} (baseline runs "
                  f"running {q.get('baseline_runs_running')}, queued "
                  f"{q.get('baseline_runs_queued')}); load {os.getloadavg()[0]:.2f}",
                  flush=True)
            return out

        first = one("first", args.submit_after)
        fig.update(first)  # the headline figures are the first submission's
        fig["second"] = one("second", float(fig["benchmark_ready_s"]) + 60.0)  # type: ignore[arg-type]
        fig["load_after"] = [round(x, 2) for x in os.getloadavg()]
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
        log.close()
        if args.json:
            Path(args.json).write_text(json.dumps(fig, indent=1))
    second = fig.get("second") or {}
    ok = fig.get("first_answer_s", 1e9) <= 10 and all(  # type: ignore[operator]
        f.get("status") == "scored" and f.get("upload_to_scored_s", 1e9) <= 60  # type: ignore[union-attr,operator]
        for f in (fig, second))
    print(f"first HTTP answer {fig.get('first_answer_s')} s; benchmark ready "
          f"{fig.get('benchmark_ready_s')} s; upload -> scored {fig.get('upload_to_scored_s')} s "
          f"and {second.get('upload_to_scored_s')} s (total)")  # type: ignore[union-attr]
    print(f"goal (first answer <= 10 s, each scored <= 60 s after upload): "
          f"{'met' if ok else 'NOT met'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
