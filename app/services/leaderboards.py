"""Leaderboards (B1, B3-B5): one per (benchmark, track), a row per method.

Each method shows its latest scored submission under the current evaluator version and the
benchmark's active hash (versions are never mixed).  Rows are ranked by the track's key in
its direction on values rounded to the 2 decimals shown; equal values share a rank
(1, 2, 2, 4) and list fewer ``#points`` first, then by name.  Submission time is never used.
"""

from __future__ import annotations

import csv
import io
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import Method, Score, State, Submission
from app.services import benchmarks
from app.services.errors import NotFound, ServiceError
from evaluation.protocol import PROTOCOL
from evaluation.version import EVALUATOR_VERSION

TRACKS = ("point-detection", "region-detection", "point-description", "region-description",
          "dense-description")
#: Ranking key and whether higher is better, per track (B4: kappa for point detection;
#: the description tracks' headline is the mean normalised distance, lower is better).
RANKING = {"point-detection": ("kappa", True), "region-detection": ("headline", True),
           "point-description": ("headline", False), "region-description": ("headline", False),
           "dense-description": ("headline", False)}


def _row(method: Method, sub: Submission, score: Score) -> dict[str, Any]:
    result = score.result or {}
    table = result.get("table", {})
    last = (table.get("columns") or [None])[-1]
    per_class = {cls: vals.get(last) for cls, vals in table.get("rows", {}).items()}
    return {"method": method.name, "is_baseline": method.is_baseline,
            "owner_id": method.owner_id, "submission_id": sub.id,
            "headline": score.headline, "kappa": score.kappa,
            "n_points": score.mean_n_features, "per_class": per_class,
            "evaluator_version": score.evaluator_version, "protocol": score.protocol,
            "benchmark_hash": score.benchmark_hash,
            "date": score.finished_at.isoformat() if score.finished_at else None}


def board(session: Session, benchmark_name: str, track: str) -> dict[str, Any]:
    if track not in TRACKS:
        raise NotFound(f"no track {track!r}")
    bench = benchmarks.active(session, benchmark_name)
    q = (select(Method, Submission, Score).join(Submission, Submission.method_id == Method.id)
         .join(Score, Score.submission_id == Submission.id)
         .where(Submission.benchmark_id == bench.id, Submission.track == track,
                Method.track == track, Score.state == State.scored,
                Score.evaluator_version == EVALUATOR_VERSION, Score.protocol == PROTOCOL,
                Score.benchmark_hash == bench.benchmark_hash,
                Method.is_public.is_(True) | Method.is_baseline.is_(True))
         .order_by(Submission.id.desc()))
    latest: dict[int, dict[str, Any]] = {}
    for method, sub, score in session.execute(q).all():
        latest.setdefault(method.id, _row(method, sub, score))
    key, higher = RANKING[track]
    return {"benchmark": bench.name, "benchmark_hash": bench.benchmark_hash,
            "benchmark_version": bench.version, "track": track, "protocol": PROTOCOL,
            "evaluator_version": EVALUATOR_VERSION, "ranking_key": key,
            "higher_is_better": higher, "rows": rank(list(latest.values()), key, higher)}


def rank(rows: list[dict[str, Any]], key: str, higher: bool) -> list[dict[str, Any]]:
    """Rank on the 2-decimal value; ties share a rank; then fewer points, then name (B5)."""
    def shown(r: dict[str, Any]) -> float | None:
        v = r.get(key)
        return None if v is None else round(float(v), 2)

    def sort_key(r: dict[str, Any]) -> tuple[Any, ...]:
        v = shown(r)
        missing = v is None
        val = 0.0 if v is None else (-v if higher else v)
        return (missing, val, r.get("n_points") or 0.0, r["method"])

    out = sorted(rows, key=sort_key)
    for i, r in enumerate(out):
        prev = out[i - 1] if i else None
        r["rank"] = prev["rank"] if prev is not None and shown(prev) == shown(r) else i + 1
    return out


SORTABLE = ("rank", "method", "headline", "kappa", "n_points", "date")


def sort_rows(data: dict[str, Any], sort: str = "rank", order: str = "asc") -> dict[str, Any]:
    """Order rows by a column (B3: server-side); the ranks themselves do not change."""
    classes = {c for r in data["rows"] for c in r["per_class"]}
    if sort not in SORTABLE and sort not in classes:
        raise ServiceError(f"cannot sort by {sort!r}", allowed=[*SORTABLE, *sorted(classes)])

    def key(r: dict[str, Any]) -> tuple[bool, Any]:
        v = r["per_class"].get(sort) if sort in classes else r.get(sort)
        return (v is None, v if v is not None else 0)

    rows = sorted(data["rows"], key=key, reverse=order == "desc")
    if order == "desc":  # keep missing values last either way
        rows = [r for r in rows if key(r)[0] is False] + [r for r in rows if key(r)[0]]
    return {**data, "rows": rows}


def _classes(data: dict[str, Any]) -> list[str]:
    return sorted({c for r in data["rows"] for c in r["per_class"]})


def _tex(text: object) -> str:
    out = str(text).replace("\\", "\0")
    for a, b in (("&", r"\&"), ("%", r"\%"), ("#", r"\#"), ("_", r"\_"), ("$", r"\$"),
                 ("{", r"\{"), ("}", r"\}")):
        out = out.replace(a, b)
    return out.replace("\0", r"\textbackslash{}")


def _num(v: float | None) -> str:
    return "--" if v is None else f"{v:.2f}"


def to_latex(data: dict[str, Any]) -> str:
    """A booktabs table stating protocol, evaluator version and benchmark hash (B8)."""
    classes = _classes(data)
    head = ["Rank", "Method", "Headline", r"$\kappa$", r"\#points", *map(_tex, classes)]
    lines = [f"% featbench board: {_tex(data['benchmark'])} v{data['benchmark_version']}, "
             f"{data['track']}; protocol {data['protocol']}; evaluator "
             f"{data['evaluator_version']}; benchmark {data['benchmark_hash']}",
             r"\begin{tabular}{rl" + "r" * (len(head) - 2) + "}", r"\toprule",
             " & ".join(head) + r" \\", r"\midrule"]
    for r in data["rows"]:
        name = _tex(r["method"]) + (r" (baseline)" if r["is_baseline"] else "")
        cells = [str(r["rank"]), name, _num(r["headline"]), _num(r["kappa"]),
                 "--" if r["n_points"] is None else f"{r['n_points']:.1f}",
                 *(_num(r["per_class"].get(c)) for c in classes)]
        lines.append(" & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


def to_csv(data: dict[str, Any]) -> str:
    classes = sorted({c for r in data["rows"] for c in r["per_class"]})
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["rank", "method", "is_baseline", "headline", "kappa", "n_points", *classes,
                "evaluator_version", "date"])
    for r in data["rows"]:
        w.writerow([r["rank"], r["method"], r["is_baseline"], r["headline"], r["kappa"],
                    r["n_points"], *(r["per_class"].get(c) for c in classes),
                    r["evaluator_version"], r["date"]])
    return buf.getvalue()
