"""Metric length ∫(1 + σ_0) ds of straight segments of Ξ (the edges and links of the geodesic grid,
poricov.agent.geodesic), integrated exactly enough that a graph path is a real path's length.

Each segment's least clearance splits it into two pieces, each integrated by Gauss–Legendre under
a geometric change of variable that makes the (μ s)⁻¹ boundary layer of σ constant. Work comes in
chunks of _EDGE_CHUNK segments; `run_chunks` spreads the chunks of several segment sets over a
Runner (e.g. forked processes) and gives the values one call per set gives.

Pure: numpy only; no clock, no processes (a Runner is passed in).
"""
from __future__ import annotations

import math
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from poricov.agent.length_metric import LengthMetric, _as_points

_GAUSS_ORDER = 6
_EDGE_CHUNK = 40_000

Runner = Callable[[Callable[[Any], Any], Sequence[Any]], Iterable[Any]]
"""runner(fn, jobs) → fn(job) for every job, in job order (an iterable). Jobs must not depend on each
other; a runner may compute them anywhere (serial_runner here, forked processes in
poricov.runtime.setup.parallel), the results are the same."""


def serial_runner(fn: Callable[[Any], Any], jobs: Sequence[Any]) -> Iterable[Any]:
    """The jobs one after the other, here."""
    return map(fn, jobs)


def run_chunks(metric: LengthMetric, pairs: Sequence[tuple[np.ndarray, np.ndarray]], runner: Runner | None = None,
               per_segment: bool = False) -> list[tuple[np.ndarray, np.ndarray]]:
    """[segment_metric_lengths(metric, a, b, per_segment) for (a, b) in pairs], its chunks computed
    by `runner` (default: here, one after the other): the same chunks, so the same values."""
    pairs = [(_as_points(a), _as_points(b)) for a, b in pairs]
    jobs = [(i, lo, min(len(a), lo + _EDGE_CHUNK)) for i, (a, _) in enumerate(pairs)
            for lo in range(0, len(a), _EDGE_CHUNK)]

    def job(j):
        i, lo, hi = j
        return _segment_chunk(metric, pairs[i][0][lo:hi], pairs[i][1][lo:hi], per_segment)

    out = [(np.empty(len(a)), np.empty(len(a), dtype=bool)) for a, _ in pairs]
    for (i, lo, hi), (w, vis) in zip(jobs, (runner or serial_runner)(job, jobs)):
        out[i][0][lo:hi] = w
        out[i][1][lo:hi] = vis
    return out


def segment_metric_lengths(metric: LengthMetric, a: np.ndarray, b: np.ndarray,
                           per_segment: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Metric lengths ∫_a^b (1 + σ_0) ds of the straight segments a→b, and whether each stays in Ξ.

    a, b        : (n, 2) segment ends. Returns (length (n,), visible (n,) bool); invisible segments
                  (that touch a hole or leave the disk) get length +inf.
    per_segment : a boundary whose σ stays below _SIGMA_DROP along a segment is left out of that
                  segment, so each length depends on its segment alone. By default it is left out
                  of a chunk of _EDGE_CHUNK segments only when that holds for all of them, so a
                  length depends, by ~1e-15, on which segments share its chunk.
    """
    a = _as_points(a)
    b = _as_points(b)
    n = a.shape[0]
    length = np.empty(n)
    visible = np.empty(n, dtype=bool)
    for lo in range(0, n, _EDGE_CHUNK):
        sl = slice(lo, min(n, lo + _EDGE_CHUNK))
        length[sl], visible[sl] = _segment_chunk(metric, a[sl], b[sl], per_segment)
    return length, visible


def _segment_chunk(metric: LengthMetric, a: np.ndarray, b: np.ndarray,
                   per_segment: bool = False) -> tuple[np.ndarray, np.ndarray]:
    dom = metric.domain
    n, k = a.shape[0], dom.n_holes
    d = b - a
    seg = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
    l2 = np.where(seg > 0, seg * seg, 1.0)
    # Least clearance along the segment, boundary by boundary: a hole's is at the segment point
    # closest to its centre, the unit circle's at an end (its clearance is concave along a chord).
    s_min = np.empty((k + 1, n))
    t_at = np.empty((k + 1, n))
    for j, ((cx, cy), r) in enumerate(zip(dom.centers.tolist(), dom.radii.tolist())):
        t = np.clip(((cx - a[:, 0]) * d[:, 0] + (cy - a[:, 1]) * d[:, 1]) / l2, 0.0, 1.0)
        px, py = a[:, 0] + t * d[:, 0] - cx, a[:, 1] + t * d[:, 1] - cy
        s_min[j] = np.sqrt(px * px + py * py) - r
        t_at[j] = t
    s0 = 1.0 - np.sqrt(a[:, 0] * a[:, 0] + a[:, 1] * a[:, 1])
    s1 = 1.0 - np.sqrt(b[:, 0] * b[:, 0] + b[:, 1] * b[:, 1])
    s_min[k] = np.minimum(s0, s1)
    t_at[k] = np.where(s0 <= s1, 0.0, 1.0)
    arg = np.argmin(s_min, axis=0)
    visible = s_min[arg, np.arange(n)] > 0
    out = np.full(n, np.inf)
    if np.isinf(metric.mu):
        out[visible] = seg[visible]
        return out, visible
    idx = np.flatnonzero(visible)
    a, d, seg = a[idx], d[idx], seg[idx]
    t_min = t_at[arg[idx], idx]
    rows = s_min[:, idx] if metric.outer_term else s_min[:k, idx]   # σ-carrying boundaries
    # distance to the nearest σ-carrying boundary at the least-clearance point and at both ends
    s_a = metric.sigma_clearance(a + t_min[:, None] * d)
    xg, wg = np.polynomial.legendre.leggauss(_GAUSS_ORDER)
    v = 0.5 * (xg + 1.0)
    wv = 0.5 * wg
    ts, cs = [], []
    for end in (0.0, 1.0):
        span = np.abs(end - t_min)  # in units of the whole segment
        direction = np.sign(end - t_min)
        s_b = metric.sigma_clearance(a + end * d)
        # s grows roughly linearly from s_a (least clearance) to s_b; with t = span·expm1(λv)/expm1(λ),
        # λ = ln(s_b / s_a), the dominant (μ s)⁻¹ part of σ becomes constant in v.
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = np.log(np.where(np.isfinite(s_b) & np.isfinite(s_a), s_b, 1.0) /
                         np.where(np.isfinite(s_a) & np.isfinite(s_b), s_a, 1.0))
        lam = np.clip(np.nan_to_num(lam, nan=0.0), 0.0, 40.0)
        small = lam < 1e-6
        lam_safe = np.where(small, 1.0, lam)
        em = np.expm1(lam_safe)
        u = np.where(small[:, None], v[None], np.expm1(lam_safe[:, None] * v[None]) / em[:, None])
        du = np.where(small[:, None], 1.0, lam_safe[:, None] * np.exp(lam_safe[:, None] * v[None]) / em[:, None])
        ts.append(t_min[:, None] + direction[:, None] * span[:, None] * u)
        cs.append((span * seg)[:, None] * wv[None] * du)
    t = np.hstack(ts)          # (m, 2g) parameters of the Gauss points of both pieces
    coef = np.hstack(cs)
    with np.errstate(invalid="ignore"):
        length = coef.sum(axis=1) + np.einsum("mg,mg->m", coef, _sigma_on_segments(metric, a, d, t, rows, per_segment))
    out[idx] = np.where(np.isnan(length), np.inf, length)   # 0·∞ on a piece of zero span at ∂Ξ
    return out, visible


# A boundary whose least clearance along a segment exceeds ln(1 + 1/_SIGMA_DROP)/μ contributes
# σ_k < _SIGMA_DROP to it: it is left out of a chunk's integrand when that holds for every segment
# of the chunk (per_segment: left out of each segment for which it holds).
_SIGMA_DROP = 1e-10


def _sigma_on_segments(metric: LengthMetric, a: np.ndarray, d: np.ndarray, t: np.ndarray,
                       s_min: np.ndarray, per_segment: bool = False) -> np.ndarray:
    """(m, g) σ_0 at the points a + t·d of m segments (t (m, g)); s_min (k', m): each σ-carrying
    boundary's least clearance along each segment (holes first, the unit circle last).
    per_segment: see segment_metric_lengths."""
    dom, mu = metric.domain, metric.mu
    s_cut = math.log1p(1.0 / _SIGMA_DROP) / mu
    out = np.zeros(t.shape)
    x = a[:, 0, None] + t * d[:, 0, None]
    y = a[:, 1, None] + t * d[:, 1, None]
    circles = list(zip(dom.centers.tolist(), dom.radii.tolist()))
    if metric.outer_term:
        circles.append(None)
    s, tmp = np.empty(t.shape), np.empty(t.shape)
    for j, circle in enumerate(circles):
        near = s_min[j] < s_cut
        if not near.any():
            continue
        if circle is None:
            np.multiply(x, x, out=s)
            np.multiply(y, y, out=tmp)
            s += tmp
            np.sqrt(s, out=s)
            np.subtract(1.0, s, out=s)
        else:
            (cx, cy), r = circle
            np.subtract(x, cx, out=s)
            s *= s
            np.subtract(y, cy, out=tmp)
            tmp *= tmp
            s += tmp
            np.sqrt(s, out=s)
            s -= r
        # σ = 1/(e^{μs} − 1) = e^{−μs}/(1 − e^{−μs}); +inf where a segment that grazes ∂Ξ
        # reaches it in rounding (s ≤ 0), which makes that segment's length +inf
        np.maximum(s, 0.0, out=s)
        s *= -mu
        np.exp(s, out=s)
        np.subtract(1.0, s, out=tmp)
        with np.errstate(divide="ignore"):
            s /= tmp
        if per_segment:
            s[~near] = 0.0   # finite there (clearance ≥ s_cut > 0): those rows stay as they are
        out += s
    return out

