"""The embedded worker of ``featbench serve`` (platform.md L8): a real Celery worker process.

It runs ``featbench worker --beat`` as a child process with the same environment, so it uses
the same Settings (the serverless broker by default), the same tasks and the reaper.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Mapping
from typing import IO

from app.config import Settings
from app.services import dispatch


def settings_env(settings: Settings) -> dict[str, str]:
    """The FEATBENCH_* variables that reproduce ``settings`` in a child process."""
    return {"FEATBENCH_HOME": str(settings.home),
            "FEATBENCH_DATABASE_URL": settings.database_url,
            "FEATBENCH_BROKER_URL": settings.broker_url,
            "FEATBENCH_STORAGE_URL": settings.storage_url,
            "FEATBENCH_BROKER_PREFIX": settings.broker_prefix,
            "FEATBENCH_HEARTBEAT_S": str(settings.heartbeat_s),
            "FEATBENCH_MAX_ATTEMPTS": str(settings.max_attempts),
            "FEATBENCH_TASK_TIME_LIMIT": str(settings.task_time_limit),
            "FEATBENCH_VISIBILITY_TIMEOUT": str(settings.visibility_timeout),
            "FEATBENCH_REAPER_INTERVAL_S": str(settings.reaper_interval_s),
            "FEATBENCH_RETRY_BACKOFF_S": str(settings.retry_backoff_s),
            "FEATBENCH_WORKER_CONCURRENCY": str(settings.worker_concurrency),
            "FEATBENCH_DEBUG_SCORE_DELAY_S": str(settings.debug_score_delay_s)}


def start(settings: Settings, *, beat: bool = True, extra_env: Mapping[str, str] | None = None,
          loglevel: str = "warning", log: IO[bytes] | None = None) -> subprocess.Popen[bytes]:
    dispatch.prepare_broker(settings)
    env = {**os.environ, **settings_env(settings), **dict(extra_env or {})}
    cmd = [sys.executable, "-m", "app.cli", "worker", "--loglevel", loglevel]
    if beat:
        cmd.append("--beat")
    return subprocess.Popen(cmd, env=env, start_new_session=True, stdout=log,
                            stderr=subprocess.STDOUT if log is not None else None)


def stop(proc: subprocess.Popen[bytes], timeout: float = 20.0) -> int:
    """Warm shutdown (SIGTERM), then SIGKILL of the worker's process group."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
    return proc.returncode
