"""Algorithm 1 (agent/partition.py): bars never cross each other or a hole for any phases,
membership agrees with the bars' sides, sectors are connected, and the paper's own rule fails
the same crossing test (so the test is not vacuous)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy import ndimage

from poricov.agent.partition import (
    TWO_PI,
    NMaxExceededError,
    PartitionGeometry,
    bar_detours,
    partition_bars,
    ring_gaps,
    sector_of,
    unwrap_ring,
)
from poricov.mapper.circles import CircleDomain

# name → (domain, virtual centre)
DOMAINS = {
    "four_holes": (CircleDomain([[0.45, 0.2], [-0.35, 0.4], [-0.3, -0.45], [0.25, -0.55]],
                                [0.12, 0.1, 0.13, 0.09]), (0.0, 0.0)),
    "big_hole": (CircleDomain([[0.42, 0.1], [-0.5, -0.3]], [0.3, 0.1]), (0.0, 0.0)),
    "centre_in_hole": (CircleDomain([[0.05, -0.03], [0.55, 0.3], [-0.45, 0.35]], [0.15, 0.12, 0.1]),
                       (0.0, 0.0)),
    "off_centre": (CircleDomain([[0.5, 0.0], [-0.2, 0.5], [-0.3, -0.5]], [0.15, 0.12, 0.14]),
                   (0.2, -0.1)),
}


def beta_max(domain: CircleDomain, n: int, c) -> float:
    """Largest β the geometry accepts for n bars (bisection on the constructor)."""
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        try:
            PartitionGeometry(domain, mid, n, c)
            lo = mid
        except ValueError:
            hi = mid
    return lo


def special_angles(geom: PartitionGeometry) -> np.ndarray:
    """Angles where the rule has events: tangents of every buffer circle and of every hole,
    and the holes' directions."""
    out = [geom.phi]
    for k in range(geom.phi.size):
        out += [geom.phi[k] + geom.alpha[k], geom.phi[k] - geom.alpha[k],
                [geom.phi[k] + geom.alpha_hole[k], geom.phi[k] - geom.alpha_hole[k]]]
    return np.mod(np.concatenate([np.ravel(a) for a in out]), TWO_PI)


@st.composite
def scenarios(draw, min_gap: float = 1e-6, max_n: int = 12, beta_range=(0.15, 0.95)):
    """(domain, c, β, phases in ring order) with phases at hole tangents, grazing buffer
    rings, clustered in one hole, near the 2π wrap, and rotated so the wrap is anywhere."""
    name = draw(st.sampled_from(sorted(DOMAINS)))
    domain, c = DOMAINS[name]
    n = draw(st.one_of(st.integers(1, max_n), st.integers(max(1, max_n - 5), max_n)))
    bmax = beta_max(domain, n, c)
    beta = bmax * draw(st.floats(*beta_range))
    geom = PartitionGeometry(domain, beta, n, c)
    spec = special_angles(geom)
    nudge = st.sampled_from([0.0, 1e-12, -1e-12, 1e-9, -1e-9, 1e-6, -1e-6, 1e-3])
    hole_k = draw(st.integers(0, max(geom.phi.size - 1, 0)))

    def one_phase():
        return st.one_of(
            st.floats(0.0, TWO_PI, exclude_max=True),
            st.builds(lambda a, d: (a + d) % TWO_PI, st.sampled_from(list(spec)) if spec.size
                      else st.just(0.0), nudge),
            # cluster inside one hole's span: many bars through one hole
            st.builds(lambda x: (geom.phi[hole_k] + x * geom.alpha[hole_k, -1]) % TWO_PI
                      if geom.phi.size else x, st.floats(-1.05, 1.05)),
            st.sampled_from([0.0, TWO_PI - 1e-12, TWO_PI - 1e-7, 1e-9]),
        )

    psi = np.sort(np.array(draw(st.lists(one_phase(), min_size=n, max_size=n))))
    # drop phases closer than min_gap to the previous kept one (coincident bars overlap by
    # design); β chosen for n bars stays valid for fewer
    keep = [psi[0]]
    for a in psi[1:]:
        if a - keep[-1] > min_gap:
            keep.append(a)
    if len(keep) > 1 and keep[0] + TWO_PI - keep[-1] <= min_gap:
        keep.pop()
    psi = np.array(keep)
    psi = np.roll(psi, draw(st.integers(0, psi.size - 1)))
    return domain, np.asarray(c, float), beta, psi


# -- segment geometry helpers ---------------------------------------------------------------
def _segments(line: np.ndarray) -> np.ndarray:
    return np.stack([line[:-1], line[1:]], axis=1)


def _point_segment_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    ab2 = np.maximum(np.einsum("...d,...d->...", ab, ab), 1e-300)
    t = np.clip(np.einsum("...d,...d->...", p - a, ab) / ab2, 0, 1)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def segment_distances(sa: np.ndarray, sb: np.ndarray) -> np.ndarray:
    """(P,) distances between paired segments sa[p], sb[p] ((P, 2, 2) each); 0 where they
    cross."""
    a0, a1, b0, b1 = sa[:, 0], sa[:, 1], sb[:, 0], sb[:, 1]

    def orient(p, q, r):
        return (q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0])

    cross = (orient(a0, a1, b0) * orient(a0, a1, b1) < 0) & (orient(b0, b1, a0) * orient(b0, b1, a1) < 0)
    d = np.minimum.reduce([_point_segment_dist(a0, b0, b1), _point_segment_dist(a1, b0, b1),
                           _point_segment_dist(b0, a0, a1), _point_segment_dist(b1, a0, a1)])
    return np.where(cross, 0.0, d)


def min_polyline_distance(la: np.ndarray, lb: np.ndarray, skip_first_pair: bool) -> float:
    """Smallest distance between two polylines; skip_first_pair drops the pair of first
    segments (two rays from c share their start). Bounding boxes prune the pairs."""
    sa, sb = _segments(la), _segments(lb)
    pad = 1e-3
    lo_a, hi_a = sa.min(axis=1) - pad, sa.max(axis=1) + pad
    lo_b, hi_b = sb.min(axis=1), sb.max(axis=1)
    near = np.all((lo_a[:, None] <= hi_b[None]) & (lo_b[None] <= hi_a[:, None]), axis=2)
    if skip_first_pair:
        near[0, 0] = False
    ia, ib = np.nonzero(near)
    if ia.size == 0:
        return np.inf
    return float(segment_distances(sa[ia], sb[ib]).min())


# -- unwrap_ring -------------------------------------------------------------------------------
def test_unwrap_ring_reads_the_ring_through_the_wrap():
    pt = unwrap_ring([6.0, 0.1, 1.0])
    np.testing.assert_allclose(pt, [6.0, 0.1 + TWO_PI, 1.0 + TWO_PI])
    np.testing.assert_allclose(ring_gaps([6.0, 0.1, 1.0]).sum(), TWO_PI)
    np.testing.assert_allclose(unwrap_ring([0.5, 0.5, 0.5]), [0.5, 0.5, 0.5])


@pytest.mark.parametrize("bad", [[0.0, 2.0, 1.0], [1.0, 3.0, 5.0, 0.5, 2.0]])
def test_unwrap_ring_refuses_phases_out_of_ring_order(bad):
    with pytest.raises(ValueError, match="ring order"):
        unwrap_ring(bad)


def test_unwrap_ring_refuses_non_finite_phases():
    with pytest.raises(ValueError, match="finite"):
        unwrap_ring([0.0, np.nan, 1.0])


# -- worked cases --------------------------------------------------------------------------------
def test_single_bar_through_hole_centre_detours_on_the_counter_clockwise_side():
    dom = CircleDomain([[0.5, 0.0]], [0.2])
    (bar,) = bar_detours([0.0], dom, beta=0.01)
    (d,) = bar.detours
    assert (d.hole, d.rank) == (0, 1)
    assert d.radius == pytest.approx(0.202)
    assert d.t_entry == pytest.approx(0.5 - 0.202) and d.t_exit == pytest.approx(0.5 + 0.202)
    assert d.sweep == pytest.approx(np.pi)
    (line,) = partition_bars([0.0], dom, beta=0.01, arc_points=65)
    assert line[:, 1].max() == pytest.approx(0.202, rel=1e-6)  # over the top (larger angles)
    assert line[:, 1].min() >= -1e-15
    np.testing.assert_allclose(line[0], [0, 0])
    np.testing.assert_allclose(line[-1], [1, 0])


def test_ranks_grow_counter_clockwise_within_the_hole_also_across_the_wrap():
    dom = CircleDomain([[0.5, 0.0]], [0.2])
    beta = 0.02
    # bar 3 (at −0.05 = 2π − 0.05) is the clockwise-most through the hole: rank 1; then bar 0,
    # bar 1. The paper's global index would give bar 3 the largest radius instead.
    psi = np.array([0.05, 0.15, 3.0, TWO_PI - 0.05])
    bars = bar_detours(psi, dom, beta)
    ranks = {b.index: [d.rank for d in b.detours] for b in bars}
    assert ranks == {0: [2], 1: [3], 2: [], 3: [1]}
    radii = {b.index: b.detours[0].radius for b in bars if b.detours}
    assert radii[3] < radii[0] < radii[1]
    np.testing.assert_allclose(radii[3], 0.2 * (1 + beta))


def test_bar_detours_iff_its_ray_meets_its_own_buffer_circle():
    dom = CircleDomain([[0.5, 0.0]], [0.2])
    beta = 0.05
    g = PartitionGeometry(dom, beta, 2)
    a1, a2 = g.alpha[0, 0], g.alpha[0, 1]
    far = 3.0
    # rank-1 bar just outside its own tangent (but inside the outermost circle): no detour
    assert [len(b.detours) for b in bar_detours([-a1 - 1e-9, far], dom, beta)] == [0, 0]
    assert [len(b.detours) for b in bar_detours([-a1 + 1e-9, far], dom, beta)] == [1, 0]
    # a bar grazing the hole itself is still inside its buffer circle: it detours
    ah = g.alpha_hole[0]
    assert [len(b.detours) for b in bar_detours([ah, far], dom, beta)] == [1, 0]
    # exit side: rank 2 (counter-clockwise of a rank-1 bar) uses the larger circle
    assert [len(b.detours) for b in bar_detours([-a1 - 0.01, a2 - 1e-9], dom, beta)] == [0, 1]
    assert [len(b.detours) for b in bar_detours([-a1 - 0.01, a2 + 1e-9], dom, beta)] == [0, 0]


def test_centre_inside_a_hole_bars_start_on_its_boundary_and_skip_it():
    dom, c = DOMAINS["centre_in_hole"]
    psi = np.linspace(0, TWO_PI, 7, endpoint=False) + 0.2
    for bar in bar_detours(psi, dom, 0.01, c):
        assert np.linalg.norm(bar.start - dom.centers[0]) == pytest.approx(dom.radii[0])
        assert all(d.hole != 0 for d in bar.detours)
        np.testing.assert_allclose(np.linalg.norm(bar.end), 1.0)


def test_refuses_centre_in_a_buffer_ring_and_overlapping_buffers():
    dom = CircleDomain([[0.5, 0.0]], [0.2])
    with pytest.raises(ValueError, match="buffer ring of hole 0"):
        PartitionGeometry(dom, 0.1, 6, c=(0.5, 0.21))
    two = CircleDomain([[0.3, 0.3], [0.3, -0.3]], [0.2, 0.2])  # 0.2 apart
    with pytest.raises(NMaxExceededError, match="overlap") as err:
        PartitionGeometry(two, 0.1, 6)
    assert err.value.n_agents == 6 and err.value.n_max == pytest.approx(0.2 / (0.4 * 0.1))
    with pytest.raises(NMaxExceededError, match="leaves the unit disk"):
        PartitionGeometry(CircleDomain([[0.7, 0.0]], [0.2]), 0.1, 6)


# -- the crossing test and the paper's rule ------------------------------------------------------
def paper_rule_polylines(psi, dom, beta, arc_points=200):
    """The paper's Alg. 1: radius r̂_k(1 + iβ) with the global 1-based index i, detour iff the
    ray meets the hole, arc on the side away from the centre of the hole (shorter arc)."""
    lines = []
    for i, ang in enumerate(psi, start=1):
        u = np.array([np.cos(ang), np.sin(ang)])
        pts = [np.zeros(2)]
        for o, r in zip(dom.centers, dom.radii):
            b = o @ u
            if r * r - (o @ o - b * b) <= 0 or b <= 0:
                continue
            rad = r * (1 + i * beta)
            s = np.sqrt(rad * rad - (o @ o - b * b))
            p_in, p_out = (b - s) * u, (b + s) * u
            a_in, a_out = np.arctan2(*(p_in - o)[::-1]), np.arctan2(*(p_out - o)[::-1])
            sweep = (a_out - a_in + np.pi) % TWO_PI - np.pi  # the shorter way round
            a = a_in + sweep * np.linspace(0, 1, arc_points)
            pts.append(o + rad * np.column_stack([np.cos(a), np.sin(a)]))
        pts.append(u[None, :])
        lines.append(np.vstack([np.atleast_2d(p) for p in pts]))
    return lines


def test_paper_rule_crosses_at_the_wrap_and_the_crossing_test_sees_it():
    # bars 1 and N straddle the wrap, both counter-clockwise of the hole's centre: both go
    # round its far side, and bar N (clockwise) gets the larger radius from its global index
    dom = CircleDomain([[0.5 * np.cos(-0.1), 0.5 * np.sin(-0.1)]], [0.2])
    beta = 0.02
    psi = np.array([0.02, 2.0, 4.0, TWO_PI - 0.02])
    paper = paper_rule_polylines(psi, dom, beta)
    assert min_polyline_distance(paper[0], paper[3], skip_first_pair=True) == 0.0
    ours = partition_bars(psi, dom, beta, arc_points=200)
    assert min_polyline_distance(ours[0], ours[3], skip_first_pair=True) > 1e-4


def check_no_crossings(domain, c, beta, psi, arc_points=100):
    lines = partition_bars(psi, domain, beta, c, arc_points=arc_points)
    inner = PartitionGeometry(domain, beta, psi.size, c).inner_hole
    starts_at_c = inner is None
    for i in range(len(lines)):
        for j in range(i + 1, len(lines)):
            d = min_polyline_distance(lines[i], lines[j], skip_first_pair=starts_at_c)
            assert d > 1e-10, f"bars {i} and {j} meet (distance {d:.3g}) at psi={psi.tolist()}"
    for line in lines:
        seg = _segments(line)
        for k, (o, r) in enumerate(zip(domain.centers, domain.radii)):
            dist = _point_segment_dist(o[None, :], seg[:, 0], seg[:, 1])
            if k == inner:  # the bar starts on this hole's circle and leaves it
                assert np.linalg.norm(line[0] - o) == pytest.approx(r, abs=1e-12)
                assert dist[1:].min(initial=np.inf) > r * (1 + 1e-9) and dist[0] >= r * (1 - 1e-12)
            else:
                assert dist.min() > r * (1 + 1e-9), f"a bar enters the hole at {o}"
        assert np.linalg.norm(line, axis=1).max() <= 1 + 1e-12


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                   HealthCheck.filter_too_much])
@given(scenarios())
def test_bars_never_cross_each_other_or_a_hole(sc):
    domain, c, beta, psi = sc
    check_no_crossings(domain, c, beta, psi)


@pytest.mark.parametrize("n", [6, 12])
def test_many_bars_through_one_hole_stay_apart(n):
    domain, c = DOMAINS["big_hole"]
    g = PartitionGeometry(domain, 0.004, n, c)
    a = g.alpha[0, -1]
    psi = np.mod(g.phi[0] + np.linspace(-1.02 * a, 1.02 * a, n), TWO_PI)  # ring order, wraps
    bars = bar_detours(psi, domain, 0.004, c)
    radii = [d.radius for b in bars for d in b.detours if d.hole == 0]
    assert len(radii) >= n - 2 and np.all(np.diff(radii) > 0)  # nested, growing ccw
    check_no_crossings(domain, c, 0.004, psi, arc_points=400)


# -- membership against the bars ---------------------------------------------------------------
def side_samples(bar, geom: PartitionGeometry, n_line: int = 9, n_arc: int = 15):
    """Points exactly on a bar (straight parts and arcs, not their ends) with the bar's left
    (counter-clockwise) unit normal there."""
    pts, nrm = [], []
    u = np.array([np.cos(bar.phase), np.sin(bar.phase)])
    left = np.array([-u[1], u[0]])
    t0 = float((bar.start - geom.c) @ u)
    t1 = float((bar.end - geom.c) @ u)
    cuts = [t0] + [t for d in bar.detours for t in (d.t_entry, d.t_exit)] + [t1]
    for a, b in zip(cuts[::2], cuts[1::2]):
        for t in np.linspace(a, b, n_line + 2)[1:-1]:
            pts.append(geom.c + t * u)
            nrm.append(left)
    for d in bar.detours:
        o = geom.domain.centers[d.hole]
        a_in = np.arctan2(*(d.entry - o)[::-1])
        for s in np.linspace(0, 1, n_arc + 2)[1:-1]:
            a = a_in - s * d.sweep
            e = np.array([np.cos(a), np.sin(a)])
            pts.append(o + d.radius * e)
            nrm.append(e)  # travelling clockwise about ô_k, the left side is outward
    return np.array(pts).reshape(-1, 2), np.array(nrm).reshape(-1, 2)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                   HealthCheck.filter_too_much])
@given(scenarios(min_gap=1e-4))
def test_membership_puts_the_left_of_each_bar_in_its_sector_and_the_right_in_the_previous(sc):
    """Exact, raster-free: just left of Γ_j is sector j, just right is sector j − 1. Bars are
    ≥ 1e-4·t apart (phase gaps ≥ 1e-4) and buffer circles r̂β apart, far more than the offset."""
    domain, c, beta, psi = sc
    n = psi.size
    geom = PartitionGeometry(domain, beta, n, c)
    eps = 1e-9
    for bar in geom.bars(psi):
        p, nrm = side_samples(bar, geom)
        lft = geom.sector_of(p + eps * nrm, psi)
        rgt = geom.sector_of(p - eps * nrm, psi)
        inside = (np.linalg.norm(p, axis=1) < 1 - 2 * eps)
        assert np.all(lft[inside] == bar.index), (bar.index, lft[inside])
        assert np.all(rgt[inside] == (bar.index - 1) % n), (bar.index, rgt[inside])


def test_nested_detours_move_a_point_back_two_sectors():
    dom = CircleDomain([[0.5, 0.0]], [0.2])
    beta = 0.05
    psi = np.array([-0.1 % TWO_PI, 0.1, 2.0, 4.0])[[1, 2, 3, 0]]  # ring: 0.1, 2, 4, −0.1
    # a point beyond both rays, inside the smaller buffer ring (bar 3 = rank 1): it is behind
    # both Γ_3 and Γ_0, so it belongs to sector 2 although its angle says sector 0
    q = np.array([[0.5 + 0.0, 0.2 * (1 + 0.5 * beta)]])
    assert np.arctan2(q[0, 1], q[0, 0]) > 0.1
    assert sector_of(q, psi, dom, beta)[0] == 2
    # in the outer ring only (bar 0's buffer, rank 2): back one sector, to 3
    q2 = np.array([[0.5, 0.2 * (1 + 1.5 * beta)]])
    assert sector_of(q2, psi, dom, beta)[0] == 3
    assert sector_of(np.array([[0.5, 0.0]]), psi, dom, beta)[0] == -1  # in the hole


# -- connectivity ---------------------------------------------------------------------------------
@st.composite
def connectivity_scenarios(draw):
    name = draw(st.sampled_from(sorted(DOMAINS)))
    domain, c = DOMAINS[name]
    n = draw(st.integers(2, 7))
    beta = beta_max(domain, n, c) * draw(st.floats(0.5, 0.95))
    beta = min(beta, 0.08)
    assume(beta * domain.radii.min() > 0.0035)  # a buffer step ≥ 1.75 raster cells
    geom = PartitionGeometry(domain, beta, n, c)
    # the raster leaves out a disk of 0.06 about c (all wedges pinch there); it must not cut
    # into a buffer ring
    assume(np.all(geom.dist - geom.rank_radii[:, -1] > 0.08))
    gaps = np.array(draw(st.lists(st.floats(0.12, 3.0), min_size=n, max_size=n)))
    gaps *= TWO_PI / gaps.sum()
    assume(gaps.min() >= 0.1)
    start = draw(st.floats(0, TWO_PI))
    # cluster a few bars around a hole
    if geom.phi.size and draw(st.booleans()):
        start = geom.phi[draw(st.integers(0, geom.phi.size - 1))] - draw(st.floats(0, 0.3))
    psi = np.mod(start + np.concatenate([[0.0], np.cumsum(gaps[:-1])]), TWO_PI)
    pt = unwrap_ring(psi)
    rank, detour, delta = geom.detour_plan(pt)
    # keep candidate bars clear of their own buffer circle's tangents: there the arc meets the
    # ray at a grazing angle and the slivers between them are thinner than a raster cell over
    # a long stretch (continuity there is tested without a raster). 0.03/d keeps that angle
    # above ~0.35 rad, so raster specks stay within 8 cells of the corner.
    alpha_r = np.take_along_axis(geom.alpha[:, :n], rank, axis=1)
    cand = np.abs(delta) <= geom.alpha[:, n - 1:n]
    margin = 0.03 / geom.dist[:, None]
    assume(not np.any(cand & (np.abs(np.abs(delta) - alpha_r) < margin)))
    return domain, np.asarray(c, float), beta, psi


def check_sectors_connected(sc):
    """Raster check with 4-connectivity. Where an arc leaves its ray (and where a bar meets a
    circle of Ξ at a slant) a sector has an acute corner, and a raster of any resolution can cut
    a pixel or two off its tip; only such specks (≤ 12 pixels, within 8 cells of such a corner)
    are forgiven."""
    domain, c, beta, psi = sc
    res = 1000
    h = 2.0 / res
    x = (np.arange(res) + 0.5) * h - 1
    X, Y = np.meshgrid(x, x, indexing="ij")
    pts = np.column_stack([X.ravel(), Y.ravel()])
    lab = sector_of(pts, psi, domain, beta, c).reshape(res, res)
    # every sector's wedge pinches at c; cells there are wider than the wedges
    lab[np.hypot(X - c[0], Y - c[1]) < 0.06] = -1
    bars = bar_detours(psi, domain, beta, c)
    # acute corners: where arcs leave rays, where bars leave the hole that holds c, and where
    # bars from an off-centre c meet the unit circle at a slant
    corners = np.array([p for b in bars for d in b.detours for p in (d.entry, d.exit)]
                       + [b.start for b in bars] + [b.end for b in bars]).reshape(-1, 2)
    four = ndimage.generate_binary_structure(2, 1)
    for i in range(psi.size):
        comp, ncomp = ndimage.label(lab == i, structure=four)
        assert ncomp >= 1, f"sector {i} is empty for psi={psi.tolist()}"
        sizes = np.bincount(comp.ravel())[1:]
        main = int(np.argmax(sizes)) + 1
        for k in range(1, ncomp + 1):
            if k == main:
                continue
            cells = np.argwhere(comp == k)
            where = np.column_stack([x[cells[:, 0]], x[cells[:, 1]]])
            near_corner = corners.size and np.min(
                np.linalg.norm(where[:, None] - corners[None], axis=2)) < 8 * h
            assert sizes[k - 1] <= 12 and near_corner, (
                f"sector {i} has a second piece of {sizes[k - 1]} cells at {where[0]} for "
                f"psi={psi.tolist()}, beta={beta}")


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.filter_too_much])
@given(connectivity_scenarios())
def test_every_sector_is_one_connected_region(sc):
    check_sectors_connected(sc)


@pytest.mark.parametrize("inside", [(-0.5, -0.25, 0.0, 0.25, 0.5), (-0.6, -0.45, 0.35, 0.55),
                                    (-0.3, 0.2)])
def test_sectors_stay_connected_with_nested_detours_round_one_hole(inside):
    domain, c = DOMAINS["big_hole"]
    n = len(inside) + 2
    beta = 0.02  # outermost buffer 0.35: 0.08 clear of c, where the raster leaves a hole
    geom = PartitionGeometry(domain, beta, n, c)
    psi = np.mod(geom.phi[0] + np.array(list(inside) + [2.0, 4.0]), TWO_PI)
    _, detour, _ = geom.detour_plan(unwrap_ring(psi))
    assert detour[0].sum() == len(inside)  # all of them go round hole 0, nested
    check_sectors_connected((domain, np.asarray(c, float), beta, psi))


def test_connectivity_raster_sees_the_split_that_detours_prevent():
    """Negative control: a narrow wedge through a hole splits in two without detours (nominal
    index only); with the rule the same sector is one region."""
    dom = CircleDomain([[0.5, 0.0]], [0.2])
    beta = 0.04
    psi = np.array([-0.15 % TWO_PI, 0.15, 2.5, 4.0])[[1, 2, 3, 0]]  # sector 3 spans (−0.15, 0.15)
    res = 800
    x = (np.arange(res) + 0.5) / res * 2 - 1
    X, Y = np.meshgrid(x, x, indexing="ij")
    pts = np.column_stack([X.ravel(), Y.ravel()])
    lab = sector_of(pts, psi, dom, beta).reshape(res, res)
    pt = unwrap_ring(psi)
    th = np.arctan2(pts[:, 1], pts[:, 0])
    nominal = (np.searchsorted(pt, pt[0] + np.mod(th - pt[0], TWO_PI), side="right") - 1).reshape(res, res)
    nominal[lab < 0] = -1
    four = ndimage.generate_binary_structure(2, 1)
    for m in (lab, nominal):
        m[np.hypot(X, Y) < 0.06] = -1
    assert ndimage.label(nominal == 3, structure=four)[1] == 2
    assert ndimage.label(lab == 3, structure=four)[1] == 1
