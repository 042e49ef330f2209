"""Scenario schema: defaults, validation messages, overrides, and the TOML file loader."""
from __future__ import annotations

import re

import numpy as np
import pytest

from poricov.agent.density import PAPER_DENSITY
from poricov.agent.scenario import (
    _KEYS,
    DEFAULT_SCENARIO,
    Fault,
    Scenario,
    ScenarioError,
    apply_overrides,
    default_scenario,
    scenario_from_dict,
)
from poricov.runtime.setup.scenario_file import DEFAULT_SCENARIO_PATH, load_per_vertex_density, load_scenario, read_scenario_dict
from tests.paths import REPO


def test_defaults_are_the_papers():
    s = default_scenario()
    assert s is DEFAULT_SCENARIO and s == Scenario()
    assert s.agents == 6 and s.iterations == 400 and s.dt == 1.0 and s.seed == 0
    assert (s.gains.k_psi, s.gains.k_p, s.gains.beta, s.gains.K_star, s.gains.T_eps) == (0.2, 0.12, 0.005, 30, 40.0)
    assert (s.convergence.imbalance, s.convergence.u) == (1.005, 1e-3)
    assert s.faults == (Fault(at_iteration=200, kind="kill", agents=(4, 5, 6)),)
    assert s.density.on == "xi" and s.density.expr == PAPER_DENSITY == "exp(sin(theta)**2 + cos(theta)) + 0.01*r"
    assert s.surface.mesh is None and s.surface.generator is not None
    assert (s.surface.generator.holes, s.surface.generator.vertices, s.surface.generator.seed) == (4, 1850, 0)
    assert s.initial.rule == "seeded" and s.metric.outer_term is True


def test_to_dict_round_trips():
    d = {
        "agents": 4, "seed": 7, "surface": {"mesh": "/m.ply", "outer_loop": 2},
        "density": {"on": "s", "per_vertex": "/d.npy"},
        "initial": {"rule": "explicit", "points": [[0.1, 0.2], [0, 0], [-0.5, 0.5], [0.0, -1.0]]},
        "faults": [{"at_iteration": 30, "agents": [2]}, {"at_iteration": 10, "kind": "kill", "agents": [1, 3]}],
    }
    s = scenario_from_dict(d)
    assert scenario_from_dict(s.to_dict()) == s
    assert scenario_from_dict(DEFAULT_SCENARIO.to_dict()) == DEFAULT_SCENARIO
    assert [f.at_iteration for f in s.faults] == [10, 30]  # sorted by time
    assert s.initial.seed == 7  # inherits the top-level seed
    assert s.alive_after(9) == (1, 2, 3, 4) and s.alive_after(10) == (2, 4) and s.alive_after(30) == (4,)


def test_frozen():
    with pytest.raises(AttributeError):
        DEFAULT_SCENARIO.agents = 3  # type: ignore[misc]


@pytest.mark.parametrize(
    "d, key, value, allowed",
    [
        ({"gains": {"k_psi": -1}}, "gains.k_psi", "-1", "must be > 0"),
        ({"gains": {"k_p": 0}}, "gains.k_p", "0", "must be > 0"),
        ({"gains": {"beta": 1.5}}, "gains.beta", "1.5", "< 1"),
        ({"gains": {"K_star": 0}}, "gains.K_star", "0", ">= 1"),
        ({"gains": {"K_star": 2.5}}, "gains.K_star", "2.5", "integer"),
        ({"gains": {"T_eps": "40"}}, "gains.T_eps", '"40"', "number"),
        ({"gains": {"k_p": float("inf")}}, "gains.k_p", "inf", "finite"),
        ({"gains": {"k_p": float("nan")}}, "gains.k_p", "nan", "finite"),
        ({"agents": 0}, "agents", "0", ">= 1"),
        ({"agents": True}, "agents", "true", "integer"),
        ({"agents": 6.0}, "agents", "6.0", "integer"),
        ({"iterations": 0}, "iterations", "0", ">= 1"),
        ({"dt": -0.5}, "dt", "-0.5", "> 0"),
        ({"seed": -1}, "seed", "-1", ">= 0"),
        ({"name": ""}, "name", '""', "non-empty"),
        ({"metric": {"mu": 0}}, "metric.mu", "0", "> 0"),
        ({"metric": {"r_a": 0.5}}, "metric.r_a", "0.5", ">= 0 and < 0.5"),
        ({"metric": {"outer_term": 1}}, "metric.outer_term", "1", "true or false"),
        ({"convergence": {"imbalance": 0.9}}, "convergence.imbalance", "0.9", ">= 1"),
        ({"convergence": {"u": 0}}, "convergence.u", "0", "> 0"),
        ({"surface": {"generator": {"holes": 0}}}, "surface.generator.holes", "0", ">= 1"),
        ({"surface": {"generator": {"vertices": 10}}}, "surface.generator.vertices", "10", ">= 100"),
        ({"surface": {"generator": {"seed": "a"}}}, "surface.generator.seed", '"a"', "integer"),
        ({"surface": {"mesh": 3}}, "surface.mesh", "3", "string"),
        ({"surface": {"mesh": "a.ply", "outer_loop": -1}}, "surface.outer_loop", "-1", ">= 0"),
        ({"surface": {"outer_loop": 0}}, "surface.outer_loop", "0", "only allowed with surface.mesh"),
        ({"surface": {"mesh": "a.ply", "generator": {}}}, "surface.mesh", '"a.ply"', "exactly one"),
        ({"surface": 3}, "surface", "3", "table"),
        ({"density": {"on": "S"}}, "density.on", '"S"', '"xi", "s"'),
        ({"density": {"expr": "exp(x)"}}, "density.expr", '"exp(x)"', "unknown name 'x'"),
        ({"density": {"on": "s", "expr": PAPER_DENSITY}}, "density.expr", "theta", "unknown name"),
        ({"density": {"expr": "__import__('os')"}}, "density.expr", "__import__", "not allowed"),
        ({"density": {"on": "s"}}, "density.expr", '"s"', "density.per_vertex"),
        ({"density": {"per_vertex": "a.npy"}}, "density.per_vertex", '"a.npy"', 'density.on = "s"'),
        ({"density": {"on": "s", "per_vertex": "a.npy", "expr": "x"}}, "density.expr", '"a.npy"', "exactly one"),
        ({"initial": {"rule": "random"}}, "initial.rule", '"random"', '"seeded", "explicit"'),
        ({"initial": {"rule": "explicit"}}, "initial.points", "explicit", "6 [x, y]"),
        ({"initial": {"points": [[0, 0]] * 6}}, "initial.points", "[[0, 0]", 'rule = "explicit"'),
        ({"initial": {"rule": "explicit", "points": [[0, 0]] * 5}}, "initial.points", "[[0, 0]", "agents = 6"),
        ({"initial": {"rule": "explicit", "points": [[0, 0]] * 5 + [[0.9, 0.9]]}}, "initial.points[5]", "[0.9, 0.9]",
         "unit disk"),
        ({"initial": {"rule": "explicit", "points": [[0, 0]] * 5 + [[0, "a"]]}}, "initial.points[5]", '[0, "a"]',
         "two finite numbers"),
        ({"initial": {"seed": -3}}, "initial.seed", "-3", ">= 0"),
        ({"faults": {"at_iteration": 1}}, "faults", "at_iteration = 1", "list of tables"),
        ({"faults": [{"at_iteration": 1, "agents": [7]}]}, "faults[0].agents", "[7]", "1..6"),
        ({"faults": [{"at_iteration": 1, "agents": [0]}]}, "faults[0].agents", "[0]", "1..6"),
        ({"agents": 3}, "faults[0].agents", "[4, 5, 6]", "faults = []"),
        ({"faults": [{"at_iteration": 1, "agents": []}]}, "faults[0].agents", "[]", "non-empty"),
        ({"faults": [{"at_iteration": 1, "agents": [1.0]}]}, "faults[0].agents", "[1.0]", "integers"),
        ({"faults": [{"at_iteration": 1, "agents": [1, 1]}]}, "faults[0].agents", "[1, 1]", "twice"),
        ({"faults": [{"at_iteration": 1, "agents": [1]}, {"at_iteration": 2, "agents": [2, 1]}]}, "faults[1].agents",
         "[2, 1]", "already killed by faults[0]"),
        ({"faults": [{"at_iteration": 1, "agents": [1, 2, 3]}, {"at_iteration": 2, "agents": [4, 5, 6]}]}, "faults",
         "agents = [4, 5, 6]", "at least one must survive"),
        ({"faults": [{"at_iteration": 400, "agents": [1]}]}, "faults[0].at_iteration", "400", "< iterations = 400"),
        ({"faults": [{"at_iteration": -1, "agents": [1]}]}, "faults[0].at_iteration", "-1", ">= 0"),
        ({"faults": [{"agents": [1]}]}, "faults[0].at_iteration", "missing", "at_iteration and agents"),
        ({"faults": [{"at_iteration": 3, "agents": [1], "kind": "pause"}]}, "faults[0].kind", '"pause"', '"kill"'),
        ({"faults": ["x"]}, "faults[0]", '"x"', "table"),
    ],
)
def test_every_error_names_key_value_and_allowed(d, key, value, allowed):
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(d)
    msg = str(err.value)
    assert re.search(rf"(^|[\s'(]){re.escape(key)}($|[\s=':.,])", msg), msg
    assert value in msg, msg
    assert allowed in msg, msg
    assert isinstance(err.value, ValueError)


@pytest.mark.parametrize("section", [s for s in _KEYS if s and not s.endswith("[]")])
def test_unknown_keys_at_every_level_name_the_dotted_key_and_the_allowed_ones(section):
    d: dict = {}
    node = d
    for part in section.split("."):
        node = node.setdefault(part, {})
    node["bogus"] = 1
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(d)
    msg = str(err.value)
    assert f"'{section}.bogus'" in msg
    assert all(k in msg for k in _KEYS[section])


def test_unknown_top_level_and_fault_keys():
    with pytest.raises(ScenarioError, match=r"unknown key 'agent'.*agents"):
        scenario_from_dict({"agent": 3})
    with pytest.raises(ScenarioError, match=r"unknown key 'faults\[0\]\.when'.*at_iteration, kind, agents"):
        scenario_from_dict({"faults": [{"at_iteration": 1, "agents": [1], "when": 2}]})


def test_no_faults_and_small_swarms_are_fine():
    s = scenario_from_dict({"agents": 1, "faults": []})
    assert s.faults == () and s.alive_after(10**6) == (1,)
    s = scenario_from_dict({"agents": 3, "faults": [{"at_iteration": 0, "agents": [3, 1]}]})
    assert s.faults[0].agents == (3, 1) and s.faults[0].kind == "kill"


def test_surface_and_density_alternatives():
    s = scenario_from_dict({"surface": {"mesh": "x.ply"}})
    assert s.surface.mesh == "x.ply" and s.surface.generator is None and s.surface.outer_loop is None
    s = scenario_from_dict({"density": {"on": "s", "expr": "1 + z**2"}})
    assert (s.density.on, s.density.expr, s.density.per_vertex) == ("s", "1 + z**2", None)
    s = scenario_from_dict({"density": {"on": "xi", "expr": "1 + r"}})
    assert s.density.expr == "1 + r"


# --------------------------------------------------------------------------------------------
# Overrides


def test_overrides_parse_toml_literals_else_strings():
    base = {"gains": {"k_psi": 0.3}}
    out = apply_overrides(base, [
        "gains.k_p=0.2", "agents=12", "metric.outer_term=false", "faults=[]", "density.on=s",
        "density.expr=exp(-x**2) + 1", "name=\"run 1\"", "surface.generator.holes = 2",
    ])
    assert base == {"gains": {"k_psi": 0.3}}  # input untouched
    s = scenario_from_dict(out)
    assert s.gains.k_p == 0.2 and s.gains.k_psi == 0.3 and s.agents == 12 and s.metric.outer_term is False
    assert s.faults == () and s.density.on == "s" and s.density.expr == "exp(-x**2) + 1"
    assert s.name == "run 1" and s.surface.generator.holes == 2


def test_override_of_a_list_element_and_of_inline_tables():
    d = DEFAULT_SCENARIO.to_dict()
    s = scenario_from_dict(apply_overrides(d, ["faults.0.at_iteration=150"]))
    assert s.faults[0].at_iteration == 150
    s = scenario_from_dict(apply_overrides(d, ['faults=[{at_iteration = 5, agents = [1]}]']))
    assert s.faults == (Fault(5, "kill", (1,)),)
    s = scenario_from_dict(apply_overrides(d, ["initial.rule=explicit", "agents=2", "faults=[]",
                                               "initial.points=[[0.1, 0.0], [0.0, 0.2]]"]))
    assert s.initial.points == ((0.1, 0.0), (0.0, 0.2))


def test_setting_one_alternative_drops_the_other():
    d = DEFAULT_SCENARIO.to_dict()
    s = scenario_from_dict(apply_overrides(d, ["surface.mesh=a.ply"]))
    assert s.surface.mesh == "a.ply" and s.surface.generator is None
    s = scenario_from_dict(apply_overrides(s.to_dict(), ["surface.generator.holes=3"]))
    assert s.surface.mesh is None and s.surface.generator.holes == 3
    s = scenario_from_dict(apply_overrides(d, ["density.on=s", "density.per_vertex=rho.npy"]))
    assert s.density.expr is None and s.density.per_vertex == "rho.npy"


@pytest.mark.parametrize(
    "override, needle",
    [
        ("gains.k_p=-2", "gains.k_p = -2 is out of range: must be > 0"),
        ("gains.kp=0.2", "unknown key 'gains.kp'"),
        ("gains.k_p=fast", 'gains.k_p = "fast" has the wrong type'),
        ("agents=3", "faults[0].agents = [4, 5, 6]"),
        ("agents.x=1", "agents = 6 is not a table"),
        ("faults.3.agents=[1]", "faults.3 is out of range"),
        ("faults.x.agents=[1]", "indexes a list"),
        ("agents", "malformed"),
        ("=3", "malformed"),
        ("gains..k_p=3", "malformed"),
        ("density.expr=open('x')", "function 'open' is not allowed"),
    ],
)
def test_override_errors_name_the_key(override, needle):
    with pytest.raises(ScenarioError) as err:
        apply_overrides(DEFAULT_SCENARIO.to_dict(), [override])
    assert needle in str(err.value), str(err.value)


# --------------------------------------------------------------------------------------------
# Files


def test_shipped_default_toml_is_the_default_scenario():
    assert DEFAULT_SCENARIO_PATH == REPO / "deploy" / "scenarios" / "default.toml"
    assert load_scenario(DEFAULT_SCENARIO_PATH) == DEFAULT_SCENARIO
    assert load_scenario(None) == DEFAULT_SCENARIO
    # written out in full: every key the default has is in the file
    raw = read_scenario_dict(DEFAULT_SCENARIO_PATH)
    assert _flatten(raw) == _flatten(DEFAULT_SCENARIO.to_dict())


def test_readme_documents_every_key():
    text = (REPO / "deploy" / "scenarios" / "README.md").read_text()
    for section, keys in _KEYS.items():
        for k in keys:
            full = (section[:-2] + "[i]." + k if section.endswith("[]")
                    else (f"{section}.{k}" if section else k))
            if full in _KEYS:  # a table: its keys are listed
                continue
            assert f"`{full}`" in text, full


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def test_load_resolves_relative_paths_against_the_file_and_applies_overrides(tmp_path):
    sub = tmp_path / "scen"
    sub.mkdir()
    f = sub / "s.toml"
    f.write_text('agents = 4\nfaults = []\n[surface]\nmesh = "../meshes/m.ply"\n'
                 '[density]\non = "s"\nper_vertex = "rho.npy"\n')
    s = load_scenario(f, ["gains.k_p=0.5"])
    assert s.surface.mesh == str((tmp_path / "meshes" / "m.ply").resolve())
    assert s.density.per_vertex == str((sub / "rho.npy").resolve())
    assert s.gains.k_p == 0.5 and s.agents == 4
    # an absolute path stays; a path given as an override stays as written
    f.write_text('faults = []\n[surface]\nmesh = "/abs/m.ply"\n')
    assert load_scenario(f).surface.mesh == "/abs/m.ply"
    assert load_scenario(f, ["surface.mesh=rel.ply"]).surface.mesh == "rel.ply"


def test_toml_syntax_error_names_the_line(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text('agents = 6\n[gains]\nk_p = = 0.1\n')
    with pytest.raises(ScenarioError) as err:
        load_scenario(f)
    assert "bad.toml" in str(err.value) and "line 3" in str(err.value)


def test_file_validation_errors_name_file_and_key(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('[gains]\nk_psi = -1\n')
    with pytest.raises(ScenarioError, match=r"s\.toml: gains\.k_psi = -1 is out of range: must be > 0"):
        load_scenario(f)
    # an override may repair a file
    f.write_text("agents = 3\n")
    assert load_scenario(f, ["faults=[]"]).agents == 3
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario(tmp_path / "missing.toml")


def test_per_vertex_loader(tmp_path):
    good = tmp_path / "rho.npy"
    np.save(good, np.arange(5.0))
    np.testing.assert_array_equal(load_per_vertex_density(good, 5), np.arange(5.0))
    np.save(tmp_path / "col.npy", np.ones((5, 1)))
    assert load_per_vertex_density(tmp_path / "col.npy", 5).shape == (5,)
    with pytest.raises(ScenarioError, match=r"one value per vertex \(6,\)"):
        load_per_vertex_density(good, 6)
    np.save(tmp_path / "neg.npy", -np.ones(5))
    with pytest.raises(ScenarioError, match="negative"):
        load_per_vertex_density(tmp_path / "neg.npy", 5)
    np.save(tmp_path / "str.npy", np.array(["a"] * 5))
    with pytest.raises(ScenarioError, match="real numbers"):
        load_per_vertex_density(tmp_path / "str.npy", 5)
    with pytest.raises(ScenarioError, match="does not exist"):
        load_per_vertex_density(tmp_path / "nope.npy", 5)


# --------------------------------------------------------------------------------------------
# Bodies and disturbances


def test_body_defaults_are_the_ideal_body_and_no_disturbances():
    from poricov.agent.scenario import BodySpec

    s = DEFAULT_SCENARIO
    assert s.body == BodySpec() and s.body.model == "ideal" and s.body.noise_sigma == 0.0
    assert s.disturbances == ()
    assert scenario_from_dict({"seed": 9}).body.seed == 9  # the noise seed follows the master seed
    assert scenario_from_dict({"seed": 9, "body": {"seed": 2}}).body.seed == 2


def test_body_and_disturbances_parse_and_round_trip():
    from poricov.agent.scenario import Disturbance

    d = {"body": {"model": "unicycle", "v_max": 0.2, "omega_max": 1.0, "noise_sigma": 0.005},
         "disturbances": [{"at_iteration": 150, "agent": 3, "kind": "block", "duration": 50},
                          {"at_iteration": 100, "agent": 2, "kind": "push", "offset": [0.2, 0]},
                          {"at_iteration": 10, "agent": 1, "kind": "slow", "duration": 5, "factor": 0.5}]}
    s = scenario_from_dict(d)
    assert s.body.model == "unicycle" and s.body.noise_sigma == 0.005
    assert s.disturbances == (Disturbance(10, 1, "slow", duration=5, factor=0.5),
                              Disturbance(100, 2, "push", offset=(0.2, 0.0)),
                              Disturbance(150, 3, "block", duration=50))
    assert [x.end for x in s.disturbances] == [15, 101, 200]
    assert scenario_from_dict(s.to_dict()) == s
    o = apply_overrides(DEFAULT_SCENARIO.to_dict(), ["body.model=unicycle", "body.noise_sigma=0.005"])
    assert scenario_from_dict(o).body.model == "unicycle"


@pytest.mark.parametrize("d, needle", [
    ({"body": {"model": "tank"}}, 'body.model = "tank" is not allowed: must be one of "ideal", "integrator", "unicycle"'),
    ({"body": {"v_max": 0}}, "body.v_max = 0 is out of range: must be > 0"),
    ({"body": {"lag": -1.0}}, "body.lag = -1.0 is out of range: must be >= 0"),
    ({"body": {"noise_sigma": 0.5}}, "body.noise_sigma = 0.5 is out of range"),
    ({"body": {"wheels": 2}}, "unknown key 'body.wheels'"),
    ({"disturbances": {"kind": "push"}}, "disturbances = {kind = \"push\"} has the wrong type: must be a list of tables"),
    ({"disturbances": [{"agent": 1, "kind": "push", "offset": [0.1, 0]}]}, "disturbances[0].at_iteration is missing"),
    ({"disturbances": [{"at_iteration": 1, "agent": 7, "kind": "block", "duration": 3}]},
     "disturbances[0].agent = 7 is out of range: must be in 1..agents = 1..6"),
    ({"disturbances": [{"at_iteration": 400, "agent": 1, "kind": "block", "duration": 3}]},
     "disturbances[0].at_iteration = 400 is out of range: must be < iterations = 400"),
    ({"disturbances": [{"at_iteration": 1, "agent": 1, "kind": "shove"}]}, 'disturbances[0].kind = "shove" is not allowed'),
    ({"disturbances": [{"at_iteration": 1, "agent": 1, "kind": "push"}]},
     'disturbances[0].offset is missing: a "push" disturbance needs offset'),
    ({"disturbances": [{"at_iteration": 1, "agent": 1, "kind": "block", "duration": 3, "factor": 0.5}]},
     'disturbances[0].factor = 0.5 is not allowed with kind = "block"'),
    ({"disturbances": [{"at_iteration": 1, "agent": 1, "kind": "slow", "duration": 3, "factor": 1.5}]},
     "disturbances[0].factor = 1.5 is out of range: must be > 0 and < 1"),
    ({"disturbances": [{"at_iteration": 1, "agent": 1, "kind": "push", "offset": [0.1]}]},
     "disturbances[0].offset = [0.1] has the wrong type: must be [dx, dy]"),
    ({"disturbances": [{"at_iteration": 1, "agent": 1, "kind": "block", "duration": 0}]},
     "disturbances[0].duration = 0 is out of range: must be >= 1"),
    ({"disturbances": [{"at_iteration": 10, "agent": 2, "kind": "block", "duration": 20},
                       {"at_iteration": 25, "agent": 2, "kind": "slow", "duration": 5, "factor": 0.5}]},
     "disturbances[1] is not allowed: it overlaps disturbances[0] on agent 2 (rounds 10..29)"),
])
def test_body_and_disturbance_errors_name_the_key(d, needle):
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(d)
    assert needle in str(err.value), str(err.value)


def test_a_push_may_fall_inside_a_block_of_the_same_agent():
    d = {"disturbances": [{"at_iteration": 10, "agent": 2, "kind": "block", "duration": 20},
                          {"at_iteration": 15, "agent": 2, "kind": "push", "offset": [0.1, 0.1]}]}
    assert len(scenario_from_dict(d).disturbances) == 2
