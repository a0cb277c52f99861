"""tubeherd as a wheel, installed into a fresh virtual environment outside the checkout:
the shipped scenarios and recorded problems are package data, found from any folder."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """A fresh venv with the wheel built from this checkout (dependencies from the
    package registry, or pip's cache)."""
    import shutil

    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"  # a copy: building writes build/ next to pyproject.toml
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(
        ROOT / "src", src / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info")
    )
    dist = tmp / "dist"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(src)],
        check=True,
        timeout=600,
    )
    (wheel,) = dist.glob("tubeherd-*.whl")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    pip = venv / "bin" / "pip"
    subprocess.run([str(pip), "install", "-q", str(wheel)], check=True, timeout=1200)
    return venv, tmp


def _run(venv, cwd, *args, timeout=600):
    env = {"PATH": f"{venv / 'bin'}:/usr/bin:/bin", "HOME": str(cwd), "MPLBACKEND": "Agg"}
    return subprocess.run(
        [str(venv / "bin" / "tubeherd"), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def test_the_wheel_holds_the_data_and_no_checkout_path(installed):
    venv, _ = installed
    site = next((venv / "lib").glob("python3*/site-packages"))
    pkg = site / "tubeherd"
    assert (pkg / "data" / "mpc_problems.npz").is_file()
    assert (pkg / "data" / "scenarios" / "demo.yaml").is_file()
    assert len(list((pkg / "data" / "scenarios" / "paper").glob("*.yaml"))) == 10
    assert not list(site.glob("__editable__*tubeherd*"))  # a real install, not a link


def test_the_installed_demo_delivers_from_another_folder(installed, tmp_path):
    venv, _ = installed
    work = tmp_path / "elsewhere"
    work.mkdir()
    p = _run(venv, work, "demo", "--out", "demo")
    assert p.returncode == 0, p.stderr[-2000:]
    s = json.loads((work / "demo" / "summary.json").read_text())
    assert s["outcome"] == "delivered" and s["transport"]["whole_object_in_receptacle"]
    assert str(ROOT) not in (work / "demo" / "run.jsonl").read_text()


def test_the_installed_solver_benchmark_finds_its_problems(installed, tmp_path):
    venv, _ = installed
    p = _run(
        venv,
        tmp_path,
        "bench",
        "solver",
        "--json",
        "--methods",
        "tubeherd-fatrop",
        "--problems",
        "4",
        "--no-scaling",
    )
    assert p.returncode == 0, p.stderr[-2000:]
    out = json.loads(p.stdout)
    (m,) = out["methods"]
    assert out["problems"] == 4 and m["n"] == 4 and m["name"] == "tubeherd-fatrop"
    assert m["median_ms"] > 0 and m["iterations_median"] >= 1
