"""Workload densities: a safe expression language for ρ on Ξ (r, θ) or on S (x, y, z), and the
exact transport ρ̂ dA_Ξ = ρ dA_S between the surface and the ball world (paper §2, eq. after (1)).

Expressions are parsed with `ast` and evaluated by walking the tree over numpy arrays; nothing
is ever passed to `eval`, so a scenario file cannot run code.
"""
from __future__ import annotations

import ast
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from matplotlib.tri import Triangulation, TrapezoidMapTriFinder

from poricov.mapper.circles import CircleDomain
from poricov.mapper.laplacian import face_areas

PAPER_DENSITY = "exp(sin(theta)**2 + cos(theta)) + 0.01*r"
"""The paper's simulation density ρ(θ, r) on Ξ (§5); ∫ over the unit disk = 6.6332."""

XI_VARIABLES = ("r", "theta")
SURFACE_VARIABLES = ("x", "y", "z")

# name → (numpy function, number of positional arguments)
_FUNCTIONS: dict[str, tuple[Callable[..., np.ndarray], int]] = {
    "exp": (np.exp, 1),
    "log": (np.log, 1),
    "sqrt": (np.sqrt, 1),
    "sin": (np.sin, 1),
    "cos": (np.cos, 1),
    "tan": (np.tan, 1),
    "arctan2": (np.arctan2, 2),
    "atan2": (np.arctan2, 2),
    "abs": (np.abs, 1),
    "minimum": (np.minimum, 2),
    "maximum": (np.maximum, 2),
}
_CONSTANTS = {"pi": np.pi, "e": np.e}
_BINOPS = {ast.Add: np.add, ast.Sub: np.subtract, ast.Mult: np.multiply, ast.Div: np.divide, ast.Pow: np.power}
_UNARYOPS = {ast.USub: np.negative, ast.UAdd: np.positive}


class DensityError(ValueError):
    """A density expression, per-vertex array or transported density is not admissible."""


@dataclass(frozen=True)
class DensityExpression:
    """A parsed, whitelisted expression of the named variables.

    expr      : the source text.
    variables : the variable names it may use (e.g. ("r", "theta")).
    Call with keyword arrays, one per variable; returns the broadcast float64 result.
    """

    expr: str
    variables: tuple[str, ...]
    _tree: ast.Expression

    def __call__(self, **values: np.ndarray) -> np.ndarray:
        missing = set(self.variables) - set(values)
        if missing:
            raise DensityError(f"density expression {self.expr!r} needs values for {sorted(missing)}.")
        env = {k: np.asarray(v, dtype=float) for k, v in values.items()}
        with np.errstate(all="ignore"):
            return np.asarray(_evaluate(self._tree.body, env), dtype=float)


def _token(expr: str, node: ast.AST) -> str:
    seg = ast.get_source_segment(expr, node)
    return seg if seg is not None else type(node).__name__


def _check(expr: str, node: ast.AST, variables: tuple[str, ...]) -> None:
    """Reject every node outside the whitelist, naming the offending source token."""
    if isinstance(node, ast.Expression):
        _check(expr, node.body, variables)
    elif isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
            raise DensityError(f"density expression {expr!r}: literal {_token(expr, node)!r} is not a real number.")
    elif isinstance(node, ast.Name):
        if node.id not in variables and node.id not in _CONSTANTS:
            allowed = ", ".join(variables + tuple(_CONSTANTS))
            raise DensityError(f"density expression {expr!r}: unknown name {node.id!r} (allowed names: {allowed}).")
    elif isinstance(node, ast.BinOp):
        if type(node.op) not in _BINOPS:
            raise DensityError(
                f"density expression {expr!r}: operator in {_token(expr, node)!r} is not allowed "
                "(allowed: + - * / ** and unary -)."
            )
        _check(expr, node.left, variables)
        _check(expr, node.right, variables)
    elif isinstance(node, ast.UnaryOp):
        if type(node.op) not in _UNARYOPS:
            raise DensityError(f"density expression {expr!r}: unary operator in {_token(expr, node)!r} is not allowed.")
        _check(expr, node.operand, variables)
    elif isinstance(node, ast.Call):
        if not isinstance(node.func, ast.Name):
            raise DensityError(
                f"density expression {expr!r}: call of {_token(expr, node.func)!r} is not allowed "
                f"(only {', '.join(_FUNCTIONS)})."
            )
        name = node.func.id
        if name not in _FUNCTIONS:
            raise DensityError(
                f"density expression {expr!r}: function {name!r} is not allowed (allowed: {', '.join(_FUNCTIONS)})."
            )
        if node.keywords or any(isinstance(a, ast.Starred) for a in node.args):
            raise DensityError(f"density expression {expr!r}: {_token(expr, node)!r} may take positional arguments only.")
        arity = _FUNCTIONS[name][1]
        if len(node.args) != arity:
            raise DensityError(
                f"density expression {expr!r}: {name} takes {arity} argument(s), got {len(node.args)} in {_token(expr, node)!r}."
            )
        for a in node.args:
            _check(expr, a, variables)
    elif isinstance(node, ast.Attribute):
        raise DensityError(f"density expression {expr!r}: attribute access {_token(expr, node)!r} is not allowed.")
    elif isinstance(node, ast.Lambda):
        raise DensityError(f"density expression {expr!r}: lambda {_token(expr, node)!r} is not allowed.")
    else:
        raise DensityError(
            f"density expression {expr!r}: {type(node).__name__} {_token(expr, node)!r} is not allowed "
            "(only numbers, variables, + - * / **, and whitelisted functions)."
        )


def _evaluate(node: ast.AST, env: dict[str, np.ndarray]) -> np.ndarray | float:
    if isinstance(node, ast.Constant):
        return float(node.value)
    if isinstance(node, ast.Name):
        return env[node.id] if node.id in env else _CONSTANTS[node.id]
    if isinstance(node, ast.BinOp):
        return _BINOPS[type(node.op)](_evaluate(node.left, env), _evaluate(node.right, env))
    if isinstance(node, ast.UnaryOp):
        return _UNARYOPS[type(node.op)](_evaluate(node.operand, env))
    if isinstance(node, ast.Call):
        return _FUNCTIONS[node.func.id][0](*(_evaluate(a, env) for a in node.args))
    raise DensityError(f"unexpected node {type(node).__name__}")  # unreachable after _check


def parse_expression(expr: str, variables: tuple[str, ...] | list[str]) -> DensityExpression:
    """Parse and whitelist `expr` over `variables`; raises DensityError naming the bad token."""
    if not isinstance(expr, str) or not expr.strip():
        raise DensityError(f"density expression must be a non-empty string, got {expr!r}.")
    variables = tuple(variables)
    try:
        tree = ast.parse(expr.strip(), mode="eval")
    except SyntaxError as err:
        raise DensityError(f"density expression {expr!r} is not valid syntax: {err.msg} (column {err.offset}).") from None
    _check(expr.strip(), tree, variables)
    return DensityExpression(expr.strip(), variables, tree)


def _finite_nonnegative(values: np.ndarray, what: str, points: np.ndarray | None = None) -> np.ndarray:
    bad = ~np.isfinite(values)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        where = f" e.g. at {points[i].tolist()}" if points is not None else f" e.g. at index {i}"
        raise DensityError(f"{what} is not finite at {int(bad.sum())} of {values.size} points{where}.")
    neg = values < 0
    if neg.any():
        i = int(np.argmin(values))
        where = f" at {points[i].tolist()}" if points is not None else f" at index {i}"
        raise DensityError(
            f"{what} is negative at {int(neg.sum())} of {values.size} points (min {values[i]:.6g}{where}); densities must be ≥ 0."
        )
    return values


def density_on_xi(expr: str, domain: CircleDomain | None = None) -> Callable[[np.ndarray], np.ndarray]:
    """ρ̂ on Ξ from an expression of r and θ ∈ [0, 2π) (polar coordinates about the origin).

    Returns f(points (q, 2)) -> (q,) float64. With `domain`, f is zero outside Ξ (outside the unit
    disk and inside the holes), as the paper defines it. Raises DensityError on evaluation if a
    value is negative or not finite.
    """
    parsed = parse_expression(expr, XI_VARIABLES)

    def rho_hat(points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        r = np.hypot(p[:, 0], p[:, 1])
        theta = np.mod(np.arctan2(p[:, 1], p[:, 0]), 2 * np.pi)
        out = np.broadcast_to(parsed(r=r, theta=theta), r.shape).astype(float)
        if domain is not None:
            out = np.where(domain.contains(p), out, 0.0)
        return _finite_nonnegative(out, f"density {parsed.expr!r} on Ξ", p)

    return rho_hat


def density_on_surface(expr: str) -> Callable[[np.ndarray], np.ndarray]:
    """ρ on S from an expression of x, y, z. Returns f(points (q, 3)) -> (q,) float64."""
    parsed = parse_expression(expr, SURFACE_VARIABLES)

    def rho(points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        out = np.broadcast_to(parsed(x=p[:, 0], y=p[:, 1], z=p[:, 2]), (p.shape[0],)).astype(float)
        return _finite_nonnegative(out, f"density {parsed.expr!r} on S", p)

    return rho


# ---------------------------------------------------------------------------------------------
# Quadrature on triangles, in barycentric coordinates (rows sum to 1) with weights summing to 1.

_RULES: dict[int, tuple[np.ndarray, np.ndarray]] = {
    # edge midpoints: exact for polynomials of degree 2
    3: (np.array([[0.5, 0.5, 0.0], [0.0, 0.5, 0.5], [0.5, 0.0, 0.5]]), np.full(3, 1.0 / 3.0)),
    # Dunavant / Strang–Fix 6-point rule: exact for degree 4
    6: (
        np.array(
            [
                [0.108103018168070, 0.445948490915965, 0.445948490915965],
                [0.445948490915965, 0.108103018168070, 0.445948490915965],
                [0.445948490915965, 0.445948490915965, 0.108103018168070],
                [0.816847572980459, 0.091576213509771, 0.091576213509771],
                [0.091576213509771, 0.816847572980459, 0.091576213509771],
                [0.091576213509771, 0.091576213509771, 0.816847572980459],
            ]
        ),
        np.array([0.223381589678011] * 3 + [0.109951743655322] * 3),
    ),
}


def triangle_rule(rule: int) -> tuple[np.ndarray, np.ndarray]:
    """(barycentric (k, 3), weights (k,)) of the 3-point (degree 2) or 6-point (degree 4) rule."""
    if rule not in _RULES:
        raise ValueError(f"quadrature rule must be 3 or 6 points, got {rule!r}.")
    return _RULES[rule]


def _mesh_arrays(V: np.ndarray, F: np.ndarray, dim: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    V = np.asanyarray(V, dtype=float)
    F = np.asanyarray(F, dtype=np.int64)
    if V.ndim != 2 or (dim is not None and V.shape[1] != dim) or V.shape[1] not in (2, 3):
        raise ValueError(f"vertices must be (n, {dim or '2|3'}) floats, got shape {V.shape}.")
    if F.ndim != 2 or F.shape[1] != 3:
        raise ValueError(f"faces must be (m, 3) ints, got shape {F.shape}.")
    if F.size and (F.min() < 0 or F.max() >= V.shape[0]):
        raise ValueError(f"faces index vertices 0..{V.shape[0] - 1}, found {F.min()}..{F.max()}.")
    return V, F


def _cross2(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


SurfaceDensity = np.ndarray | Callable[[np.ndarray], np.ndarray]
"""ρ on S: per-vertex values (n,) (linear on each face) or a callable on (q, 3) points."""


def _per_vertex(rho: np.ndarray, n: int) -> np.ndarray:
    vals = np.asarray(rho, dtype=float)
    if vals.shape != (n,):
        raise DensityError(f"per-vertex density must have shape ({n},), one value per vertex, got {vals.shape}.")
    return _finite_nonnegative(vals, "per-vertex density")


def _rho_at(rho: SurfaceDensity, V: np.ndarray, F: np.ndarray, bary: np.ndarray, faces: np.ndarray | None = None) -> np.ndarray:
    """ρ at barycentric points: bary (q, 3) in faces (q,) or, without faces, (k, 3) in every face → (m, k)."""
    if callable(rho):
        if faces is None:
            pts = np.einsum("kj,mjd->mkd", bary, V[F])
            vals = np.asarray(rho(pts.reshape(-1, V.shape[1])), dtype=float).reshape(pts.shape[:2])
        else:
            pts = np.einsum("qj,qjd->qd", bary, V[F[faces]])
            vals = np.asarray(rho(pts), dtype=float).reshape(-1)
        return _finite_nonnegative(vals.reshape(-1), "surface density").reshape(vals.shape)
    vals = _per_vertex(rho, V.shape[0])
    if faces is None:
        return vals[F] @ bary.T
    return np.einsum("qj,qj->q", bary, vals[F[faces]])


def face_quadrature(V: np.ndarray, F: np.ndarray, rho: SurfaceDensity, rule: int = 6
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quadrature points of every face with ρ there: (points (m, k, d), ρ (m, k), weights (m, k)).

    V : (n, d) float with d = 3 (S) or 2 (Ξ), F : (m, 3) int; weights are area × rule weight, so
    Σ_k weights·ρ·g(points) ≈ ∫_f g ρ dA. ρ per vertex (n,) is interpolated linearly; a callable
    ρ is evaluated on the (m·k, d) points. Raises DensityError if ρ is negative or not finite.
    """
    V, F = _mesh_arrays(V, F)
    bary, w = triangle_rule(rule)
    pts = np.einsum("kj,mjd->mkd", bary, V[F])
    vals = _rho_at(rho, V, F, bary)
    return pts, vals, face_areas(V, F)[:, None] * w[None, :]


def face_masses_from_surface(V: np.ndarray, F: np.ndarray, rho: SurfaceDensity, rule: int = 6) -> np.ndarray:
    """(m,) workload ∫_f ρ dA_S of each face of S.

    V : (n, 3) float, F : (m, 3) int. ρ per vertex (n,) is linear on each face and integrated
    exactly (area × mean of the corner values); a callable ρ on (q, 3) points is integrated with the
    3-point (degree 2) or 6-point (degree 4) rule.
    """
    V, F = _mesh_arrays(V, F, dim=3)
    _, vals, wa = face_quadrature(V, F, rho, rule)
    return (vals * wa).sum(axis=1)


def face_masses_from_xi(W: np.ndarray, F: np.ndarray, rho_hat: Callable[[np.ndarray], np.ndarray], rule: int = 6) -> np.ndarray:
    """(m,) workload ∫_{τ(f)} ρ̂ dA_Ξ of each mapped face, for a density given on Ξ (e.g. the paper's).

    W : (n, 2) float, the mesh's image in Ξ; F : (m, 3) int. By ρ̂ dA_Ξ = ρ dA_S this is also the
    face's workload on S.
    """
    W, F = _mesh_arrays(W, F, dim=2)
    if not callable(rho_hat):
        raise DensityError("face_masses_from_xi needs ρ̂ as a callable on (q, 2) Ξ points.")
    _, vals, wa = face_quadrature(W, F, rho_hat, rule)
    return (vals * wa).sum(axis=1)


class XiDensityFromSurface:
    """ρ̂(ξ) = ρ(τ⁻¹ξ) · area_S(f) / area_Ξ(f) for ξ in the mapped face f, zero outside the mesh.

    τ is taken piecewise linear (the mesh map V → W), so the Jacobian determinant of τ⁻¹ is the
    constant area ratio of the face and ∫_{τ(f)} ρ̂ dA_Ξ = ∫_f ρ dA_S exactly. Call with (q, 2)
    points; `face_of(points)` gives the containing face (−1 outside).
    """

    def __init__(self, V: np.ndarray, F: np.ndarray, W: np.ndarray, rho: SurfaceDensity):
        V, F = _mesh_arrays(V, F, dim=3)
        W, _ = _mesh_arrays(W, F, dim=2)
        if W.shape[0] != V.shape[0]:
            raise ValueError(f"W must give one Ξ point per vertex: {V.shape[0]} vertices, {W.shape[0]} points.")
        signed = 0.5 * _cross2(W[F[:, 1]] - W[F[:, 0]], W[F[:, 2]] - W[F[:, 0]])
        pos, neg = int((signed > 0).sum()), int((signed < 0).sum())
        if min(pos, neg) > 0 or pos + neg < F.shape[0]:
            raise DensityError(
                f"the map W folds or degenerates ({min(pos, neg)} flipped, {F.shape[0] - pos - neg} zero-area "
                "faces): density transport needs an injective map."
            )
        if callable(rho):
            self._rho: SurfaceDensity = rho
        else:
            self._rho = _per_vertex(rho, V.shape[0])
        self.V, self.F, self.W = V, F, W
        self.area_ratio = face_areas(V, F) / np.abs(signed)
        """(m,) area_S / area_Ξ per face: det J_{τ⁻¹} of the piecewise-linear map."""
        # matplotlib wants anticlockwise triangles; the order (hence the face ids) is kept
        ccw = F if pos else F[:, [0, 2, 1]]
        self._tri = Triangulation(W[:, 0], W[:, 1], ccw)
        self._finder = TrapezoidMapTriFinder(self._tri)
        self._inv = self._affine_inverses()

    def _affine_inverses(self) -> np.ndarray:
        a, b, c = (self.W[self.F[:, k]] for k in range(3))
        m = np.stack([b - a, c - a], axis=2)  # (m, 2, 2): columns are edge vectors
        return np.linalg.inv(m)

    def face_of(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        return np.asarray(self._finder(p[:, 0], p[:, 1]), dtype=np.int64)

    def barycentric(self, points: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """(q, 3) barycentric coordinates of points in the given mapped faces."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        st = np.einsum("qij,qj->qi", self._inv[faces], p - self.W[self.F[faces, 0]])
        return np.column_stack([1.0 - st.sum(axis=1), st])

    def preimage(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(τ⁻¹ξ (q, 3) with NaN outside the mesh, face (q,) with −1 outside)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        f = self.face_of(p)
        out = np.full((p.shape[0], 3), np.nan)
        inside = f >= 0
        if inside.any():
            bc = self.barycentric(p[inside], f[inside])
            out[inside] = np.einsum("qj,qjd->qd", bc, self.V[self.F[f[inside]]])
        return out, f

    def __call__(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        f = self.face_of(p)
        out = np.zeros(p.shape[0])
        inside = f >= 0
        if inside.any():
            bc = np.clip(self.barycentric(p[inside], f[inside]), 0.0, 1.0)
            bc /= bc.sum(axis=1, keepdims=True)
            rho = _rho_at(self._rho, self.V, self.F, bc, faces=f[inside])
            out[inside] = rho * self.area_ratio[f[inside]]
        return out


def xi_density_from_surface(V: np.ndarray, F: np.ndarray, W: np.ndarray, rho: SurfaceDensity) -> XiDensityFromSurface:
    """ρ̂ on Ξ transported from ρ on S through the mesh map V → W (ρ̂ dA_Ξ = ρ dA_S).

    V : (n, 3) float, F : (m, 3) int, W : (n, 2) float (τ of each vertex); ρ per vertex (n,) or a
    callable on (q, 3) points. Returns a callable on (q, 2) Ξ points, zero outside the mapped mesh
    (hence inside the holes). Raises DensityError if W folds.
    """
    return XiDensityFromSurface(V, F, W, rho)
