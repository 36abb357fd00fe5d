"""Progress of long command-line work: a bar on a terminal, periodic lines otherwise.

``featbench demo``, ``baseline``, ``dataset build``, ``evaluate`` and ``submit`` report
through :class:`Progress`; with stderr on a terminal it draws a rich bar, otherwise (a log
file, CI, a pipe) it prints one plain line at most every ``every_s`` seconds and at the end,
so a long run is never silent.
"""

from __future__ import annotations

import sys
import time
from typing import IO, Any


class Progress:
    """``update(done, total, detail)`` as work advances; ``close()`` (or ``with``) at the end."""

    def __init__(self, label: str, total: int | None = None, *, stream: IO[str] | None = None,
                 every_s: float = 10.0, tty: bool | None = None) -> None:
        self.label, self.total = label, total
        self.stream = stream if stream is not None else sys.stderr
        self.every_s = every_s
        self.tty = self.stream.isatty() if tty is None else tty
        self.t0 = time.monotonic()
        self._last_line = -float("inf")
        self._done = 0
        self._detail = ""
        self._bar: Any = None
        self._task: Any = None
        if self.tty:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                TextColumn,
                TimeElapsedColumn,
            )
            from rich.progress import Progress as RichProgress

            self._bar = RichProgress(TextColumn("{task.description}"), BarColumn(),
                                     MofNCompleteColumn(), TextColumn("{task.fields[detail]}"),
                                     TimeElapsedColumn(), console=Console(file=self.stream))
            self._bar.start()
            self._task = self._bar.add_task(label, total=total, detail="")

    def update(self, done: int, total: int | None = None, detail: str = "") -> None:
        if total is not None:
            self.total = total
        self._done, self._detail = done, detail
        if self._bar is not None:
            self._bar.update(self._task, completed=done, total=self.total, detail=detail)
            return
        now = time.monotonic()
        if now - self._last_line >= self.every_s or (self.total and done >= self.total):
            self._line(now)

    def _line(self, now: float) -> None:
        of = f"/{self.total}" if self.total else ""
        detail = f" {self._detail}" if self._detail else ""
        print(f"{self.label}: {self._done}{of}{detail} ({now - self.t0:.0f} s)",
              file=self.stream, flush=True)
        self._last_line = now

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
        elif self._last_line < 0 or (self._done < (self.total or 0)):
            self._line(time.monotonic())

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
