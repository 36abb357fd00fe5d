"""Rank intervals and tiers from the paired bootstrap over shapes."""

from __future__ import annotations

import numpy as np

from evaluation.ranking import average_point, average_replicates, paired_p, rank_board


def records(values: dict[str, float], classes=("isometry", "noise", "holes")) -> list[dict]:
    out = []
    for cls in classes:
        for k in range(1, 6):
            sid = f"b.{cls}.{k}"
            out.append({"shape": sid, "null": "b.null.0", "class": cls, "strength": k,
                        "kappa": values[sid]})
    return out


def method(rng: np.random.Generator, level: float, spread: float = 0.05) -> dict[str, float]:
    return {f"b.{c}.{k}": level + spread * rng.standard_normal()
            for c in ("isometry", "noise", "holes") for k in range(1, 6)}


def board(methods: dict[str, list[dict]], higher: bool = True):
    reps = {n: average_replicates(r, "kappa", protocol="p", benchmark="b")
            for n, r in methods.items()}
    points = {n: float(np.mean([np.mean([x["kappa"] for x in r if x["class"] == c])
                                for c in ("isometry", "noise", "holes")]))
              for n, r in methods.items()}
    return rank_board(reps, points, higher_is_better=higher), reps, points


def test_replicates_are_paired_and_centred() -> None:
    r = np.random.default_rng(0)
    a = records(method(r, 0.5))
    shifted = [{**x, "kappa": x["kappa"] + 0.1} for x in a]
    ra = average_replicates(a, "kappa", protocol="p", benchmark="b")
    rb = average_replicates(shifted, "kappa", protocol="p", benchmark="b")
    np.testing.assert_allclose(rb - ra, 0.1, atol=1e-12)  # the same draws for both
    point = np.mean([np.mean([x["kappa"] for x in a if x["class"] == c])
                     for c in ("isometry", "noise", "holes")])
    assert abs(np.mean(ra) - point) < 0.01
    assert np.std(ra) > 0
    # a different benchmark name gives other draws
    rc = average_replicates(a, "kappa", protocol="p", benchmark="other")
    assert not np.array_equal(ra, rc)


def test_intervals_contain_the_point_rank_and_duplicates_share_a_tier() -> None:
    r = np.random.default_rng(1)
    a = records(method(r, 0.80))
    methods = {"a": a, "a-again": [dict(x) for x in a], "b": records(method(r, 0.60)),
               "c": records(method(r, 0.59)), "d": records(method(r, 0.10))}
    out, _, _ = board(methods)
    for name, row in out.items():
        lo, hi = row["rank_interval"]
        assert lo <= row["rank"] <= hi, name
    assert out["a"]["rank"] == out["a-again"]["rank"] == 1  # tied: both first
    assert out["a"]["tier"] == out["a-again"]["tier"] == 1
    assert out["a-again"]["p_vs_tier_best"] == 1.0
    assert out["b"]["tier"] == out["c"]["tier"] == 2  # indistinguishable from each other
    assert out["d"]["tier"] == 3
    assert out["d"]["rank"] == 5 and out["d"]["rank_interval"] == [5, 5]


def test_lower_is_better_boards_rank_the_other_way() -> None:
    r = np.random.default_rng(2)
    methods = {"good": records(method(r, 0.2)), "bad": records(method(r, 0.9))}
    out, _, _ = board(methods, higher=False)
    assert out["good"]["rank"] == 1 and out["bad"]["rank"] == 2
    assert out["good"]["tier"] == 1 and out["bad"]["tier"] == 2


def test_methods_without_a_value_are_unranked() -> None:
    out = rank_board({"a": np.ones(10)}, {"a": 0.5, "none": None}, higher_is_better=True)
    assert out["none"] == {"rank": None, "rank_interval": None, "key_interval": None,
                           "tier": None, "p_vs_tier_best": None}
    assert out["a"]["rank"] == 1 and out["a"]["tier"] == 1


def test_paired_p() -> None:
    assert paired_p(np.zeros(100)) == 1.0
    assert paired_p(np.ones(100)) == 0.0
    assert paired_p(np.r_[np.ones(90), -np.ones(10)]) == 0.2


def test_average_point_is_the_tables_average() -> None:
    r = np.random.default_rng(3)
    a = records(method(r, 0.5))
    expect = np.mean([np.mean([x["kappa"] for x in a if x["class"] == c])
                      for c in ("isometry", "noise", "holes")])
    assert average_point(a, "kappa") == expect
    a[0]["kappa"] = None  # skipped like the tables skip NaN
    assert average_point(a, "kappa") is not None
