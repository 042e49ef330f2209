"""The distance table's rows are independent: the batched build (one graph holding every source's
links, Dijkstras in blocks, segment chunks spread by a runner) equals, bit for bit, a
straightforward build that runs one Dijkstra per lattice node on a graph of its own links only."""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from poricov.agent.geodesic import DistanceTable, GeodesicGrid, _distance_to_xi
from poricov.agent.length_metric import LengthMetric
from poricov.agent.segments import segment_metric_lengths
from poricov.mapper.circles import CircleDomain

TWO_HOLES = CircleDomain(np.array([[0.35, 0.1], [-0.3, -0.35]]), np.array([0.2, 0.15]))


def _quad(metric: LengthMetric, h: float) -> np.ndarray:
    x = np.arange(-1 + h / 2, 1, h)
    xx, yy = np.meshgrid(x, x, indexing="ij")
    p = np.column_stack([xx.ravel(), yy.ravel()])
    return p[metric.clearance(p) > 0]


def _one_source_row(grid: GeodesicGrid, p: np.ndarray, tgt: np.ndarray) -> np.ndarray:
    """d̂(p, tgt) the plain way: grid edges plus p's own links, one Dijkstra from p, then the
    reads of GeodesicGrid.distances' docstring (bilinear in D − Φ, else the links' minimum, and
    the direct segment within link_radius)."""
    met, g = grid.metric, grid.n_nodes
    near = grid._tree.query_ball_point(p, 2.0 * grid.link_radius * grid.local_spacing(p[None])[0] + 1e-12)
    nodes = np.asarray(near, dtype=np.int64)
    w, vis = segment_metric_lengths(met, np.repeat(p[None], len(nodes), axis=0), grid.nodes[nodes], per_segment=True)
    er, ec, ew = grid._edges
    rows = np.concatenate([er, ec, np.full(vis.sum(), g)])
    cols = np.concatenate([ec, er, nodes[vis]])
    wts = np.maximum(np.concatenate([ew, ew, w[vis]]), 1e-300)
    d = dijkstra(coo_matrix((wts, (rows, cols)), shape=(g + 1, g + 1)).tocsr(), directed=True, indices=g)[:g]
    out = np.empty(len(tgt))
    ok, bil = grid._bilinear(tgt)
    phi = met.barrier(grid.nodes)
    out[ok] = bil @ (d - phi) + met.barrier(tgt[ok])
    ti, tn, tw = grid._links(tgt[~ok])
    lnk = np.flatnonzero(~ok)
    for j in range(len(lnk)):
        out[lnk[j]] = np.min(d[tn[ti == j]] + tw[ti == j])
    close = np.flatnonzero(np.linalg.norm(tgt - p[None], axis=1) <= grid.link_radius * grid.step)
    dw, dv = segment_metric_lengths(met, np.repeat(p[None], len(close), axis=0), tgt[close], per_segment=True)
    out[close[dv]] = np.minimum(out[close[dv]], dw[dv])
    return out


def test_table_rows_equal_one_dijkstra_per_node_on_its_own_graph():
    met = LengthMetric(TWO_HOLES, mu=30.0)
    quad = _quad(met, 0.06)
    grid = GeodesicGrid(met, step=0.04)
    table = DistanceTable.build(met, quad, grid=grid, lattice_step=0.08)
    h, half = table.lattice_step, table._half
    ii, jj = np.meshgrid(np.arange(-half, half + 1), np.arange(-half, half + 1), indexing="ij")
    xy = np.column_stack([ii.ravel(), jj.ravel()]) * h
    needed = _distance_to_xi(met, xy) <= 2.0 * np.sqrt(2.0) * h + 1e-12
    nodes = xy[needed][table.valid_rows]
    rows = np.flatnonzero(table.valid_rows)
    pick = np.linspace(0, len(rows) - 1, 12).round().astype(int)   # spread over Ξ, near holes too
    for k in pick:
        want = (_one_source_row(grid, nodes[k], quad).astype(np.float32)
                - met.barrier(nodes[k][None]).astype(np.float32))
        assert np.array_equal(table.table[rows[k]], want), f"row of lattice node {nodes[k]}"


def test_any_subset_of_sources_gives_the_same_rows():
    met = LengthMetric(TWO_HOLES, mu=30.0)
    grid = GeodesicGrid(met, step=0.04)
    quad = _quad(met, 0.05)
    src = quad[::7]
    whole = grid.distances(src, quad)
    parts = np.vstack([grid.distances(src[lo:lo + 9], quad) for lo in range(0, len(src), 9)])
    assert np.array_equal(whole, parts)
    rows = grid.source_rows(src, quad)
    idx = np.array([len(src) - 1, 3, 0, 17])
    assert np.array_equal(rows.rows(idx), whole[idx])
    # a runner that computes the jobs in reverse order and hands them back in job order
    reverse = lambda fn, jobs: list(reversed([fn(j) for j in reversed(list(jobs))]))  # noqa: E731
    assert np.array_equal(rows.fill(runner=reverse), whole)
    other = GeodesicGrid(met, step=0.04, runner=reverse)
    assert all(np.array_equal(a, b) for a, b in zip(other._edges, grid._edges))


def test_a_lazy_table_reads_and_completes_to_the_full_tables_bits():
    met = LengthMetric(TWO_HOLES, mu=30.0)
    quad = _quad(met, 0.06)
    grid = GeodesicGrid(met, step=0.04)
    full = DistanceTable.build(met, quad, grid=grid, lattice_step=0.08)
    lazy = DistanceTable.build(met, quad, grid=grid, lattice_step=0.08, lazy=True)
    assert lazy.rows_computed == 0
    cols = np.arange(5, 140)
    for p in ([0.62, 0.41], [-0.3, 0.16], [0.35, -0.13], [-0.55, -0.3]):  # near and between the holes
        p = np.array(p)
        for a, b in zip(lazy.interpolate_raw(p, cols), full.interpolate_raw(p, cols)):
            assert np.array_equal(a, b)
        assert np.array_equal(lazy.distances_and_gradients(p)[1], full.distances_and_gradients(p)[1])
    assert 0 < lazy.rows_computed < lazy.n_rows
    assert np.array_equal(lazy.table, full.table) and lazy.rows_computed == lazy.n_rows
