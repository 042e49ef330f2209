"""The installed package: what pyproject.toml ships, and a wheel that works outside the checkout.

The wheel test builds the wheel, installs it with its dependencies into a fresh venv in a
temporary folder, and runs `poricov run` there on a short scenario with relative paths for the
mesh and --out; its report must equal the checkout's run of the same scenario.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
FOLDERS = {"agent": "poricov.agent", "mapper": "poricov.mapper", "protocol": "poricov.protocol",
           "runtime": "poricov.runtime", "deploy": "poricov.deploy"}
SHORT = ["--agents", "3", "--set", "iterations=30", "--set", "gains.K_star=2", "--set", "gains.T_eps=5",
         "--set", 'faults=[{at_iteration=20, kind="kill", agents=[3]}]', "--resolution", "coarse", "--timeout", "240"]
NOT_SOURCE = shutil.ignore_patterns(".git", ".venv", "runs", "build", "*.egg-info", "__pycache__", ".pytest_cache",
                                    ".hypothesis")


def _pyproject() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())


def test_every_package_folder_is_listed_in_pyproject():
    tool = _pyproject()["tool"]["setuptools"]
    listed = set(tool["packages"])
    found = set()
    for folder, name in FOLDERS.items():
        assert tool["package-dir"][name] == folder
        for init in (REPO / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(REPO / folder)
            found.add(".".join([name, *rel.parts]))
    assert found == listed, f"add to or remove from [tool.setuptools] packages: {sorted(found ^ listed)}"


def test_the_top_level_folders_are_not_importable_by_their_own_names(tmp_path):
    """Installed, the folders are poricov.*: `import agent` (a PyPI name) must not find ours."""
    code = ("import importlib.util as u, sys\n"
            "bad = [n for n in ('agent', 'mapper', 'protocol', 'runtime', 'deploy') if u.find_spec(n)]\n"
            "import poricov.runtime.cli, poricov.deploy\n"
            "print(bad, poricov.deploy.deploy_file('zenoh', 'peer.json5'))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True,
                         env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"}).stdout
    assert out.startswith("[] ") and out.strip().endswith("peer.json5")


def _run(cmd: list[str], cwd: Path, timeout: float, env: dict | None = None) -> subprocess.CompletedProcess:
    p = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True, env=env)
    try:
        stdout, stderr = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
        pytest.fail(f"{cmd[:3]} did not finish in {timeout} s")
    return subprocess.CompletedProcess(cmd, p.returncode, stdout, stderr)


def _clean_env() -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if ".venv" not in p)
    return env


def test_wheel_installs_in_a_fresh_venv_and_runs_from_another_folder(tmp_path):
    source, wheels = tmp_path / "source", tmp_path / "wheels"
    shutil.copytree(REPO, source, ignore=NOT_SOURCE)  # setuptools builds in the tree: not in ours
    built = _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(wheels), str(source)], tmp_path, 300)
    assert built.returncode == 0, built.stderr[-2000:]
    (wheel,) = wheels.glob("poricov-*.whl")
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, env=_clean_env())
    py = venv / "bin" / "python"
    inst = _run([str(py), "-m", "pip", "install", "-q", str(wheel)], tmp_path, 600, env=_clean_env())
    assert inst.returncode == 0, inst.stderr[-2000:]
    work = tmp_path / "work"
    work.mkdir()
    env = _clean_env()
    check = _run([str(py), "-c", "import agent"], work, 60, env=env)
    assert check.returncode != 0 and "No module named 'agent'" in check.stderr
    poricov = str(venv / "bin" / "poricov")
    made = _run([poricov, "surface", "--holes", "3", "--vertices", "800", "--out", "s3.obj"], work, 120, env=env)
    assert made.returncode == 0, made.stderr[-2000:]
    ran = _run([poricov, "run", "--mesh", "s3.obj", "--out", "r3", "--base-port", "19710", "--json", *SHORT],
               work, 300, env=env)
    assert ran.returncode == 0, ran.stderr[-3000:]
    wheel_report = json.loads((work / "r3" / "report.json").read_text())
    # the same scenario from the checkout's install
    here = _run([sys.executable, "-m", "poricov.runtime.cli", "run", "--mesh", str(work / "s3.obj"),
                 "--out", str(tmp_path / "checkout"), "--base-port", "19730", "--json", *SHORT], tmp_path, 300)
    assert here.returncode == 0, here.stderr[-3000:]
    checkout_report = json.loads((tmp_path / "checkout" / "report.json").read_text())
    assert [p["name"] for p in wheel_report["phases"]] == ["nominal", "pre-fault", "post-fault"]
    assert [p["name"] for p in checkout_report["phases"]] == ["nominal", "pre-fault", "post-fault"]
    for a, b in zip(wheel_report["phases"], checkout_report["phases"]):
        assert a["iterations"] == b["iterations"] and a["agents"] == b["agents"]
        np.testing.assert_allclose(a["imbalance"], b["imbalance"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(wheel_report["psi"]), np.asarray(checkout_report["psi"]), rtol=0, atol=1e-9)
