"""Metric lengths of straight segments (agent/geodesic.py segment_metric_lengths), the edge
weights of the geodesic grid: against a fine composite Gauss quadrature of ∫(1 + σ_0) ds graded
towards each segment's point of least clearance, and in the limits σ ≡ 0 and on ∂Ξ."""
from __future__ import annotations

import numpy as np
import pytest

from poricov.agent.geodesic import segment_metric_lengths
from poricov.agent.length_metric import LengthMetric
from poricov.mapper.circles import CircleDomain

FOUR_HOLES = CircleDomain(np.array([[0.45, 0.1], [-0.35, 0.4], [-0.3, -0.45], [0.25, -0.55]]),
                          np.array([0.15, 0.12, 0.14, 0.1]))


def _random_segments(metric: LengthMetric, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1, 1, (4 * n, 2))
    a = a[metric.clearance(a) > 0][:n]
    ang = rng.uniform(0, 2 * np.pi, len(a))
    length = rng.uniform(0.005, 0.17, len(a))      # grid edges and source links are ≤ 0.17 long
    return a, a + length[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])


def _least_clearance(metric: LengthMetric, a: np.ndarray, b: np.ndarray, samples: int = 1001):
    t = np.linspace(0, 1, samples)
    pts = a[:, None] + t[None, :, None] * (b - a)[:, None]
    c = metric.clearance(pts.reshape(-1, 2)).reshape(len(a), samples)
    return c.min(axis=1), t[np.argmin(c, axis=1)]


def _fine_reference(metric: LengthMetric, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """8-point Gauss on 60 panels per side of the least-clearance point, graded geometrically
    from 1e-9 of the segment: resolves the (μ s)⁻¹ layer of σ wherever the segment meets it."""
    d = b - a
    _, t_min = _least_clearance(metric, a, b)
    x, w = np.polynomial.legendre.leggauss(8)
    grading = np.concatenate([[0.0], np.geomspace(1e-9, 1.0, 60)])
    out = np.zeros(len(a))
    for end in (0.0, 1.0):
        edges = t_min[:, None] + (end - t_min)[:, None] * grading[None]
        mid, half = 0.5 * (edges[:, :-1] + edges[:, 1:]), 0.5 * (edges[:, 1:] - edges[:, :-1])
        t = mid[..., None] + half[..., None] * x
        pts = a[:, None, None] + t[..., None] * d[:, None, None]
        weight = metric.weight(pts.reshape(-1, 2)).reshape(t.shape)
        out += np.abs(np.einsum("npg,g,np->n", weight, w, half))
    return out * np.linalg.norm(d, axis=1)


@pytest.mark.parametrize("outer_term", [True, False])
def test_segment_lengths_match_a_fine_quadrature(outer_term):
    """Measured on 2000 segments (1000 here): median relative error ~1e-12; max 3e-5 for segments ≥ 0.005
    from ∂Ξ, 2e-4 for those ≥ 0.001 away (the Gauss nodes of the least-clearance change of
    variables, 6 per side)."""
    met = LengthMetric(FOUR_HOLES, mu=30.0, outer_term=outer_term)
    a, b = _random_segments(met, 1000, seed=1)
    length, visible = segment_metric_lengths(met, a, b)
    clearance, _ = _least_clearance(met, a, b)
    # visibility is exact; the sampled clearance can only miss a grazing crossing
    assert not np.any(visible & (clearance <= 0)) and np.sum(~visible & (clearance > 0)) <= 5
    assert (~visible).sum() > 50
    a, b, length, clearance = a[visible], b[visible], length[visible], clearance[visible]
    rel = np.abs(length - _fine_reference(met, a, b)) / length
    assert np.median(rel) < 1e-9
    assert rel[clearance >= 0.005].max() < 2e-4
    assert rel[clearance >= 0.001].max() < 2e-3
    # the σ layer is most of the length near ∂Ξ: these segments are far from Euclidean
    assert np.max(length / np.linalg.norm(b - a, axis=1)) > 1.5


def test_segment_lengths_without_weight_are_euclidean_and_touching_ones_are_infinite():
    hard = LengthMetric(FOUR_HOLES, mu=np.inf)
    a, b = _random_segments(hard, 500, seed=2)
    length, visible = segment_metric_lengths(hard, a, b)
    np.testing.assert_allclose(length[visible], np.linalg.norm(b - a, axis=1)[visible], rtol=1e-14)
    assert np.all(np.isinf(length[~visible])) and (~visible).sum() > 10
    met = LengthMetric(FOUR_HOLES, mu=30.0)
    c, r = FOUR_HOLES.centers[1], FOUR_HOLES.radii[1]
    on_circle = c + r * np.array([1.0, 0.0])
    length, visible = segment_metric_lengths(met, np.array([on_circle + [0.1, 0.0]]), np.array([on_circle]))
    assert not visible[0] and np.isinf(length[0])
    # a segment along the circle at a tiny clearance: finite, long (σ ≈ 1/(μ s))
    s = 1e-4
    p, q = c + (r + s) * np.array([np.cos(0.3), np.sin(0.3)]), c + (r + s) * np.array([np.cos(0.31), np.sin(0.31)])
    length, visible = segment_metric_lengths(met, p[None], q[None])
    assert visible[0] and np.isfinite(length[0]) and length[0] > 100 * np.linalg.norm(q - p)
