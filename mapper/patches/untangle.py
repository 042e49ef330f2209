"""Untangling patch by patch (ours, as poricov.mapper.untangle): move the vertices of flipped faces, and
their one-ring, to the uniform (Tutte) average of their neighbours until no face is flipped.

Each round, every patch finds its own flipped faces; the interface vertices of those faces are
flagged to the neighbouring patches (so the one-ring is the global one); a patch moves its
private vertices in the region Gauss–Seidel style (ascending id) with the interface held; then
every interface vertex in the region moves to the mean of all its neighbours, from per-patch
partial sums over the edges a patch owns (an edge shared by two patches is counted by the lower
id), summed by the vertex's owner (the lowest patch id holding it) and sent back to every patch
that holds it. Boundary vertices never move. Sums go in ascending sender id, so the result does
not depend on the order messages arrive in. With no flipped face the map is returned unchanged,
as poricov.mapper.untangle does (the two differ only in the order vertices move in).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from poricov.mapper.mesh import SurfaceMesh
from poricov.mapper.untangle import signed_area

from .messages import InterfaceValues, Ledger, PartialSums, sorted_by_sender


class _PatchView:
    """What one patch holds: its faces, vertices, local adjacency, owned edges, shared vertices."""

    def __init__(self, p, shared: np.ndarray, fixed: np.ndarray, edge_owner: dict):
        self.id = p.id
        self.vertices = p.vertices
        self.F = p.F
        n = p.vertices.size
        e = np.unique(np.sort(np.concatenate([p.F[:, [0, 1]], p.F[:, [1, 2]], p.F[:, [2, 0]]]), axis=1), axis=0)
        A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
        self.A = ((A + A.T) > 0).astype(float).tocsr()
        g = p.vertices[e]
        own = np.array([edge_owner[(int(a), int(b))] == p.id for a, b in g], bool)
        Ao = sp.coo_matrix((np.ones(int(own.sum())), (e[own, 0], e[own, 1])), shape=(n, n))
        self.A_own = (Ao + Ao.T).tocsr()  # the edges this patch counts in interface sums
        self.shared = shared[p.vertices]
        self.movable = ~fixed[p.vertices]


def decomposed_untangle(mesh: SurfaceMesh, decomposition, W: np.ndarray, ledger: Ledger | None = None,
                        max_sweeps: int = 200) -> tuple[np.ndarray, int]:
    """(W', flipped faces left), patch by patch (see the module doc). W : (n, 2)."""
    F = mesh.faces
    n = mesh.n_vertices
    patches = decomposition.patches
    cnt = np.zeros(n, np.int64)
    owner = np.full(n, -1, np.int64)
    for p in reversed(patches):
        cnt[p.vertices] += 1
        owner[p.vertices] = p.id
    shared = cnt > 1
    fixed = np.zeros(n, bool)
    fixed[mesh.boundary_vertices] = True
    edge_owner: dict = {}
    for p in patches:  # ascending id: the first patch to hold an edge owns it
        g = np.sort(p.vertices[np.concatenate([p.F[:, [0, 1]], p.F[:, [1, 2]], p.F[:, [2, 0]]])], axis=1)
        for a, b in g.tolist():
            edge_owner.setdefault((a, b), p.id)
    views = [_PatchView(p, shared, fixed, edge_owner) for p in patches]
    W = np.array(W, dtype=float, copy=True)
    local = [W[v.vertices].copy() for v in views]  # each patch's copy of its positions

    def exchange(stage, msgs):
        return ledger.exchange(stage, msgs) if ledger is not None else sorted_by_sender(msgs)

    def flipped():
        bad = [np.flatnonzero(signed_area(local[i], v.F) <= 0) for i, v in enumerate(views)]
        total = exchange("untangle: flipped-face counts", [PartialSums(v.id, np.array([float(b.size)])) for v, b in zip(views, bad)])
        return bad, int(sum(m.values[0] for m in total))

    bad, left = flipped()
    if left == 0:
        return W, 0
    for _ in range(max_sweeps):
        # 1. region: vertices of flipped faces, their interface ones flagged to the other holders
        marks = []
        for i, v in enumerate(views):
            r = np.zeros(v.vertices.size, bool)
            r[v.F[bad[i]].ravel()] = True
            marks.append(r)
        flags = exchange("untangle: flagged interface vertices",
                         [InterfaceValues(v.id, -1, v.vertices[marks[i] & v.shared], np.zeros((0, 2)), np.zeros(0))
                          for i, v in enumerate(views)])
        flagged = np.zeros(n, bool)
        for m in flags:
            flagged[m.vertices] = True
        region = []
        for i, v in enumerate(views):
            r = marks[i] | flagged[v.vertices]
            r = r | ((v.A @ r.astype(float)) > 0)
            region.append(r & v.movable)
        # 2. private vertices, Gauss–Seidel within each patch, the interface held
        for i, v in enumerate(views):
            X = local[i]
            for a in np.flatnonzero(region[i] & ~v.shared):
                nb = v.A.indices[v.A.indptr[a] : v.A.indptr[a + 1]]
                X[a] = X[nb].mean(axis=0)
        # 3. interface vertices: partial sums over owned edges, summed by the owner, sent back
        sums = []
        for i, v in enumerate(views):
            sel = np.flatnonzero(region[i] & v.shared)
            S = v.A_own[sel] @ local[i]
            c = np.asarray(v.A_own[sel].sum(axis=1)).ravel()
            sums.append(InterfaceValues(v.id, -1, v.vertices[sel], np.asarray(S), c))
        acc = np.zeros((n, 2))
        num = np.zeros(n)
        touched = np.zeros(n, bool)
        for m in exchange("untangle: interface neighbour sums", sums):
            np.add.at(acc, m.vertices, m.values)
            np.add.at(num, m.vertices, m.weights)
            touched[m.vertices] = True
        moved = np.flatnonzero(touched & (num > 0))
        new = acc[moved] / num[moved, None]
        back = exchange("untangle: interface positions",
                        [InterfaceValues(p.id, -1, moved[owner[moved] == p.id], new[owner[moved] == p.id], np.zeros(0))
                         for p in patches])
        pos = np.zeros((n, 2))
        for m in back:
            pos[m.vertices] = m.values
        for i, v in enumerate(views):
            sel = touched[v.vertices] & (num[v.vertices] > 0)
            local[i][sel] = pos[v.vertices[sel]]
        bad, left = flipped()
        if left == 0:
            break
    for i, v in enumerate(views):  # private values from their patch, shared ones agree everywhere
        W[v.vertices] = local[i]
    return W, left
