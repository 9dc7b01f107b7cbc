"""The neighbour graph: which beta-arm capsules can ever touch.

Two positioners are neighbours when their bases are closer than the sum of
their swept radii (``l_alpha + l_beta + buffer``); a positioner and a fiducial
when the base is closer than the swept radius plus the fiducial radius.
Pairs come from :class:`scipy.spatial.cKDTree`, never from all-pairs loops.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .scenario import Fiducials, Positioners


@dataclass(frozen=True)
class NeighbourGraph:
    """pairs (P, 2) int positioner rows with ``i < j``, sorted;
    fiducial_pairs (K, 2) int ``[positioner row, fiducial row]``;
    indptr (N + 1,), indices (2 P,): CSR adjacency (neighbour rows of row i
    are ``indices[indptr[i]:indptr[i + 1]]``); fiducials: those the fiducial rows
    index (None: none given)."""

    n: int
    pairs: np.ndarray
    fiducial_pairs: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    fiducials: Fiducials | None = None

    def neighbours(self, i: int) -> np.ndarray:
        """Rows of the neighbours of positioner row ``i``."""
        return self.indices[self.indptr[i]:self.indptr[i + 1]]

    def with_neighbours(self, rows: np.ndarray) -> np.ndarray:
        """Sorted rows ``rows`` and the rows of all their neighbours."""
        rows = np.asarray(rows, dtype=np.int64)
        return np.union1d(rows, np.concatenate([self.neighbours(int(r)) for r in rows]
                                               + [rows[:0]]))

    def subgraph(self, rows: np.ndarray) -> tuple[NeighbourGraph, np.ndarray]:
        """The graph of the positioners ``rows`` (sorted) alone, numbered 0 to
        len(rows) - 1 in that order, and the index into ``pairs`` of each of its
        pairs."""
        rows = np.asarray(rows, dtype=np.int64)
        local = np.full(self.n, -1, dtype=np.int64)
        local[rows] = np.arange(len(rows))
        a, b = local[self.pairs[:, 0]], local[self.pairs[:, 1]]
        keep = np.flatnonzero((a >= 0) & (b >= 0))
        pairs = np.column_stack([a[keep], b[keep]])     # still sorted: rows are
        fid = local[self.fiducial_pairs[:, 0]]
        fid_pairs = np.column_stack([fid, self.fiducial_pairs[:, 1]])[fid >= 0]
        indptr, indices = _csr(len(rows), pairs)
        return NeighbourGraph(n=len(rows), pairs=pairs, fiducial_pairs=fid_pairs,
                              indptr=indptr, indices=indices, fiducials=self.fiducials), keep

    @property
    def degree(self) -> np.ndarray:
        """(N,) number of neighbours of each positioner."""
        return np.diff(self.indptr)


def swept_radius(pos: Positioners) -> np.ndarray:
    """(N,) mm: radius around the base that the beta-arm capsule can reach."""
    return pos.l_alpha + pos.l_beta + pos.buffer


def neighbour_graph(pos: Positioners, fiducials: Fiducials | None = None,
                    margin: float = 0.0) -> NeighbourGraph:
    """Build the graph; ``margin`` (mm) widens every reach (for safety margins)."""
    reach = swept_radius(pos) + margin
    tree = cKDTree(pos.base)
    pairs = tree.query_pairs(r=2.0 * float(reach.max()), output_type="ndarray")
    if len(pairs):
        gap = np.linalg.norm(pos.base[pairs[:, 0]] - pos.base[pairs[:, 1]], axis=1)
        pairs = pairs[gap < reach[pairs[:, 0]] + reach[pairs[:, 1]]]
        pairs = np.sort(pairs, axis=1)
        pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    pairs = pairs.reshape(-1, 2).astype(np.int64)
    fid_pairs = _fiducial_pairs(pos, tree, reach, fiducials)
    indptr, indices = _csr(pos.n, pairs)
    return NeighbourGraph(n=pos.n, pairs=pairs, fiducial_pairs=fid_pairs,
                          indptr=indptr, indices=indices, fiducials=fiducials)


def _fiducial_pairs(pos: Positioners, tree: cKDTree, reach: np.ndarray,
                    fiducials: Fiducials | None) -> np.ndarray:
    if fiducials is None or fiducials.f == 0:
        return np.empty((0, 2), dtype=np.int64)
    far = float(reach.max() + fiducials.radius.max())
    found = tree.sparse_distance_matrix(cKDTree(fiducials.xy), far, output_type="ndarray")
    i, k, dist = found["i"], found["j"], found["v"]
    keep = dist < reach[i] + fiducials.radius[k]
    out = np.stack([i[keep], k[keep]], axis=1).astype(np.int64)
    return out[np.lexsort((out[:, 1], out[:, 0]))]


def _csr(n: int, pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    both = np.concatenate([pairs, pairs[:, ::-1]])
    order = np.lexsort((both[:, 1], both[:, 0]))
    both = both[order]
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.add.at(indptr, both[:, 0] + 1, 1)
    return np.cumsum(indptr), both[:, 1].copy()


#: A pair is *adjacent* (the paper's neighbourhood: the six nearest on a hexagonal
#: grid) when its base distance is within this factor of the shorter of the two
#: positioners' nearest-neighbour distances; the next hex ring is sqrt(3) away.
ADJACENT_FACTOR = 1.25


def adjacent_pairs(pos: Positioners, graph: NeighbourGraph) -> np.ndarray:
    """(A, 2) rows of ``graph.pairs`` that are adjacent (see :data:`ADJACENT_FACTOR`)."""
    if not len(graph.pairs):
        return graph.pairs
    i, j = graph.pairs[:, 0], graph.pairs[:, 1]
    gap = np.linalg.norm(pos.base[i] - pos.base[j], axis=1)
    nearest = np.full(pos.n, np.inf)
    np.minimum.at(nearest, i, gap)
    np.minimum.at(nearest, j, gap)
    return graph.pairs[gap <= ADJACENT_FACTOR * np.minimum(nearest[i], nearest[j])]
