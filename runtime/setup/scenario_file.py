"""Scenario files: read a TOML scenario, resolve its relative paths, apply `--set` overrides.

The only place that reads a scenario from disk; agent/scenario.py validates the dict it yields.
"""
from __future__ import annotations

import json
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from poricov.deploy import deploy_file

from poricov.agent.scenario import DEFAULT_SCENARIO, Scenario, ScenarioError, apply_overrides, scenario_from_dict

DEFAULT_SCENARIO_PATH = deploy_file("scenarios", "default.toml")
"""The shipped default scenario (the same values as poricov.agent.scenario.DEFAULT_SCENARIO)."""


def read_scenario_dict(path: str | Path) -> dict[str, Any]:
    """The raw dict of a TOML scenario file, with surface.mesh and density.per_vertex made absolute
    (a relative path is relative to the scenario file's folder). Raises ScenarioError."""
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"scenario file {str(p)!r} does not exist.") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ScenarioError(f"scenario file {str(p)!r} cannot be read: {err}.") from None
    if p.suffix == ".json":  # the effective scenario `poricov run` hands to its agents
        try:
            d = json.loads(text)
        except json.JSONDecodeError as err:
            raise ScenarioError(f"scenario file {str(p)!r} is not valid JSON: {err}.") from None
    else:
        try:
            d = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            # the message carries "(at line L, column C)"
            raise ScenarioError(f"scenario file {str(p)!r} is not valid TOML: {err}.") from None
    base = p.resolve().parent
    for section, key in (("surface", "mesh"), ("density", "per_vertex")):
        tbl = d.get(section)
        if isinstance(tbl, dict) and isinstance(tbl.get(key), str) and tbl[key].strip():
            q = Path(tbl[key]).expanduser()
            tbl[key] = str(q if q.is_absolute() else (base / q).resolve())
    return d


def load_scenario(path: str | Path | None, overrides: Sequence[str] = ()) -> Scenario:
    """The validated Scenario of a TOML file (or of the built-in defaults when path is None),
    after `--set KEY=VALUE` overrides. Paths in the file are relative to the file's folder; paths
    given as overrides are kept as written (relative to the working directory)."""
    d = DEFAULT_SCENARIO.to_dict() if path is None else read_scenario_dict(path)
    try:
        if overrides:
            d = apply_overrides(d, list(overrides))
        return scenario_from_dict(d)
    except ScenarioError as err:
        where = "" if path is None else f"{path}: "
        raise ScenarioError(f"{where}{err}") from None


def load_per_vertex_density(path: str | Path, n_vertices: int) -> np.ndarray:
    """The (n_vertices,) float64 density values of a .npy file (density.per_vertex), checked."""
    p = Path(path)
    try:
        arr = np.load(p, allow_pickle=False)
    except FileNotFoundError:
        raise ScenarioError(f"density.per_vertex = {str(p)!r} does not exist.") from None
    except (OSError, ValueError) as err:
        raise ScenarioError(f"density.per_vertex = {str(p)!r} is not a readable .npy array: {err}.") from None
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise ScenarioError(f"density.per_vertex = {str(p)!r} holds {arr.dtype} values: must be real numbers.")
    if arr.size == n_vertices and arr.ndim == 2 and 1 in arr.shape:
        arr = arr.reshape(-1)  # a column or row vector is fine
    if arr.shape != (n_vertices,):
        raise ScenarioError(
            f"density.per_vertex = {str(p)!r} has shape {np.shape(arr)}: must hold one value per vertex ({n_vertices},)."
        )
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ScenarioError(f"density.per_vertex = {str(p)!r} has negative or non-finite values: densities must be >= 0.")
    return arr.astype(np.float64)
