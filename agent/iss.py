"""Checkable numbers of Lemma 3.1, Theorem 3.1 (exponential ISS of the workload error) and the
agent capacity N_max of eq. Nlimit, and the refusal of a scenario that exceeds it.

Definitions, from the paper unless said otherwise:
* ω_min = min_θ ω̂(θ), the minimum marginal density (eq. mi), about the virtual centre.
* λ₂(L_S) = 2(1 − cos(2π/N)), algebraic connectivity of the N-cycle; γ = k_ψ ω_min λ₂.
* C_g = Σ_k L_k r̂_k with L_k = r̂_k Δθ_k (Lemma 3.1). The paper's Δθ_k = θ_e − θ_s is the
  angular extent of the ring the detour cuts off, measured about the hole centre (its integral
  runs over r ∈ [r̂_k, r̂_{k,i}], a polar coordinate about ô_k). Our choice: Δθ_k = 2π, the
  worst case, because under the decided rule a bar touching its buffer circle on the clockwise
  side moves the whole ring at once (agent/workload.py). All holes are summed, as in the paper
  (the hole containing c, which never detours, makes the number slightly conservative).
* C_δ = N C_g ‖ρ̂‖∞, ‖ρ̂‖∞ the largest density on Ξ. C_δ β is then, to first order in β, the
  mass of the outermost buffer rings, π r̂_k²((1 + Nβ)² − 1) ‖ρ̂‖∞ summed over holes; the
  exact ring area is larger by the factor 1 + Nβ/2 (the paper drops the β² term).
* Ultimate bound ‖e(∞)‖ ≤ C_δ β / γ (Theorem 3.1), reported as the paper states it. It treats
  C_δ β (a mass) as a bound on the disturbance rate δ̂ = ṁ_act − ṁ_nom, so its units are off
  by a time; with the exact workloads the dynamics have no bias, and what remains is chattering
  at the rule's jumps, bounded by the ring mass (WorkloadField.discontinuity_bound).
* d̂_min = smallest gap between two hole circles or between a hole and the outer circle.
* N_max = min{0.5 d̂_min / (r̂_max β), γ ε_max / (C_δ β)} (eq. Nlimit). γ and C_δ depend on N,
  so the second term is evaluated at the N asked for; `n_max_capacity` is the largest integer
  N' that satisfies both terms at N' (the ISS term falls with N, so this is well defined).
* N = 1: nothing to balance (λ₂ = 0, e ≡ 0), so the ISS term is +∞ and the bound 0.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from poricov.agent.partition import NMaxExceededError
from poricov.mapper.circles import CircleDomain

# N ≤ N_max is judged with this relative slack, so that a bound that is an integer in exact
# arithmetic (e.g. 0.5·0.3/(0.2·0.25) = 3) is not lost to rounding.
N_MAX_REL_TOL = 1e-12

__all__ = ["ISSNumbers", "NMaxExceededError", "check_n_max", "cycle_lambda2", "geometric_constant",
           "iss_numbers", "iss_numbers_for_field", "min_separation"]


def cycle_lambda2(n: int) -> float:
    """λ₂(L_S) = 2(1 − cos(2π/n)) of the unweighted n-cycle (0 for n = 1)."""
    n = int(n)
    if n < 1:
        raise ValueError(f"A ring needs at least one agent, got n = {n}.")
    return float(2.0 * (1.0 - np.cos(2.0 * np.pi / n))) if n > 1 else 0.0


def min_separation(domain: CircleDomain) -> float:
    """d̂_min: min over hole pairs of |ô_a − ô_b| − r̂_a − r̂_b and over holes of 1 − |ô_k| − r̂_k
    (inf without holes)."""
    c, r = domain.centers, domain.radii
    if r.size == 0:
        return float("inf")
    d = 1.0 - np.linalg.norm(c, axis=1) - r
    best = float(d.min())
    if r.size > 1:
        dd = np.linalg.norm(c[:, None, :] - c[None, :, :], axis=2) - r[:, None] - r[None, :]
        iu = np.triu_indices(r.size, 1)
        best = min(best, float(dd[iu].min()))
    return best


def geometric_constant(domain: CircleDomain) -> float:
    """C_g = Σ_k L_k r̂_k, L_k = r̂_k Δθ_k, with Δθ_k = 2π (see the module docstring)."""
    r = domain.radii
    return float(np.sum(2.0 * np.pi * r * r))


@dataclass(frozen=True)
class ISSNumbers:
    """Lemma 3.1 / Theorem 3.1 / eq. Nlimit for one scenario.

    n_agents, beta, k_psi, eps_max : the inputs N, β, k_ψ, ε_max.
    omega_min     : ω_min, minimum marginal density.
    rho_inf       : ‖ρ̂‖∞.
    lambda2       : λ₂(L_S) = 2(1 − cos(2π/N)).
    gamma         : γ = k_ψ ω_min λ₂, exponential rate of the workload error.
    c_g           : C_g = Σ_k 2π r̂_k².
    c_delta       : C_δ = N C_g ‖ρ̂‖∞.
    ultimate_bound: C_δ β / γ (paper's Theorem 3.1; 0 for N = 1).
    d_min, r_max  : d̂_min and r̂_max.
    n_max_geometric : 0.5 d̂_min / (r̂_max β).
    n_max_iss     : γ ε_max / (C_δ β), at this N.
    n_max         : min of the two (eq. Nlimit).
    binding       : "geometric" or "iss", the smaller term.
    n_max_capacity: largest integer N' satisfying both terms evaluated at N'.
    beta_max      : largest β that admits n_agents under both terms.
    """

    n_agents: int
    beta: float
    k_psi: float
    eps_max: float
    omega_min: float
    rho_inf: float
    lambda2: float
    gamma: float
    c_g: float
    c_delta: float
    ultimate_bound: float
    d_min: float
    r_max: float
    n_max_geometric: float
    n_max_iss: float
    n_max: float
    binding: str
    n_max_capacity: int
    beta_max: float

    @property
    def admits(self) -> bool:
        """N ≤ N_max."""
        return self.n_agents <= self.n_max * (1 + N_MAX_REL_TOL)


def _iss_term(n: np.ndarray, k_psi: float, omega_min: float, c_g: float, rho_inf: float,
              beta: float, eps_max: float) -> np.ndarray:
    n = np.asarray(n, dtype=float)
    lam = 2.0 * (1.0 - np.cos(2.0 * np.pi / n))
    num = k_psi * omega_min * lam * eps_max
    den = n * c_g * rho_inf * beta
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(den > 0, num / np.where(den > 0, den, 1.0), np.inf)
    return np.where(n <= 1, np.inf, t)


def iss_numbers(domain: CircleDomain, *, n_agents: int, beta: float, k_psi: float,
                omega_min: float, rho_inf: float, eps_max: float) -> ISSNumbers:
    """All of the above for a domain, N, β, k_ψ, ω_min, ‖ρ̂‖∞ and the allowed error ε_max."""
    n = int(n_agents)
    if n < 1:
        raise ValueError(f"n_agents must be ≥ 1, got {n}.")
    for name, v in (("beta", beta), ("k_psi", k_psi), ("eps_max", eps_max)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be positive and finite, got {v}.")
    if not (omega_min >= 0 and rho_inf >= 0):
        raise ValueError(f"omega_min and rho_inf must be ≥ 0, got {omega_min}, {rho_inf}.")
    lam2 = cycle_lambda2(n)
    gamma = k_psi * omega_min * lam2
    c_g = geometric_constant(domain)
    c_delta = n * c_g * rho_inf
    if n == 1 or c_delta == 0:
        ultimate = 0.0
    else:
        ultimate = c_delta * beta / gamma if gamma > 0 else float("inf")
    d_min = min_separation(domain)
    r_max = float(domain.radii.max(initial=0.0))
    n_geo = 0.5 * d_min / (r_max * beta) if r_max > 0 else float("inf")
    n_iss = float(_iss_term(np.array([n]), k_psi, omega_min, c_g, rho_inf, beta, eps_max)[0])
    n_max = min(n_geo, n_iss)
    binding = "geometric" if n_geo <= n_iss else "iss"
    capacity = _capacity(n_geo, k_psi, omega_min, c_g, rho_inf, beta, eps_max)
    # largest β admitting n: geometric n r̂_max β ≤ 0.5 d̂_min; ISS n C_δ β ≤ γ ε_max.
    b_geo = 0.5 * d_min / (r_max * n) if r_max > 0 else float("inf")
    b_iss = gamma * eps_max / (n * c_delta) if (n > 1 and c_delta > 0) else float("inf")
    return ISSNumbers(n_agents=n, beta=float(beta), k_psi=float(k_psi), eps_max=float(eps_max),
                      omega_min=float(omega_min), rho_inf=float(rho_inf), lambda2=lam2,
                      gamma=float(gamma), c_g=c_g, c_delta=float(c_delta),
                      ultimate_bound=float(ultimate), d_min=d_min, r_max=r_max,
                      n_max_geometric=float(n_geo), n_max_iss=n_iss, n_max=float(n_max),
                      binding=binding, n_max_capacity=capacity, beta_max=float(min(b_geo, b_iss)))


def _capacity(n_geo: float, k_psi: float, omega_min: float, c_g: float, rho_inf: float,
              beta: float, eps_max: float) -> int:
    # λ₂(n) ≤ (2π/n)², so the ISS term is ≤ 4π² k ω ε / (n³ C_g ρ β): feasible n are below the
    # cube root of that, which caps the scan.
    den = c_g * rho_inf * beta
    cap_iss = np.inf if den == 0 else np.cbrt(4 * np.pi ** 2 * k_psi * omega_min * eps_max / den) + 2
    cap = min(n_geo * (1 + N_MAX_REL_TOL), cap_iss)
    if not np.isfinite(cap):
        return np.iinfo(np.int64).max
    ns = np.arange(1, int(np.floor(cap)) + 1)
    if ns.size == 0:
        return 0
    slack = 1 + N_MAX_REL_TOL
    ok = (ns <= n_geo * slack) & (ns <= _iss_term(ns, k_psi, omega_min, c_g, rho_inf, beta, eps_max) * slack)
    return int(ns[ok].max()) if ok.any() else 0


def iss_numbers_for_field(field, *, k_psi: float, eps_max: float,
                          n_agents: int | None = None) -> ISSNumbers:
    """`iss_numbers` with ω_min, ‖ρ̂‖∞, domain and β taken from a WorkloadField."""
    return iss_numbers(field.geometry.domain, n_agents=n_agents or field.n_agents,
                       beta=field.beta, k_psi=k_psi, omega_min=field.omega_min,
                       rho_inf=field.density_max, eps_max=eps_max)


def check_n_max(n_agents: int, domain: CircleDomain, *, beta: float, k_psi: float,
                omega_min: float, rho_inf: float, eps_max: float) -> ISSNumbers:
    """The ISS numbers if N ≤ N_max (eq. Nlimit); otherwise raise NMaxExceededError saying
    which term binds and what to change."""
    nums = iss_numbers(domain, n_agents=n_agents, beta=beta, k_psi=k_psi, omega_min=omega_min,
                       rho_inf=rho_inf, eps_max=eps_max)
    if nums.admits:
        return nums
    if nums.binding == "geometric":
        why = (f"the geometric term 0.5·d̂_min/(r̂_max β) = 0.5·{nums.d_min:.4g}/({nums.r_max:.4g}·{beta:g}) "
               f"= {nums.n_max_geometric:.4g} binds: it keeps the buffer rings r̂_k(1 + Nβ) from "
               "overlapping each other or the outer circle "
               f"(the ISS term γ ε_max/(C_δ β) is {nums.n_max_iss:.4g})")
    else:
        why = (f"the ISS term γ ε_max/(C_δ β) = {nums.gamma:.4g}·{eps_max:g}/({nums.c_delta:.4g}·{beta:g}) "
               f"= {nums.n_max_iss:.4g} binds: the ultimate workload error C_δ β/γ = "
               f"{nums.ultimate_bound:.4g} would exceed ε_max = {eps_max:g} "
               f"(the geometric term is {nums.n_max_geometric:.4g})")
    fix = (f"Use fewer agents (at most {nums.n_max_capacity}) or a smaller β "
           f"(β ≤ {nums.beta_max:.4g} admits {nums.n_agents} agents)")
    if nums.binding == "iss":
        fix += ", or allow a larger ε_max"
    raise NMaxExceededError(
        f"N = {nums.n_agents} agents exceeds N_max = {nums.n_max:.4g} (eq. Nlimit): {why}. {fix}.",
        n_agents=nums.n_agents, n_max=nums.n_max, binding=nums.binding)
