"""Located problems found in inputs (submissions, benchmark directories, meshes)."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class Problem:
    """One problem with an input, located as precisely as possible.

    Attributes
    ----------
    code : str
        Stable machine-readable code, e.g. ``"INDEX_OUT_OF_RANGE"``.
    message : str
        Human-readable explanation, naming the offending value.
    severity : str
        ``"error"`` (the submission cannot be scored) or ``"warning"``.
    shape_id, file : str or None
        The shape and the file (bundle member name) concerned.
    line, column : int or None
        1-based line (or row) and column (token) in ``file``.
    """

    code: str
    message: str
    severity: str = "error"
    shape_id: str | None = None
    file: str | None = None
    line: int | None = None
    column: int | None = None

    def to_dict(self) -> dict[str, object]:
        return asdict(self)

    def location(self) -> str:
        parts = []
        if self.file:
            loc = self.file
            if self.line is not None:
                loc += f":{self.line}"
                if self.column is not None:
                    loc += f":{self.column}"
            parts.append(loc)
        if self.shape_id and (not self.file or self.shape_id not in self.file):
            parts.append(f"shape {self.shape_id}")
        return ", ".join(parts) or "submission"

    def __str__(self) -> str:
        return f"{self.severity}: {self.location()}: [{self.code}] {self.message}"


class InvalidInput(Exception):
    """Raised when an input cannot be used; carries every problem found."""

    def __init__(self, problems: list[Problem]):
        self.problems = list(problems)
        first = self.problems[0] if self.problems else None
        super().__init__(
            f"{len(self.problems)} problem(s); first: {first}" if first else "invalid input"
        )


class BenchmarkError(Exception):
    """A benchmark directory is missing files or is inconsistent (organiser error)."""


class ReadFailure(Exception):
    """Reading an input failed on our side (out of memory, a disk or I/O error), not
    because of its content: callers retry or answer "unavailable", never "invalid"."""
