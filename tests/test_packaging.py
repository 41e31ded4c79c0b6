"""Packaging guard rails: a light import, an explicit public API, the
``control/`` and ``sim/`` directories installed only as ``psychic.control`` and ``psychic.sim``,
a wheel that holds them under ``psychic/``, and the console script.
"""

from __future__ import annotations

import configparser
import importlib.metadata
import json
import re
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

import psychic

REPO = Path(__file__).resolve().parents[1]
HEAVY = ("mujoco", "rerun", "casadi", "pyod", "matplotlib", "pandas")
# The public names of the core.
CONTRACT = (
    "Trajectory",
    "load_trajectory",
    "save_trajectory",
    "simulate_operator",
    "KramersMoyal",
    "KMSummary",
    "JumpDetector",
    "PsychicError",
    "NotFittedError",
)


def run_python(code: str, cwd: Path, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=timeout
    )


def test_import_is_light_and_fast(tmp_path):
    code = (
        "import json, sys, time\n"
        "t0 = time.perf_counter()\n"
        "import psychic\n"
        "elapsed = time.perf_counter() - t0\n"
        f"heavy = sorted(m for m in {HEAVY!r} if any(k == m or k.startswith(m + '.') for k in sys.modules))\n"
        "print(json.dumps({'elapsed': elapsed, 'heavy': heavy, 'file': psychic.__file__}))\n"
    )
    proc = run_python(code, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["heavy"] == [], f"import psychic pulled in {out['heavy']}"
    assert out["elapsed"] < 3.0, f"import psychic took {out['elapsed']:.2f} s"
    assert Path(out["file"]).resolve() == REPO / "psychic" / "__init__.py"  # this checkout, not a copy


def test_public_api_resolves_without_duplicates():
    names = psychic.__all__
    assert len(names) == len(set(names)), sorted(n for n in names if names.count(n) > 1)
    missing = [n for n in names if not hasattr(psychic, n)]
    assert missing == [], f"__all__ lists names that do not exist: {missing}"
    assert set(CONTRACT) <= set(names), sorted(set(CONTRACT) - set(names))
    assert all(getattr(psychic, n) is not None for n in names)


def test_version_is_the_distribution_version():
    assert psychic.__version__ == importlib.metadata.version("psychic-teleop")
    assert psychic.__version__ != "0.0.0+unknown"


@pytest.mark.parametrize("name", ["control", "sim"])
def test_top_level_import_from_repo_root_is_refused(name):
    proc = run_python(f"import {name}", cwd=REPO)
    assert proc.returncode != 0, f"'import {name}' succeeded from the repository root"
    assert "ImportError" in proc.stderr
    assert f"'psychic.{name}'" in proc.stderr, proc.stderr
    assert str(REPO / name / "__init__.py") in proc.stderr  # the guard fired, not a missing module


@pytest.mark.parametrize("where", ["repo", "elsewhere"])
def test_subpackages_import_from_their_directories(where, tmp_path):
    cwd = REPO if where == "repo" else tmp_path
    code = (
        "import json, psychic.control, psychic.sim\n"
        "print(json.dumps([psychic.control.__file__, psychic.sim.__file__]))\n"
    )
    proc = run_python(code, cwd=cwd)
    assert proc.returncode == 0, proc.stderr
    control_file, sim_file = (Path(f).resolve() for f in json.loads(proc.stdout))
    assert control_file == REPO / "control" / "__init__.py"
    assert sim_file == REPO / "sim" / "__init__.py"


# -------------------------------------------------------------------------- wheel
_NOT_SOURCES = shutil.ignore_patterns(
    ".git", "__pycache__", "*.egg-info", "build", "dist", "runs", ".hypothesis", ".*_cache", "*.rrd"
)


def _build_wheel(src: Path, out: Path) -> Path:
    """Build with the running interpreter and its own build tools first, then an isolated build.

    The environment's setuptools may be older than pyproject's ``requires`` (PEP 639 licence
    metadata needs setuptools >= 77), in which case only an isolated build can work.
    """
    attempts = [
        [sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(out)],
        [sys.executable, "-m", "pip", "wheel", ".", "--no-deps", "--no-build-isolation", "-w", str(out)],
        [sys.executable, "-m", "build", "--wheel", "--outdir", str(out)],
    ]
    failures = []
    for cmd in attempts:
        proc = subprocess.run(cmd, cwd=src, capture_output=True, text=True, timeout=300)
        wheels = sorted(out.glob("*.whl"))
        if proc.returncode == 0 and wheels:
            return wheels[-1]
        failures.append(
            f"{' '.join(cmd[1:4])}: exit {proc.returncode}: {(proc.stderr or proc.stdout)[-400:]}"
        )
    pytest.fail("could not build the wheel:\n" + "\n".join(failures))


def _debris() -> set[str]:
    return {p.name for p in REPO.iterdir() if p.name in ("build", "dist") or p.name.endswith(".egg-info")}


def test_wheel_holds_the_subpackages_under_psychic(tmp_path):
    before = _debris()
    src = tmp_path / "src"
    shutil.copytree(REPO, src, ignore=_NOT_SOURCES)  # building in place would leave build/ behind
    wheel = _build_wheel(src, tmp_path / "dist")
    assert _debris() == before, "building left files in the repository"
    assert wheel.name.startswith("psychic_teleop-")

    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        info = next(n.split("/")[0] for n in names if n.split("/")[0].endswith(".dist-info"))
        entry_points = zf.read(f"{info}/entry_points.txt").decode()
        metadata = zf.read(f"{info}/METADATA").decode()

    for required in ("psychic/__init__.py", "psychic/kramers_moyal.py"):
        assert required in names
    for package in ("control", "sim"):
        assert f"psychic/{package}/__init__.py" in names
        assert not any(n.startswith(f"{package}/") for n in names), f"top-level {package}/ in the wheel"
    assert not any(n.startswith("tests/") for n in names)
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith((".dist-info", ".data"))} == {"psychic"}, tops
    # Every module of the three source directories ships, subpackages included (pyproject lists
    # the packages explicitly, so a new subdirectory would otherwise be left out silently).
    for source, target in (("psychic", "psychic"), ("control", "psychic/control"), ("sim", "psychic/sim")):
        for py in (REPO / source).rglob("*.py"):
            if "__pycache__" not in py.parts:
                rel = py.relative_to(REPO / source).as_posix()
                assert f"{target}/{rel}" in names, f"{source}/{rel} is missing from the wheel"

    ep = configparser.ConfigParser()
    ep.read_string(entry_points)
    assert ep["console_scripts"]["psychic"].strip() == "psychic.cli:main"
    assert re.search(r"^Name: psychic-teleop$", metadata, re.M)
    assert re.search(rf"^Version: {re.escape(psychic.__version__)}$", metadata, re.M)


# ------------------------------------------------------------------- console script
def _script() -> list[str]:
    exe = Path(sysconfig.get_path("scripts")) / "psychic"
    if exe.exists():
        return [str(exe)]
    found = shutil.which("psychic")
    assert found is not None, "the psychic console script is not installed"
    return [found]


@pytest.mark.parametrize("how", ["script", "module"])
def test_cli_help_lists_the_subcommands(how, tmp_path):
    cmd = _script() if how == "script" else [sys.executable, "-m", "psychic"]
    proc = subprocess.run([*cmd, "--help"], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("usage: psychic")
    listed = set(re.findall(r"^ {4}([a-z][\w-]*)\b", proc.stdout, re.M))
    assert {"simulate", "km", "demo"} <= listed, proc.stdout

    version = subprocess.run([*cmd, "--version"], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert version.returncode == 0 and version.stdout.strip() == f"psychic {psychic.__version__}"
