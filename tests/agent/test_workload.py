"""Sector workloads (agent/workload.py): exact cases worked by hand, agreement with brute-force
membership quadrature, exact conservation, continuity in ψ and the size of the rule's jumps."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from poricov.agent.partition import TWO_PI, NMaxExceededError, bar_detours, sector_of, unwrap_ring
from poricov.agent.workload import WorkloadField
from poricov.mapper.circles import CircleDomain

FOUR_HOLES = CircleDomain([[0.45, 0.2], [-0.35, 0.4], [-0.3, -0.45], [0.25, -0.55]],
                          [0.12, 0.1, 0.13, 0.09])
CENTRE_IN_HOLE = CircleDomain([[0.05, -0.03], [0.55, 0.3], [-0.45, 0.35]], [0.15, 0.12, 0.1])


def paper_density(p: np.ndarray) -> np.ndarray:
    """ρ(θ, r) = exp(sin²θ + cos θ) + 0.01 r in the polar coordinates of Ξ (paper §V)."""
    th = np.arctan2(p[:, 1], p[:, 0])
    return np.exp(np.sin(th) ** 2 + np.cos(th)) + 0.01 * np.hypot(p[:, 0], p[:, 1])


def uniform(value: float):
    return lambda p: np.full(p.shape[0], value)


@pytest.fixture(scope="module")
def field4() -> WorkloadField:
    return WorkloadField(FOUR_HOLES, paper_density, 6, 0.02)


@pytest.fixture(scope="module")
def field_in_hole() -> WorkloadField:
    return WorkloadField(CENTRE_IN_HOLE, paper_density, 5, 0.03)


@pytest.fixture(scope="module")
def field_off_centre() -> WorkloadField:
    return WorkloadField(FOUR_HOLES, paper_density, 5, 0.02, c=(0.1, -0.05))


# -- worked by hand ----------------------------------------------------------------------------
def test_disk_without_holes_uniform_density_gives_half_density_times_gap():
    f = WorkloadField(CircleDomain(np.zeros((0, 2)), np.zeros(0)), uniform(2.0), 4, 0.01,
                      angular_bins=512)
    assert f.total_mass == pytest.approx(2 * np.pi, rel=1e-13)
    psi = np.array([5.9, 0.4, 1.0, 3.3])  # wraps
    gaps = np.mod(np.diff(np.append(psi, psi[0])), TWO_PI)
    np.testing.assert_allclose(f.sector_workloads(psi), gaps, rtol=1e-12)  # ω̂ = ρ/2 = 1
    np.testing.assert_allclose(f.marginal_density(np.linspace(0, 7, 9)), 1.0, rtol=1e-12)


def test_one_hole_uniform_density_total_rings_and_half_ring():
    dom = CircleDomain([[0.5, 0.0]], [0.2])
    beta, n = 0.02, 4
    f = WorkloadField(dom, uniform(1.0), n, beta)
    assert f.total_mass == pytest.approx(np.pi * (1 - 0.04), rel=1e-7)
    radii = 0.2 * (1 + beta * np.arange(1, n + 1))
    # (Gauss in θ next to a tangent, where the chord grows like a square root: ~1e-6)
    np.testing.assert_allclose(f.ring_masses[0], np.pi * (radii ** 2 - 0.04), rtol=5e-6)
    # a bar through the hole centre cuts its (rank-1) ring in half by symmetry
    d = f.detour_masses(np.array([0.0, 2.0, 3.0, 4.0]))
    np.testing.assert_allclose(d, [0.5 * f.ring_masses[0, 0], 0, 0, 0], rtol=1e-7, atol=1e-15)
    # ω̂ along the ray through the hole: (1 − (d+r)² + (d−r)²)/2 = (1 − 4 d r)/2
    assert f.marginal_density(np.array([0.0]))[0] == pytest.approx((1 - 4 * 0.5 * 0.2) / 2, rel=1e-5)


def test_paper_density_over_the_whole_disk_is_the_design_notes_number():
    f = WorkloadField(CircleDomain(np.zeros((0, 2)), np.zeros(0)), paper_density, 6, 0.005)
    assert f.total_mass == pytest.approx(6.633, abs=5e-4)  # DESIGN.md §2
    th = np.linspace(0, TWO_PI, 37)
    exact = np.exp(np.sin(th) ** 2 + np.cos(th)) / 2 + 0.01 / 3  # eq. mi, ∫(e^f + 0.01r) r dr
    np.testing.assert_allclose(f.marginal_density(th), exact, rtol=2e-5)
    assert f.density_max == pytest.approx(np.exp(1.25) + 0.01, rel=1e-3)


# -- conservation and brute force ----------------------------------------------------------------
def phases_for(field: WorkloadField):
    """Ring-ordered phases that sit at the rule's events, cluster in holes, and wrap."""
    g = field.geometry
    spec = [0.0, TWO_PI - 1e-12]
    for k in range(g.phi.size):
        spec += list(g.phi[k] + g.alpha[k]) + list(g.phi[k] - g.alpha[k]) + [g.phi[k]]
    spec = np.mod(np.array(spec), TWO_PI)
    one = st.one_of(st.floats(0, TWO_PI, exclude_max=True),
                    st.builds(lambda a, d: (a + d) % TWO_PI, st.sampled_from(list(spec)),
                              st.sampled_from([0.0, 1e-12, -1e-12, 1e-8, -1e-8, 1e-4])))
    return st.builds(lambda xs, r: np.roll(np.sort(np.array(xs)), r),
                     st.lists(one, min_size=field.n_agents, max_size=field.n_agents),
                     st.integers(0, field.n_agents - 1))


@pytest.fixture(scope="module")
def fields(field4, field_in_hole, field_off_centre):
    return {"four": field4, "in_hole": field_in_hole, "off": field_off_centre}


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_workloads_are_non_negative_and_sum_to_the_total(fields, data):
    f = fields[data.draw(st.sampled_from(sorted(fields)))]
    psi = data.draw(phases_for(f))
    m = f.sector_workloads(psi)
    assert abs(m.sum() - f.total_mass) <= 1e-12 * f.total_mass
    assert m.min() >= -1e-12, m  # coincident phases give empty or ring-only sectors, never < 0


def test_coincident_bars_in_a_hole_keep_ring_order_also_across_the_wrap(field4):
    g = field4.geometry
    a = g.phi[0]
    # bars 2, 3 coincide inside hole 0; then bars 5 and 0 coincide (5 ≡ 0 + 2π) in the same hole
    for psi in (np.array([a - 2.0, a - 1.0, a, a, a + 1.0, a + 2.0]),
                np.array([a, a + 1.0, a + 2.0, a + 3.0, a + 4.0, a + TWO_PI])):
        m = field4.sector_workloads(np.mod(psi, TWO_PI))
        pt = unwrap_ring(np.mod(psi, TWO_PI))
        zero = np.nonzero(np.isclose(np.diff(np.append(pt, pt[0] + TWO_PI)), 0, atol=1e-12))[0]
        assert zero.size == 1
        i = zero[0]
        # the empty wedge still holds the band between the two buffer circles
        ring = field4.ring_masses[0]
        assert 0 < m[i] < ring[-1]


def _cell_cover(sd: np.ndarray, normal: np.ndarray, h: float) -> np.ndarray:
    """Fraction of a square cell (side h) on the positive side of a boundary at signed distance
    sd from its centre (straight-boundary approximation; exact when no corner is cut)."""
    w = h * (np.abs(normal[:, 0]) + np.abs(normal[:, 1]))
    return np.clip(0.5 + sd / np.maximum(w, 1e-300), 0.0, 1.0)


def brute_workloads(field: WorkloadField, density, psi, n_grid=800, n_rho=100, n_theta=5000):
    """Masses per sector by `sector_of` over an independent quadrature: a Cartesian grid outside
    the buffer disks (cells cut by Ξ's circles or a buffer circle weighted by the part they keep,
    so that only the sector boundaries are rasterised), plus a polar grid about each hole centre
    inside its buffer ring."""
    g = field.geometry
    n = len(psi)
    h = 2.0 / n_grid
    x = (np.arange(n_grid) + 0.5) * h - 1
    m = np.zeros(n)
    for xs in np.array_split(x, 8):
        X, Y = np.meshgrid(xs, x, indexing="ij")
        p = np.column_stack([X.ravel(), Y.ravel()])
        r = np.hypot(p[:, 0], p[:, 1])
        wgt = _cell_cover(1 - r, p / np.maximum(r, 1e-300)[:, None], h)
        circles = list(zip(g.domain.centers, g.domain.radii)) + list(zip(g.centers, g.rank_radii[:, -1]))
        for o, rad in circles:
            q = p - o
            d = np.hypot(q[:, 0], q[:, 1])
            wgt *= _cell_cover(d - rad, q / np.maximum(d, 1e-300)[:, None], h)
        keep = wgt > 0
        p, wgt = p[keep], wgt[keep]
        # a cut cell whose centre is outside Ξ takes the sector of a point just inside
        probe = p.copy()
        rr = np.hypot(probe[:, 0], probe[:, 1])
        out = rr > 1
        probe[out] *= ((1 - h) / rr[out])[:, None]
        for o, rad in zip(g.domain.centers, g.domain.radii):
            q = probe - o
            d = np.hypot(q[:, 0], q[:, 1])
            ins = d <= rad
            probe[ins] = o + q[ins] * ((rad + h) / d[ins])[:, None]
        s = sector_of(probe, psi, g.domain, g.beta, g.c)
        assert np.all(s >= 0)
        m += np.bincount(s, weights=density(p) * wgt * h * h, minlength=n)
    for o, r, rad in zip(g.centers, g.radii, g.rank_radii[:, -1]):
        dr, dt = (rad - r) / n_rho, TWO_PI / n_theta
        RR, TT = np.meshgrid(r + (np.arange(n_rho) + 0.5) * dr, (np.arange(n_theta) + 0.5) * dt,
                             indexing="ij")
        p = o + np.column_stack([(RR * np.cos(TT)).ravel(), (RR * np.sin(TT)).ravel()])
        m += np.bincount(sector_of(p, psi, g.domain, g.beta, g.c),
                         weights=density(p) * RR.ravel() * dr * dt, minlength=n)
    return m


@pytest.mark.parametrize("name,psi", [
    ("four", [0.3, 1.35, 2.4, 3.45, 4.5, 5.55]),
    ("four", [0.3, 0.42, 0.5, 2.0, 3.5, 6.1]),  # nested detours in hole 0, wrap next to it
    ("in_hole", [0.2, 0.45, 1.9, 3.7, 5.2]),
    ("off", [5.0, 0.1, 0.6, 2.3, 4.0]),
])
def test_workloads_match_brute_force_membership_quadrature(fields, name, psi):
    """Measured brute-force error at 800² cells: ≤ 5e-5 per sector (3e-5 at 1300², 9e-6 at
    2000²), so 1.5e-4 is three times that and still five times below the smallest one-step ring
    mass here: a wrong rank, side or nesting would fail."""
    f = fields[name]
    psi = np.array(psi)
    tol = 1.5e-4
    assert f.ring_masses[:, 0].min() > 5 * tol
    brute = brute_workloads(f, paper_density, psi)
    assert abs(brute.sum() - f.total_mass) < tol
    np.testing.assert_allclose(f.sector_workloads(psi), brute, atol=tol, rtol=0)


def detour_mass_by_polar_quadrature(field: WorkloadField, density, psi, n_rho=100, n_theta=8000):
    """|D_j| straight from the definition: mass of (buffer disk − hole) ∩ ccw side of ray j,
    integrated on a fine polar grid about the hole centre."""
    g = field.geometry
    out = np.zeros(len(psi))
    for b in bar_detours(psi, g.domain, g.beta, g.c):
        u = np.array([np.cos(b.phase), np.sin(b.phase)])
        for d in b.detours:
            o, r = g.domain.centers[d.hole], g.domain.radii[d.hole]
            dr, dt = (d.radius - r) / n_rho, TWO_PI / n_theta
            RR, TT = np.meshgrid(r + (np.arange(n_rho) + 0.5) * dr, (np.arange(n_theta) + 0.5) * dt,
                                 indexing="ij")
            p = o + np.column_stack([(RR * np.cos(TT)).ravel(), (RR * np.sin(TT)).ravel()])
            rel = p - g.c
            ccw = u[0] * rel[:, 1] - u[1] * rel[:, 0] > 0
            out[b.index] += np.sum((density(p) * RR.ravel())[ccw]) * dr * dt
    return out


@pytest.mark.parametrize("name", ["four", "in_hole", "off"])
def test_ring_tables_match_the_definition_of_the_detour_regions(fields, name):
    f = fields[name]
    g = f.geometry
    rng = np.random.default_rng(7)
    for _ in range(3):
        # many bars inside one hole's span (nested detours), the rest anywhere
        k = rng.integers(g.phi.size)
        inside = g.phi[k] + rng.uniform(-1, 1, 3) * g.alpha[k, -1]
        rest = rng.uniform(0, TWO_PI, f.n_agents - 3)
        psi = np.sort(np.mod(np.concatenate([inside, rest]), TWO_PI))
        want = detour_mass_by_polar_quadrature(f, paper_density, psi)
        got = f.detour_masses(psi)
        assert np.count_nonzero(got) >= 2
        # measured: ≤ 3e-7 absolute at this grid, 3e-8 at 200 × 20000
        np.testing.assert_allclose(got, want, atol=1e-6 * f.ring_masses.max(), rtol=1e-4)


# -- continuity and the rule's jumps --------------------------------------------------------------
def _plan(f: WorkloadField, psi):
    rank, detour, _ = f.geometry.detour_plan(unwrap_ring(psi))
    return np.where(detour, rank, -1)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_tiny_phase_change_gives_a_tiny_workload_change_except_at_rule_events(fields, data):
    f = fields[data.draw(st.sampled_from(sorted(fields)))]
    psi = data.draw(phases_for(f))
    pt = unwrap_ring(psi)
    gaps = np.diff(np.append(pt, pt[0] + TWO_PI))
    j = data.draw(st.integers(0, f.n_agents - 1))
    eps = data.draw(st.sampled_from([1e-9, -1e-9, 1e-6, -1e-6]))
    # move bar j without passing a neighbour
    if eps > 0 and gaps[j] <= eps or eps < 0 and gaps[j - 1] <= -eps:
        return
    moved = pt.copy()
    moved[j] += eps
    dm = np.abs(f.sector_workloads(moved) - f.sector_workloads(pt)).max()
    lipschitz = 2.05 * f.omega_max * abs(eps)  # |∂C_j/∂ψ_j| ≤ ω̂ + ring density ≤ 2 ω_max
    if np.array_equal(_plan(f, moved), _plan(f, pt)):
        assert dm <= lipschitz + 1e-13
    else:
        assert dm <= f.discontinuity_bound * (1 + 1e-9) + lipschitz + 1e-13


def test_entering_a_buffer_circle_on_the_clockwise_side_moves_the_whole_ring_at_once(field4):
    f = field4
    g = f.geometry
    a1 = g.alpha[0, 0]
    far = g.phi[0] + np.array([1.2, 2.2, 3.2, 4.2, 5.2])  # outside every span of hole 0
    for e in (1e-7, 1e-10):
        before = f.sector_workloads(np.mod(np.append(g.phi[0] - a1 - e, far), TWO_PI))
        after = f.sector_workloads(np.mod(np.append(g.phi[0] - a1 + e, far), TWO_PI))
        jump = after - before
        # bar 0 (rank 1) starts going round the far side: its rank-1 ring leaves sector 0 for
        # sector 5 (the one behind bar 0)
        ring = f.ring_masses[0, 0]
        assert jump[0] == pytest.approx(-ring, rel=1e-4)
        assert jump[5] == pytest.approx(ring, rel=1e-4)
        assert np.abs(jump[1:5]).max() < 1e-6 * ring
        assert ring <= f.discontinuity_bound


def test_leaving_on_the_counter_clockwise_side_is_continuous(field4):
    f = field4
    g = f.geometry
    a1 = g.alpha[0, 0]
    far = g.phi[0] + np.array([1.2, 2.2, 3.2, 4.2, 5.2])
    d = [f.sector_workloads(np.mod(np.append(g.phi[0] + a1 + e, far), TWO_PI)) for e in (-1e-9, 1e-9)]
    assert np.abs(d[1] - d[0]).max() < 1e-8


def test_a_bar_joining_the_candidates_shifts_the_others_ranks_by_less_than_the_bound(field4):
    f = field4
    g = f.geometry
    ahat = g.alpha[0, -1]
    # bars 1, 2 go round hole 0; bar 0 crosses the outermost tangent on the clockwise side
    base = g.phi[0] + np.array([0.0, -0.15, 0.1, 2.0, 3.0, 4.0])
    out = base.copy()
    out[0] = g.phi[0] - ahat - 1e-9
    inn = base.copy()
    inn[0] = g.phi[0] - ahat + 1e-9
    m_out, m_in = (f.sector_workloads(np.mod(p, TWO_PI)) for p in (out, inn))
    ranks_out, ranks_in = _plan(f, np.mod(out, TWO_PI))[0], _plan(f, np.mod(inn, TWO_PI))[0]
    np.testing.assert_array_equal(ranks_in[1:3], ranks_out[1:3] + 1)
    jump = np.abs(m_in - m_out).max()
    assert 0 < jump <= f.ring_masses[0, -1]


# -- other constructors and views -----------------------------------------------------------------
def test_weighted_points_field_conserves_their_mass_and_agrees_with_the_density_field(field4):
    n = 1400
    h = 2.0 / n
    x = (np.arange(n) + 0.5) * h - 1
    X, Y = np.meshgrid(x, x, indexing="ij")
    p = np.column_stack([X.ravel(), Y.ravel()])
    p = p[FOUR_HOLES.contains(p)]
    w = paper_density(p) * h * h
    fp = WorkloadField.from_weighted_points(FOUR_HOLES, p, w, paper_density, 6, 0.02,
                                            angular_bins=2048)
    assert fp.total_mass == pytest.approx(w.sum(), rel=1e-13)
    psi = np.array([0.3, 0.42, 0.5, 2.0, 3.5, 6.1])
    m = fp.sector_workloads(psi)
    assert m.sum() == pytest.approx(w.sum(), rel=1e-13)
    # same ring tables from the same callable
    np.testing.assert_allclose(fp.detour_masses(psi), field4.detour_masses(psi), rtol=1e-12)
    np.testing.assert_allclose(m, field4.sector_workloads(psi), atol=1e-3)


def test_sector_of_on_the_field_is_the_membership_rule(field4):
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1, 1, (5000, 2))
    psi = np.array([0.3, 0.42, 0.5, 2.0, 3.5, 6.1])
    np.testing.assert_array_equal(field4.sector_of(pts, psi),
                                  sector_of(pts, psi, FOUR_HOLES, 0.02))
    assert np.all(field4.sector_of(pts, psi)[~FOUR_HOLES.contains(pts)] == -1)


def test_fewer_phases_than_agents_are_allowed_and_more_are_refused(field4):
    m = field4.sector_workloads(np.array([0.0, 2.0, 4.0]))
    assert m.sum() == pytest.approx(field4.total_mass, rel=1e-12)
    with pytest.raises(ValueError, match="at most 6 bars"):
        field4.sector_workloads(np.linspace(0, 6, 7))


def test_geometry_is_validated_at_construction():
    with pytest.raises(NMaxExceededError, match="overlap"):
        WorkloadField(CircleDomain([[0.3, 0.3], [0.3, -0.3]], [0.2, 0.2]), uniform(1.0), 6, 0.1)
    with pytest.raises(ValueError, match="buffer ring of hole 0"):
        WorkloadField(FOUR_HOLES, uniform(1.0), 6, 0.02, c=(0.45, 0.2 - 0.121))


def test_sector_of_reuses_the_points_but_follows_their_values(field4):
    """Repeated calls on one array of points (the cost quadrature, every round) give the rule's
    labels bit for bit for every ψ, with detours at every hole; new points, or the same array
    changed in place, are labelled afresh; the field's saved state carries no points."""
    rng = np.random.default_rng(5)
    pts = rng.uniform(-1, 1, (4000, 2))
    phi = np.arctan2(FOUR_HOLES.centers[:, 1], FOUR_HOLES.centers[:, 0])
    for _ in range(12):
        psi = np.sort(np.mod(np.concatenate([phi + rng.normal(0, 0.05, 4), rng.uniform(0, TWO_PI, 2)]), TWO_PI))
        np.testing.assert_array_equal(field4.sector_of(pts, psi), sector_of(pts, psi, FOUR_HOLES, 0.02))
    psi = np.sort(np.mod(phi[[0, 1, 2, 3, 0, 2]] + [0.0, 0.0, 0.0, 0.0, 0.3, 0.3], TWO_PI))
    first = field4.sector_of(pts, psi)
    pts[:2000] = rng.uniform(-1, 1, (2000, 2))
    np.testing.assert_array_equal(field4.sector_of(pts, psi), sector_of(pts, psi, FOUR_HOLES, 0.02))
    assert np.any(field4.sector_of(pts, psi) != first)
    other = rng.uniform(-1, 1, (300, 2))
    np.testing.assert_array_equal(field4.sector_of(other, psi), sector_of(other, psi, FOUR_HOLES, 0.02))
    restored = WorkloadField.from_state(FOUR_HOLES, 6, 0.02, field4.state())
    np.testing.assert_array_equal(restored.sector_of(pts, psi), field4.sector_of(pts, psi))
