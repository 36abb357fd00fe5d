"""Command-line progress off a terminal: plain lines, at most one per interval, and the end."""

from __future__ import annotations

import io

from app.progress import Progress


def test_lines_off_a_terminal_are_periodic_and_end_with_the_total() -> None:
    out = io.StringIO()
    with Progress("building (shapes)", 55, stream=out, every_s=3600.0, tty=False) as bar:
        for k in range(56):
            bar.update(k, detail=f"human.noise.{k % 5 + 1}")
    lines = out.getvalue().splitlines()
    # the first update prints, the next 54 fall inside the interval, the last (55/55) prints
    assert [ln.rsplit(" (", 1)[0] for ln in lines] == ["building (shapes): 0/55 human.noise.1",
                                                   "building (shapes): 55/55 human.noise.1"]


def test_every_update_prints_when_the_interval_is_zero() -> None:
    out = io.StringIO()
    bar = Progress("scoring shapes", stream=out, every_s=0.0, tty=False)
    bar.update(1, 3)
    bar.update(2)
    bar.close()  # 2 < 3: a last line says where it stopped
    assert [ln.split(" (")[0] for ln in out.getvalue().splitlines()] == [
        "scoring shapes: 1/3", "scoring shapes: 2/3", "scoring shapes: 2/3"]
