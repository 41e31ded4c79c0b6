"""Native code for CasADi functions: the same bits as CasADi's VM, built once and cached, and every
way the build can fail leaves the VM in place with the reason."""

from __future__ import annotations

import stat
import sys

import casadi as ca
import numpy as np
import pytest
from psychic.control import MPCConfig, SharedControlMPC, step_functions
from psychic.control import native as native_mod
from psychic.control import trust as trust_mod
from psychic.control.function_cache import FunctionCache
from psychic.control.native import cache_dir, find_compiler, library_name, native_function
from psychic.control.step_functions import StepFunctions

import psychic

needs_compiler = pytest.mark.skipif(find_compiler() is None, reason="no C compiler on this machine")
D, N = 3, 20


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A private, empty cache, no library loaded in this process yet and no built function kept."""
    path = tmp_path / "cache"
    monkeypatch.setenv("PSYCHIC_CACHE_DIR", str(path))
    monkeypatch.setattr(native_mod, "_LOADED", {})
    for module in (step_functions, trust_mod):
        for name in ("_FUNCTIONS", "_SCORERS"):
            if hasattr(module, name):
                monkeypatch.setattr(module, name, FunctionCache())
    return path


def small_function(name="f", scale=2.0):
    x, y = ca.SX.sym("x", 3), ca.SX.sym("y")
    return ca.Function(name, [x, y], [ca.sin(x) * y + scale * ca.sqrt(ca.fabs(x)), ca.sum1(ca.exp(-x * y))])


def evaluate(f, *args):
    return [np.asarray(r, dtype=float).ravel() for r in f(*args)]


@pytest.fixture(scope="module")
def model():
    sim = psychic.simulate_operator("change-of-mind", rng=1)
    return psychic.SindyOperator().fit(sim.trajectory, sim.truth.goal)


@needs_compiler
def test_the_native_prepare_gives_the_vms_bits(model):
    cfg = MPCConfig()
    mpc = SharedControlMPC(model, cfg)
    native = StepFunctions(mpc.dynamics, mpc.qp, cfg, mpc._Px)
    vm = StepFunctions(mpc.dynamics, mpc.qp, cfg.replace(native_code=False), mpc._Px)
    assert native.native and native.native_reason == ""
    assert not vm.native and "native_code" in vm.native_reason
    rng = np.random.default_rng(7)
    scales = [1e-9, 1e-3, 1.0, 1e3, 1e5]
    for i in range(400):
        s = scales[i % len(scales)]
        h, g = rng.uniform(-0.7, 0.7, D), rng.uniform(-0.6, 0.6, D)
        mse = rng.uniform(0.0, 0.02, (N, D))
        p = mpc.dynamics.parameters * rng.uniform(-2.0, 2.0, mpc.dynamics.parameters.size) * s
        alpha = [0.0, 1e-3, rng.uniform(0, 1)][i % 3]
        goal = None if i % 4 == 0 else rng.uniform(-0.5, 0.5, D)
        p0, v0, a_prev = rng.uniform(-0.5, 0.5, D), rng.normal(0, 0.3, D), rng.normal(0, 2, D)
        a = native.prepare(h, g, p, mse, alpha, goal, p0, v0, a_prev)
        b = vm.prepare(h, g, p, mse, alpha, goal, p0, v0, a_prev)
        assert a.sane == b.sane
        for x, y in ((a.mean, b.mean), (a.var, b.var), (a.reference, b.reference), (a.data.q, b.data.q),
                     (a.data.l, b.data.l), (a.data.u, b.data.u)):  # fmt: skip
            assert x.tobytes() == y.tobytes()
        assert a.data.c == b.data.c or (np.isnan(a.data.c) and np.isnan(b.data.c))


@needs_compiler
def test_a_native_mpc_steps_as_the_vm_mpc_along_a_closed_loop(change_of_mind_stream):
    sim, beliefs, model = change_of_mind_stream(12.0)
    traj = sim.trajectory
    cfg = MPCConfig(deadline_s=1.0)  # bit for bit: no solve may be cut short on a loaded machine
    a, b = SharedControlMPC(model, cfg), SharedControlMPC(model, cfg.replace(native_code=False))
    assert a.native and not b.native
    x = np.concatenate([traj.x[0], np.zeros(D)])
    followed = 0
    for k in range(len(traj.t)):
        ca_, cb = (m.step(x, traj.x[k], beliefs[k], traj.t[k]) for m in (a, b))
        np.testing.assert_array_equal(ca_.u, cb.u)
        np.testing.assert_array_equal(ca_.plan, cb.plan)
        assert ca_.fallback == cb.fallback and ca_.alpha == cb.alpha
        followed += ca_.followed_model
        x = np.concatenate([x[:D] + x[D:] * cfg.dt + 0.5 * cfg.dt**2 * ca_.u, x[D:] + ca_.u * cfg.dt])
    assert followed > 150  # the online model's coefficients went through the native function


@needs_compiler
def test_a_function_is_built_once_and_then_loaded_from_the_cache(cache, tmp_path, monkeypatch):
    log = tmp_path / "calls"
    wrapper = tmp_path / "cc"
    wrapper.write_text(f'#!/bin/sh\necho run >> "{log}"\nexec "{find_compiler()[0]}" "$@"\n')
    wrapper.chmod(0o755)
    monkeypatch.setenv("CC", str(wrapper))
    f = small_function()
    first = native_function(f)
    assert first.native and first.path.parent.parent == cache
    assert first.path.name == library_name(f, [str(wrapper)])
    assert stat.S_IMODE(first.path.parent.stat().st_mode) == 0o700
    monkeypatch.setattr(native_mod, "_LOADED", {})  # as a new process: only the file remains
    again = native_function(small_function())
    assert again.native and again.path == first.path
    assert log.read_text().count("run") == 1
    args = (np.array([0.3, -1.2, 2.5]), 0.7)
    for x, y in zip(evaluate(again.function, *args), evaluate(f, *args), strict=True):
        assert x.tobytes() == y.tobytes()
    assert not list(first.path.parent.glob("*.c")) and not list(first.path.parent.glob("tmp*"))


def test_without_a_compiler_the_vm_evaluates(cache, monkeypatch, model):
    monkeypatch.setenv("CC", "no-such-compiler-anywhere")
    f = small_function()
    build = native_function(f)
    assert not build.native and build.function is f and "no C compiler" in build.reason
    mpc = SharedControlMPC(model, MPCConfig())
    assert not mpc.native and "no C compiler" in mpc.native_reason
    assert not cache.exists()


def test_a_failing_compiler_is_reported(cache, tmp_path, monkeypatch):
    broken = tmp_path / "broken-cc"
    broken.write_text("#!/bin/sh\necho 'fatal: out of licences' >&2\nexit 3\n")
    broken.chmod(0o755)
    monkeypatch.setenv("CC", str(broken))
    f = small_function()
    build = native_function(f)
    assert not build.native and build.function is f
    assert "failed (fatal: out of licences)" in build.reason
    assert list((cache / f"casadi-{ca.__version__}").iterdir()) == []  # no temporary file is left


@needs_compiler
@pytest.mark.skipif(sys.platform == "win32", reason="POSIX permissions")
def test_a_cache_others_may_write_to_is_not_used(cache):
    directory = cache / f"casadi-{ca.__version__}"
    directory.mkdir(parents=True)
    directory.chmod(0o777)
    build = native_function(small_function())
    assert not build.native and "writable by others" in build.reason
    assert list(directory.iterdir()) == []


@needs_compiler
def test_a_cache_path_that_is_a_file_is_not_used(tmp_path, monkeypatch):
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("")
    monkeypatch.setenv("PSYCHIC_CACHE_DIR", str(blocker))
    monkeypatch.setattr(native_mod, "_LOADED", {})
    build = native_function(small_function())
    assert not build.native and "not usable" in build.reason
    assert cache_dir() == blocker


@needs_compiler
def test_a_library_that_does_not_give_the_vms_values_is_built_again(cache, tmp_path):
    # another function with the same name and signature, built to the file the first would load
    honest, impostor = small_function(scale=2.0), small_function(scale=2.5)
    built = native_function(impostor)
    assert built.native
    target = built.path.with_name(library_name(honest, find_compiler()))
    target.write_bytes(built.path.read_bytes())
    build = native_function(honest)
    assert build.native and build.path == target
    args = (np.array([0.3, -1.2, 2.5]), 0.7)
    for x, y in zip(evaluate(build.function, *args), evaluate(honest, *args), strict=True):
        assert x.tobytes() == y.tobytes()
    # the good library now sits under the old name, for the next process (read here through a
    # copy: this process has the old file at that path loaded)
    copy = tmp_path / "copy.so"
    copy.write_bytes(target.read_bytes())
    reloaded = ca.external(honest.name(), str(copy))
    for x, y in zip(evaluate(reloaded, *args), evaluate(honest, *args), strict=True):
        assert x.tobytes() == y.tobytes()
    assert sorted(p.name for p in target.parent.iterdir()) == sorted({target.name, built.path.name})


@needs_compiler
def test_a_bad_library_that_cannot_be_built_again_leaves_the_vm(cache, tmp_path, monkeypatch):
    honest = small_function()
    build = native_function(honest)
    monkeypatch.setattr(native_mod, "_LOADED", {})
    path = build.path
    path.unlink()
    path.write_bytes(b"not a shared library")
    broken = tmp_path / "broken-cc"
    broken.write_text("#!/bin/sh\necho 'fatal: no licence' >&2\nexit 1\n")
    broken.chmod(0o755)
    monkeypatch.setenv("CC", str(broken))
    # the compiler is part of the key: point the key at the damaged file
    damaged = path.with_name(library_name(honest, [str(broken)]))
    path.rename(damaged)
    again = native_function(honest)
    assert not again.native and again.function is honest
    assert "could not be loaded" in again.reason and "building it again failed" in again.reason
    assert "no licence" in again.reason


@needs_compiler
def test_a_compiler_that_writes_nothing_is_reported(cache, monkeypatch):
    monkeypatch.setenv("CC", "true")
    build = native_function(small_function())
    assert not build.native and "wrote no library" in build.reason


@needs_compiler
def test_a_compiler_command_with_arguments_is_used(cache, monkeypatch):
    monkeypatch.setenv("CC", f"{find_compiler()[0]} -DPSYCHIC_TEST=1")
    build = native_function(small_function())
    assert build.native, build.reason


def test_no_home_and_no_cache_setting_leaves_the_vm(monkeypatch):
    monkeypatch.delenv("PSYCHIC_CACHE_DIR", raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setattr(native_mod, "_LOADED", {})

    def no_home():
        raise RuntimeError("Could not determine home directory.")

    monkeypatch.setattr(native_mod.Path, "home", staticmethod(no_home))
    if find_compiler() is None:
        pytest.skip("no C compiler: the compiler check comes first")
    build = native_function(small_function())
    assert not build.native and "no cache directory" in build.reason


def test_a_relative_xdg_cache_home_is_ignored(monkeypatch, tmp_path):
    monkeypatch.delenv("PSYCHIC_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/cache")
    monkeypatch.setattr(native_mod.Path, "home", staticmethod(lambda: tmp_path))
    assert cache_dir() == tmp_path / ".cache" / "psychic"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "psychic"


@needs_compiler
def test_an_unwritable_cache_is_reported(cache, monkeypatch):
    def read_only(*args, **kwargs):
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr(native_mod.tempfile, "mkstemp", read_only)
    build = native_function(small_function())
    assert not build.native and "not writable (Read-only file system)" in build.reason


@needs_compiler
def test_a_directory_above_the_cache_that_others_may_write_to_is_refused(tmp_path, monkeypatch):
    open_dir = tmp_path / "shared"
    open_dir.mkdir()
    open_dir.chmod(0o777)  # writable by all, not sticky: another user could swap what is below
    monkeypatch.setenv("PSYCHIC_CACHE_DIR", str(open_dir / "cache"))
    monkeypatch.setattr(native_mod, "_LOADED", {})
    build = native_function(small_function())
    assert not build.native and f"{open_dir} is writable by others" in build.reason
    open_dir.chmod(0o1777)  # sticky, as /tmp: accepted
    assert native_function(small_function()).native
