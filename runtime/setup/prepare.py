"""From a scenario to what the swarm needs: the surface mesh, τ, and the World (poricov.agent.world).

Shared by `poricov simulate` and `poricov run` so both start from identical inputs.

Two map sources (`--map-source`):
  patches   (the default of `poricov run` and `poricov agent`): the agents compute τ between
            them by the patch pipeline (poricov.agent.patch_map_phase); `poricov run` prepares nothing.
            Each agent then needs the World of the agreed τ: world_cache builds it ONCE per
            swarm — content-addressed by the hash of τ and of what the World depends on
            (map_digest), the first agent that needs it takes a lock file and builds it, the
            others wait and memory-map the same table (a builder that dies is taken over). In
            one process (`poricov simulate --map-source patches`) the same τ comes from the
            agents' script played alone (poricov.mapper.patches.roles.patch_map, = run_pipeline's).
  reference `poricov run` prepares ONCE, in the launching process, into the run directory
            (prepare_run: map.npz via poricov.mapper.reference.save_map, world.npz + world.table.npy);
            every agent loads it (load_prepared) instead of mapping and building the distance
            table itself. An agent started by hand without those files builds them itself
            (prepare).
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from poricov.agent.cost import CostModel
from poricov.agent.geodesic import (LAYER_STENCIL_RADIUS_DEFAULT, LINK_RADIUS_DEFAULT, REFINE_LEVELS_DEFAULT,
                                   STENCIL_RADIUS_DEFAULT, DistanceTable, GeodesicGrid)
from poricov.agent.iss import NMaxExceededError, iss_numbers
from poricov.agent.scenario import Scenario
from poricov.agent.world import COARSE, Resolution, World, build_world, world_parts
from poricov.mapper.mesh import SurfaceMesh
from poricov.mapper.reference import ConformalMap, load_map, reference_map, save_map
from poricov.mapper.surface import generate_surface
from poricov.mapper.validate import load_mesh, validate_mesh
from poricov.runtime.node.procmem import pid_alive
from poricov.runtime.setup.parallel import fork_runner
from poricov.runtime.setup.scenario_file import load_per_vertex_density


def scenario_mesh(scenario: Scenario) -> SurfaceMesh:
    s = scenario.surface
    if s.mesh is not None:
        return load_mesh(s.mesh, outer_loop=s.outer_loop)
    g = s.generator
    V, F = generate_surface(holes=g.holes, vertices=g.vertices, seed=g.seed)
    return validate_mesh(V, F)


def _per_vertex(scenario: Scenario, cmap: ConformalMap):
    if scenario.density.per_vertex is None:
        return None
    # one value per vertex of the user's mesh; vertices validation inserted get interpolated ones
    mesh = cmap.mesh
    return mesh.extend_vertex_values(load_per_vertex_density(scenario.density.per_vertex, mesh.n_input_vertices))


MAP_SOURCES = ("patches", "reference")


def scenario_map(scenario: Scenario, map_source: str = "reference", progress=None) -> ConformalMap:
    """τ of the scenario's surface: the reference map, or the patch pipeline's — the agents'
    own script (poricov.mapper.patches.roles) played by this one process for the scenario's N agents, so
    it is the τ a swarm computes between them to the last bit (and run_pipeline's)."""
    mesh = scenario_mesh(scenario)
    if map_source == "reference":
        return reference_map(mesh, progress=progress)
    if map_source == "patches":
        from poricov.mapper.patches.algorithm3 import patch_map

        return patch_map(mesh, n_agents=scenario.agents)[0]
    raise ValueError(f"map source {map_source!r}: use one of {', '.join(MAP_SOURCES)}.")


def prepare(scenario: Scenario, progress=None, resolution: Resolution = Resolution(),
            workers: int = 1, map_source: str = "reference", lazy: bool = False) -> tuple[ConformalMap, World]:
    """Map the scenario's surface (map_source: "reference" | "patches"), check N_max (eq.
    Nlimit), build the World.

    workers > 1 spreads the geodesic grid's edges and the distance table's Dijkstras over that many
    processes (poricov.runtime.setup.parallel; the World is bit-identical to workers=1, i.e. to
    poricov.agent.world.build_world); call it only before this process opens a Zenoh session.
    lazy: the distance table computes its rows as reads need them (poricov.agent.world.build_world).
    """
    cmap = scenario_map(scenario, map_source, progress)
    per_vertex = _per_vertex(scenario, cmap)
    check = lambda domain, workload, rho_hat: check_n_max_bound(scenario, domain, workload, rho_hat)  # noqa: E731
    world = build_world(scenario, cmap, per_vertex, progress=progress, check=check, resolution=resolution,
                        runner=fork_runner(workers), lazy=lazy)
    return cmap, world


def check_n_max_bound(scenario: Scenario, domain, workload, rho_hat):
    """Refuse a scenario whose N breaks the geometric term of eq. Nlimit (buffer rings overlap).

    The ISS term is reported, not enforced: as the paper states it, it bounds a disturbance rate
    by a mass (units off by a time) and refuses every N on ordinary surfaces (agent/iss.py).
    """
    eps_max = (scenario.convergence.imbalance - 1) * workload.total_mass / scenario.agents
    rho_inf = float(np.max(rho_hat(np.column_stack([np.linspace(-1, 1, 201)[:, None].repeat(201, 1).ravel(),
                                                    np.linspace(-1, 1, 201)[None, :].repeat(201, 0).ravel()]))))
    nums = iss_numbers(
        domain, n_agents=scenario.agents, beta=scenario.gains.beta, k_psi=scenario.gains.k_psi,
        omega_min=workload.omega_min, rho_inf=max(rho_inf, 1e-12), eps_max=eps_max,
    )
    if scenario.agents > nums.n_max_geometric:
        raise NMaxExceededError(
            f"N = {scenario.agents} agents exceeds N_max = {nums.n_max_geometric:.4g} (eq. Nlimit, geometric term "
            f"0.5·d̂_min/(r̂_max β) = 0.5·{nums.d_min:.4g}/({nums.r_max:.4g}·{scenario.gains.beta:g})): the buffer rings "
            f"r̂_k(1 + Nβ) would overlap each other or the outer circle. Use at most {int(nums.n_max_geometric)} agents "
            f"or a smaller gains.beta (β ≤ {0.5 * nums.d_min / (nums.r_max * scenario.agents):.4g} admits {scenario.agents}).",
            n_agents=scenario.agents, n_max=nums.n_max_geometric, binding="geometric",
        )
    return nums


# -- prepared once, loaded by every agent (`poricov run`) -------------------------------------
#
# A World holds callables (ρ̂, the metric), so it is not pickled: world.npz holds the arrays
# (quadrature points and weights, the distance table's layout) and <world>.table.npy the float32
# table itself, saved raw so that agents np.load it with mmap_mode="r": one copy in the page
# cache shared by every agent process instead of ~70 MB each. The rest (ρ̂, the workload field,
# the metric) is rebuilt from the map and the scenario: the same code on the same inputs, so the
# loaded World computes bit for bit what the built one does (tests/runtime/test_prepared.py).

RESOLUTIONS = {"default": Resolution(), "coarse": COARSE}
"""Named resolutions (agent option resolution=NAME; "quad_step,grid_step,lattice_step" works too)."""

WORLD_FORMAT = 1
MAP_FILE, WORLD_FILE = "map.npz", "world.npz"


def resolution_from_option(value: str | Resolution | None) -> Resolution:
    """"default" | "coarse" | "quad_step,grid_step,lattice_step" (or a Resolution) → Resolution."""
    if value is None:
        return Resolution()
    if isinstance(value, Resolution):
        return value
    v = str(value).strip().lower()
    if v in RESOLUTIONS:
        return RESOLUTIONS[v]
    try:
        q, g, l = (float(x) for x in v.split(","))
    except ValueError:
        raise ValueError(f"resolution {value!r}: use one of {sorted(RESOLUTIONS)} or "
                         "'quad_step,grid_step,lattice_step'.") from None
    return Resolution(q, g, l)


def resolution_name(resolution: Resolution) -> str:
    for name, r in RESOLUTIONS.items():
        if r == resolution:
            return name
    return f"{resolution.quad_step},{resolution.grid_step},{resolution.lattice_step}"


def world_key(scenario: Scenario, resolution: Resolution) -> str:
    """What a World depends on — surface, density, N, β, metric, resolution and the geodesic grid's
    fixed parameters (poricov.agent.geodesic) — as canonical JSON. A world file is refused for a
    scenario whose key differs."""
    d = scenario.to_dict()
    grid = [STENCIL_RADIUS_DEFAULT, LAYER_STENCIL_RADIUS_DEFAULT or STENCIL_RADIUS_DEFAULT, REFINE_LEVELS_DEFAULT,
            LINK_RADIUS_DEFAULT]
    return json.dumps(dict(format=WORLD_FORMAT, surface=d["surface"], density=d["density"], agents=d["agents"],
                           beta=d["gains"]["beta"], metric=d["metric"],
                           resolution=[resolution.quad_step, resolution.grid_step, resolution.lattice_step], grid=grid),
                      sort_keys=True)


def save_world(path: str | Path, scenario: Scenario, world: World, resolution: Resolution) -> Path:
    """world.npz (key, quadrature, table layout) + <stem>.table.npy (the raw float32 table)."""
    path = Path(path)
    t = world.cost.table
    table_name = path.with_suffix("").name + ".table.npy"
    np.save(path.parent / table_name, np.ascontiguousarray(t.table))
    np.savez(path, key=np.array(world_key(scenario, resolution)), table_file=np.array(table_name),
             quad_points=world.quad_points, quad_weights=world.cost.weights, lattice_step=np.array(t.lattice_step),
             half=np.array(t._half), node_row=t._node_row, valid_rows=t.valid_rows, grid_step=np.array(t.grid_step),
             stencil_radius=np.array(t.stencil_radius), total_mass=np.array(world.total_mass),
             **{WORKLOAD_PREFIX + k: v for k, v in world.workload.state().items()})
    return path


WORKLOAD_PREFIX = "workload__"
"""world.npz entries holding WorkloadField.state(): a loader restores the field instead of
integrating ρ̂ again (~2 s of CPU per agent process)."""


def load_world(path: str | Path, scenario: Scenario, cmap: ConformalMap, mmap: bool = True) -> World:
    """The World of save_world, rebuilt for `scenario` on `cmap`; refuses a file built for
    another scenario or resolution (world_key), or whose quadrature or mass no longer match."""
    path = Path(path)
    with np.load(path, allow_pickle=False) as d:
        a = {k: d[k] for k in d.files}
    key = json.loads(str(a["key"]))
    resolution = Resolution(*key["resolution"])
    if str(a["key"]) != world_key(scenario, resolution):
        raise ValueError(f"world file {str(path)!r} was built for another scenario or resolution "
                         f"({str(a['key'])}); rebuild it (poricov run does) or drop the world option.")
    state = {k[len(WORKLOAD_PREFIX):]: v for k, v in a.items() if k.startswith(WORKLOAD_PREFIX)}
    domain, workload, metric, quad, weights, rho_hat = world_parts(
        scenario, cmap, _per_vertex(scenario, cmap), lambda d, w, r: check_n_max_bound(scenario, d, w, r),
        resolution, workload_state=state or None)  # a file from before the workload was saved: integrated again
    if not (np.array_equal(quad, a["quad_points"]) and np.array_equal(weights, a["quad_weights"])
            and float(workload.total_mass) == float(a["total_mass"])):
        raise ValueError(f"world file {str(path)!r} does not match the map it is loaded with "
                         "(quadrature or total mass differ): rebuild it with the same map.")
    return World(domain, workload, metric, CostModel(_saved_table(path, a, metric, quad, mmap), weights), quad, rho_hat)


def _saved_table(path: Path, a: dict, metric, quad, mmap: bool) -> DistanceTable:
    table = np.load(path.parent / str(a["table_file"]), mmap_mode="r" if mmap else None, allow_pickle=False)
    # a plain ndarray view of the mapping (still mapped, shared page cache): an np.memmap makes
    # every slice and gather of a round go through memmap.__array_finalize__ (~100–200 µs CPU a round)
    table = np.asarray(table)
    return DistanceTable(metric, quad, float(a["lattice_step"]), int(a["half"]), a["node_row"], table,
                         a["valid_rows"], float(a["grid_step"]), int(a["stencil_radius"]))


def _with_saved_table(world: World, path: Path, scenario: Scenario, resolution: Resolution) -> World:
    """`world` (built here, the same bits as the saved one) with its table swapped for the saved,
    memory-mapped one: load_world without recomputing the World's other parts."""
    with np.load(path, allow_pickle=False) as d:
        a = {k: d[k] for k in d.files}
    if str(a["key"]) != world_key(scenario, resolution) or not np.array_equal(a["quad_points"], world.quad_points):
        raise ValueError(f"world file {str(path)!r} does not match the World built here.")
    t = _saved_table(path, a, world.metric, world.quad_points, mmap=True)
    if not np.array_equal(np.asarray(t.table), world.cost.table.table):
        raise ValueError(f"world file {str(path)!r}: its distance table differs from the one built here.")
    return World(world.domain, world.workload, world.metric, CostModel(t, world.cost.weights), world.quad_points,
                 world.rho_hat)


def load_prepared(scenario: Scenario, map_path: str | Path, world_path: str | Path | None = None,
                  resolution: Resolution = Resolution(), mmap: bool = True) -> tuple[ConformalMap, World]:
    """(map, World) from the files prepare_run wrote; without world_path the World is built
    here from the loaded map (at `resolution`)."""
    cmap = load_map(map_path)
    if world_path is None:
        world = build_world(scenario, cmap, _per_vertex(scenario, cmap),
                            check=lambda d, w, r: check_n_max_bound(scenario, d, w, r), resolution=resolution)
        return cmap, world
    return cmap, load_world(world_path, scenario, cmap, mmap=mmap)


def prepare_run(scenario: Scenario, out: str | Path, resolution: Resolution = Resolution(),
                workers: int | None = None, progress=None) -> tuple[ConformalMap, World, dict[str, str]]:
    """Prepare once for a whole swarm: map + World into <out>/map.npz, <out>/world.npz (+ table).

    Returns (map, World, agent options {"map", "world", "resolution"} for run_swarm). workers:
    processes for the distance table (default: the CPU count). Call before any Zenoh session is
    open in this process (the table build forks).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    cmap, world = prepare(scenario, progress=progress, resolution=resolution,
                          workers=workers if workers is not None else (os.cpu_count() or 1))
    t1 = time.perf_counter()
    map_path = save_map(out / MAP_FILE, cmap)
    world_path = save_world(out / WORLD_FILE, scenario, world, resolution)
    t2 = time.perf_counter()
    (out / "prepare.json").write_text(json.dumps(dict(prepare_s=t1 - t0, save_s=t2 - t1, resolution=resolution_name(resolution),
                                                      table_bytes=world.cost.table.nbytes, holes=cmap.domain.n_holes),
                                                 indent=2))
    return cmap, world, {"map": str(map_path), "world": str(world_path), "resolution": resolution_name(resolution)}


# -- the World of an agreed τ, built once per swarm (map source "patches") --------------------
def map_digest(scenario: Scenario, cmap: ConformalMap, resolution: Resolution) -> str:
    """sha256 of τ (mesh, W, circle domain, normalisation) and of world_key: equal digests,
    equal Worlds."""
    import hashlib

    h = hashlib.sha256()
    m = cmap.mesh
    for a in (m.vertices, m.faces, cmap.W, cmap.domain.centers, cmap.domain.radii):
        a = np.ascontiguousarray(a)
        h.update(str(a.dtype).encode() + str(a.shape).encode() + a.tobytes())
    h.update(repr((complex(cmap.normalisation.varsigma), float(cmap.normalisation.phi))).encode())
    h.update(world_key(scenario, resolution).encode())
    return h.hexdigest()[:32]


def _claim(path: Path) -> bool:
    """Create `path` exclusively (O_EXCL) holding our pid: True if it was ours to take."""
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return False
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    return True


def _holder(path: Path) -> int:
    """The pid a claim file holds (0 if unreadable or still empty)."""
    try:
        return int(path.read_text() or "0")
    except (OSError, ValueError):
        return 0


def _free_if_dead(path: Path, done: Path) -> bool:
    """Remove the claim `path` if its holder died before `done` appeared: True if freed."""
    holder = _holder(path)
    if not holder or pid_alive(holder) or done.exists():
        return False
    try:
        path.unlink()
    except FileNotFoundError:
        pass
    return True


class _SharedRowsGrid:
    """A GeodesicGrid whose distances() is shared by the agents of a swarm through files: the
    source rows are cut into chunks, each agent claims chunks (O_EXCL <parts>/c<call>-<j>.claim
    holding its pid; its own first, then any still unclaimed), computes them into
    c<call>-<j>.npy and reads the others' files — so the table's Dijkstras are divided between
    the agents instead of repeated by each. A chunk whose claimant died is taken over. A row
    depends on its own source alone (GeodesicGrid.distances), so the table is bit-identical to
    the sequential build for any number of agents and chunks."""

    def __init__(self, grid: GeodesicGrid, parts: Path, index: int, workers: int, poll: float = 0.02):
        self._grid, self._parts, self._index = grid, Path(parts), int(index)
        self._chunks = max(1, 3 * int(workers))
        self._poll = poll
        self._calls = 0
        self.computed = 0
        self._parts.mkdir(parents=True, exist_ok=True)

    def __getattr__(self, name):
        return getattr(self._grid, name)

    def _claim(self, call: int, j: int) -> bool:
        return _claim(self._parts / f"c{call}-{j}.claim")

    def _compute(self, call, j, src, targets, lo, hi, out):
        self._grid.distances(src[lo:hi], targets, out=out[lo:hi])
        tmp = self._parts / f"c{call}-{j}.{os.getpid()}.tmp.npy"
        np.save(tmp, out[lo:hi])
        os.rename(tmp, self._parts / f"c{call}-{j}.npy")
        self.computed += hi - lo

    def distances(self, sources, targets, out=None):
        self._calls += 1
        call = self._calls
        src = np.asarray(sources, dtype=float).reshape(-1, 2)
        m, n = src.shape[0], np.asarray(targets).reshape(-1, 2).shape[0]
        if out is None:
            out = np.empty((m, n))
        per = -(-m // self._chunks)
        bounds = [(lo, min(m, lo + per)) for lo in range(0, m, max(per, 1))]
        k = len(bounds)
        pending = []
        for j in [(self._index * 3 + i) % k for i in range(k)]:
            if self._claim(call, j):
                self._compute(call, j, src, targets, *bounds[j], out)
            else:
                pending.append(j)
        while pending:
            for j in list(pending):
                lo, hi = bounds[j]
                done = self._parts / f"c{call}-{j}.npy"
                if done.exists():
                    out[lo:hi] = np.load(done)
                    pending.remove(j)
                    continue
                if _free_if_dead(self._parts / f"c{call}-{j}.claim", done):  # its claimant died: take it over
                    if self._claim(call, j):
                        self._compute(call, j, src, targets, lo, hi, out)
                        pending.remove(j)
            if pending:
                time.sleep(self._poll)
        return out


def world_cache(scenario: Scenario, cmap: ConformalMap, cache: str | Path, resolution: Resolution = Resolution(),
                poll: float = 0.05, wait_timeout: float = 900.0, share: tuple[int, int] | None = None,
                builders: int | None = None) -> tuple[World, dict]:
    """The World of `cmap` from <cache>/world-<digest>/ (world.npz + table, map.npz), built
    if no one has. share=(index, workers): the first `builders` callers (default: as many as
    the host has cores — more only repeat the World's per-process parts and fight for the same
    cores) claim a builder slot (<cache>/parts-<digest>/builder-<j>, O_EXCL, holding the pid)
    and build it together (_SharedRowsGrid divides the distance table's rows between them); the
    other callers wait for it, taking a slot over if every slot holder has died. The first to
    take <cache>/world-<digest>.lock saves it, every caller then memory-maps the saved table.
    Without share: the first caller takes the lock (O_EXCL, holding its pid) and builds alone,
    the others wait. A lock whose pid is gone is broken and taken over. Returns (World, info:
    digest, how = "built" | "shared" | "shared+saved" | "loaded", path, seconds, rows computed here)."""
    cache = Path(cache)
    cache.mkdir(parents=True, exist_ok=True)
    digest = map_digest(scenario, cmap, resolution)
    final = cache / f"world-{digest}"
    lock = cache / f"world-{digest}.lock"
    t0 = time.monotonic()
    how = "loaded"
    rows = 0
    built = None
    slot = None
    if share is not None and not (final / WORLD_FILE).exists():
        n_slots = max(1, min(int(share[1]), builders if builders is not None else (os.cpu_count() or 1)))
        parts = cache / f"parts-{digest}"
        slot = _builder_slot(parts, n_slots, final / WORLD_FILE, poll, t0 + wait_timeout)
    if slot is not None:
        grids = []

        def factory(metric):
            grids.append(_SharedRowsGrid(GeodesicGrid(metric, step=resolution.grid_step), parts, slot, n_slots))
            return grids[-1]

        built = build_world(scenario, cmap, _per_vertex(scenario, cmap),
                            check=lambda d, w, r: check_n_max_bound(scenario, d, w, r), resolution=resolution,
                            grid_factory=factory)
        rows = sum(g.computed for g in grids)
        how = "shared"
    while not (final / WORLD_FILE).exists():
        if not _claim(lock):
            if _free_if_dead(lock, final / WORLD_FILE):
                continue  # its builder died: take over
            if time.monotonic() - t0 > wait_timeout:
                raise TimeoutError(f"waited {wait_timeout:.0f} s for the World {final} built by pid {_holder(lock)}.")
            time.sleep(poll)
            continue
        try:
            if (final / WORLD_FILE).exists():
                break
            world = built if built is not None else build_world(
                scenario, cmap, _per_vertex(scenario, cmap),
                check=lambda d, w, r: check_n_max_bound(scenario, d, w, r), resolution=resolution)
            tmp = cache / f"tmp-{digest}-{os.getpid()}"
            tmp.mkdir(exist_ok=True)
            save_map(tmp / MAP_FILE, cmap)
            save_world(tmp / WORLD_FILE, scenario, world, resolution)
            how = "built" if built is None else "shared+saved"
            if not _publish_dir(tmp, final):
                how = "loaded" if built is None else "shared"  # another holder published it first
        finally:
            try:
                lock.unlink()
            except FileNotFoundError:
                pass
    if built is not None:
        world = _with_saved_table(built, final / WORLD_FILE, scenario, resolution)
        del built
    else:
        world = load_world(final / WORLD_FILE, scenario, cmap, mmap=True)
    return world, dict(digest=digest, how=how, path=str(final), seconds=time.monotonic() - t0, rows=rows)


def _publish_dir(tmp: Path, final: Path) -> bool:
    """Rename the complete directory `tmp` to `final` (atomic: a reader sees all of it or none).
    Two holders can both build — a lock freed as its dead holder's can be a live successor's
    by the time it is unlinked — and the World is bit-identical whoever builds it, so when
    `final` is already there ours is dropped: False. Raises only if `final` is there and
    incomplete."""
    import shutil

    try:
        os.rename(tmp, final)
        return True
    except OSError:
        if not (final / WORLD_FILE).exists() or not (final / MAP_FILE).exists():
            raise
        shutil.rmtree(tmp, ignore_errors=True)
        return False


def _builder_slot(parts: Path, n_slots: int, done: Path, poll: float, deadline: float) -> int | None:
    """A builder slot j < n_slots claimed for this process (parts/builder-<j> holding its pid),
    or None once `done` exists. Waits while every slot is held by a live process; a slot whose
    holder died is freed and claimed."""
    parts.mkdir(parents=True, exist_ok=True)
    while not done.exists():
        for j in range(n_slots):
            if _claim(parts / f"builder-{j}"):
                return j
            _free_if_dead(parts / f"builder-{j}", done)  # its builder died: claimed on the next pass
        if time.monotonic() > deadline:
            raise TimeoutError(f"waited for the World {done.parent} built by the holders of {parts}/builder-*.")
        time.sleep(poll)
    return None
