"""Algorithm 3 (paper §3) as a patch pipeline: every step a function of one patch and the
interface data its neighbours send (poricov.mapper.patches.messages), ready to be shared by agents.

Whose steps are whose:
  paper : 1 decomposition by geodesic Voronoi cells (decomposition), 2 disk and annulus maps
          (local_maps), 3 local partial welding eq. lwe (welding.fit_disk_automorphism,
          compose_ring), 4 global partial welding eq. eg (welding.normal_equations,
          solve_similarities), 5 rectification eqs. tbm, tfm, thm (algorithm3.paper_map).
  ours  : the distributed CG solve of eq. eg, the per-patch Dirichlet solve by the interface
          Schur complement (schur), and 6 the correction (correction): the reference method's
          boundary problem, area balancing, untangling and angle correction run with
          per-patch Schur complements, started from the steps 1–5 boundary data, so the result
          is the reference map (poricov.mapper.reference) without a whole-mesh solve.
The steps are one script, poricov.mapper.patches.algorithm3.map_surface: per-patch work at the patch's owner,
exchanges through an Exchange; run_pipeline plays every patch in one process (LocalExchange),
the agents run it between them over Zenoh (poricov.agent.patch_map_phase).
run_pipeline(mesh, n_patches=None, progress=None) -> (ConformalMap, report dict).
"""
from .pipeline import run_pipeline

__all__ = ["run_pipeline"]
