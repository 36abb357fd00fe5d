"""Shape-MSER (Litman, Bronstein, Bronstein, "Diffusion-geometric maximally stable component
detection in deformable shapes", Computers & Graphics 35(3), 2011); spec §2.4.

Independent implementation from the paper, label *re-implementation*.

1. Weights at t = ``t_units`` u^2 (u the shape unit), rescaled to [0, 1]:
   ``vw-hks``: f(v) = log HKS(v, t); ``ew-hks``: w(u, v) = log(1 / max(k_t(u, v), eps)),
   k_t = 1/A_c + sum_k exp(-lambda_k t) phi_k(u) phi_k(v) (the constant mode of the
   component included, so that k_t is the heat kernel).
2. Trees (higra): vw, the max-tree and the min-tree of f on the edge graph; ew, the
   canonical binary partition tree of w.  Areas: ``attribute_area`` with the lumped mass.
3. Stability (Matas et al.): q(C) = (A(C+) - A(C)) / A(C), C+ the highest ancestor within
   Delta = 0.05 altitude (binary lifting over the parent array); C is stable if q(C) is below
   its parent's and its children's q.
4. Filters: area in [1 %, 50 %] of A_tot, q <= 0.5, and of two regions whose area-weighted
   IoU exceeds 0.9 the one with the lower q is kept.  Score: 1 - q.

Tuning (spec: t set on michael0 to 8-15 null regions, then frozen): ``vw-hks`` uses
t = 65536 u^2 (512 u^2 gave 94 regions, 8192 u^2 75, 32768 u^2 29, 65536 u^2 15); at that t
the HKS is dominated by the first eigenfunctions, so the regions are limbs and extremities.
``ew-hks`` keeps 512 u^2: no t tried (512..131072 u^2) gave a candidate with q <= 0.5, so it
usually returns its fallback (the whole valid part) - a known problem.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from evaluation.methods.base import MethodConfig, RegionFeatures
from evaluation.methods.cache import MeshData, bump, eigenpairs, mesh_data
from evaluation.types import Shape

EPS = 1e-30  # floor of the heat kernel before the log


def _rescale(x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    x = np.where(np.isfinite(x), x, np.nan)
    lo, hi = np.nanmin(x), np.nanmax(x)
    out = (x - lo) / (hi - lo) if hi > lo else np.zeros_like(x)
    return np.where(np.isfinite(out), out, 1.0)


def highest_within(parents: npt.NDArray[np.int64], alt: npt.NDArray[np.float64],
                   delta: float) -> npt.NDArray[np.int64]:
    """For each node, its highest ancestor whose altitude differs by at most ``delta``.

    Altitudes are monotone along every leaf-to-root path, so binary lifting applies.
    """
    n = len(parents)
    ups = [parents.astype(np.int64)]
    while (1 << len(ups)) < n:
        ups.append(ups[-1][ups[-1]])
    cur = np.arange(n, dtype=np.int64)
    for up in reversed(ups):
        cand = up[cur]
        ok = np.abs(alt[cand] - alt) <= delta
        cur = np.where(ok, cand, cur)
    return cur


def stable_nodes(parents: npt.NDArray[np.int64], alt: npt.NDArray[np.float64],
                 area: npt.NDArray[np.float64], n_leaves: int, delta: float
                 ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """(non-leaf nodes that are locally most stable, their q)."""
    top = highest_within(parents, alt, delta)
    q = (area[top] - area) / np.maximum(area, 1e-300)
    nonroot = np.flatnonzero(parents != np.arange(len(parents)))
    child_min = np.full(len(parents), np.inf)
    np.minimum.at(child_min, parents[nonroot], q[nonroot])
    par_q = q[parents]
    par_q[parents == np.arange(len(parents))] = np.inf
    nodes = np.arange(n_leaves, len(parents))
    ok = (q[nodes] < par_q[nodes]) & (q[nodes] < child_min[nodes])
    return nodes[ok], q[nodes[ok]]


def _weights_graph(md: MeshData, k: int, t_units: float, kind: str):  # noqa: ANN202
    import higra as hg

    ep = eigenpairs(md, k)
    vid = ep.vertices
    remap = np.full(md.n, -1, np.int64)
    remap[vid] = np.arange(len(vid))
    e = remap[md.edges]
    g = hg.UndirectedGraph(len(vid))
    g.add_edges(e[:, 0], e[:, 1])
    t = t_units * md.unit**2
    decay = np.exp(-ep.evals * t)
    phi = ep.evecs.astype(np.float64)
    if kind == "vw-hks":
        with np.errstate(divide="ignore"):
            f = np.log((phi**2) @ decay)
        return g, _rescale(f), ep
    if kind == "ew-hks":
        comp_area = np.bincount(md.components[vid], weights=ep.mass)
        kt = (phi[e[:, 0]] * phi[e[:, 1]]) @ decay + 1.0 / comp_area[md.components[vid][e[:, 0]]]
        return g, _rescale(np.log(1.0 / np.maximum(kt, EPS))), ep
    raise ValueError(f"unknown weights {kind!r}")


@dataclass(frozen=True)
class ShapeMSER:
    """Shape-MSER region detector; ``config``: ``weights`` (vw-hks|ew-hks), ``t_units``,
    ``k``, ``delta``, ``min_area``, ``max_area``, ``max_q``, ``max_iou``."""

    config: MethodConfig

    def detect(self, shape: Shape, rng: np.random.Generator) -> RegionFeatures:
        import higra as hg

        md = mesh_data(shape)
        if not len(md.valid_idx):
            return RegionFeatures([], np.zeros(0))
        c = self.config
        g, w, ep = _weights_graph(md, int(c["k"]), float(c["t_units"]), c["weights"])
        trees = ([hg.component_tree_max_tree(g, w), hg.component_tree_min_tree(g, w)]
                 if c["weights"] == "vw-hks" else [hg.bpt_canonical(g, w)])
        a_tot = float(ep.mass.sum())
        regions: list[npt.NDArray[np.int64]] = []
        scores: list[float] = []
        for res in trees:
            tree, alt = res[0], np.asarray(res[1], dtype=np.float64)
            par = np.asarray(tree.parents(), dtype=np.int64)
            area = np.asarray(hg.attribute_area(tree, vertex_area=ep.mass), dtype=np.float64)
            nodes, q = stable_nodes(par, alt, area, tree.num_leaves(), float(c["delta"]))
            frac = area[nodes] / a_tot
            keep = (frac >= c["min_area"]) & (frac <= c["max_area"]) & (q <= c["max_q"])
            for node, qq in nested_dedupe(par, area, nodes[keep], q[keep], float(c["max_iou"])):
                sub, node_map = tree.sub_tree(int(node))
                leaves = np.asarray(node_map[: sub.num_leaves()], dtype=np.int64)
                regions.append(np.sort(ep.vertices[leaves]))
                scores.append(1.0 - qq)
        if not regions:
            bump("fallback_feature")
            regions, scores = [md.valid_idx.copy()], [0.0]
        return RegionFeatures(regions, np.asarray(scores))


def nested_dedupe(parents: npt.NDArray[np.int64], area: npt.NDArray[np.float64],
                  nodes: npt.NDArray[np.int64], q: npt.NDArray[np.float64], max_iou: float
                  ) -> list[tuple[int, float]]:
    """Greedy by increasing q: drop a node nested with a kept one at IoU > ``max_iou``.

    Two regions of one component tree are nested or disjoint, so their IoU is the ratio of
    their areas; conflicts are found by walking each candidate's ancestors while the ratio
    stays above ``max_iou``.  (Regions of the max-tree and of the min-tree are not compared.)
    """
    is_cand = np.full(len(parents), -1, np.int64)
    is_cand[nodes] = np.arange(len(nodes))
    conflicts: list[set[int]] = [set() for _ in nodes]
    cur = nodes.copy()
    active = np.arange(len(nodes))
    while len(active):
        nxt = parents[cur[active]]
        moved = nxt != cur[active]
        active, nxt = active[moved], nxt[moved]
        near = area[nodes[active]] / np.maximum(area[nxt], 1e-300) > max_iou
        active, nxt = active[near], nxt[near]
        cur[active] = nxt
        hit = is_cand[nxt] >= 0
        for i, j in zip(active[hit], is_cand[nxt[hit]], strict=True):
            conflicts[int(i)].add(int(j))
            conflicts[int(j)].add(int(i))
    kept: list[tuple[int, float]] = []
    taken: set[int] = set()
    for i in np.lexsort((nodes, q)):
        if not conflicts[int(i)] & taken:
            taken.add(int(i))
            kept.append((int(nodes[i]), float(q[i])))
    return kept
