"""A process that simulates many runs (a sweep worker, a notebook) does not keep each run's
caches: pydrake 1.51 may keep a diagram holding Python systems alive, so ``run_scenario``
empties the memoised LQG-Obstacles of every run it ends (``simulate.release_caches``), unless
the runs share them on purpose (``core.selection.policy.PolicyMemo``). The tests hold whether or not
pydrake frees the diagram."""

from __future__ import annotations

import gc
import weakref
from pathlib import Path

import numpy as np
import pytest

import lqgobs_drake
from lqgobs_drake import LQGObsError, load_scenario, simulate
from lqgobs_drake.analysis.sweep import TIMING_COLUMNS
from lqgobs_drake.core.kernels import ball_distance, jit, pair_kernel, risk_kernel
from lqgobs_drake.core.selection.policy import PolicyMemo
from lqgobs_drake.diagram import build_diagram
from lqgobs_drake.simulate import release_caches, run_scenario


class ReleaseWatch:
    """Wraps ``simulate.release_caches`` (monkeypatched) to note, for each top-level diagram a
    run releases, a weak reference to its selector's policy (or MPC peer's controller) and how
    many entries that system's memo held just before the release. Weak references, so that
    the watch keeps nothing alive itself."""

    def __init__(self, monkeypatch):
        self.seen: list[tuple[weakref.ref, int]] = []
        monkeypatch.setattr(simulate, "release_caches", self)

    def __call__(self, diagram):
        if diagram.HasSubsystemNamed("selector"):
            policy = diagram.GetSubsystemByName("selector").policy
            self.seen.append((weakref.ref(policy), len(policy.memo.obstacles)))
        elif diagram.HasSubsystemNamed("controller"):
            peer = diagram.GetSubsystemByName("controller").controller
            self.seen.append((weakref.ref(peer), len(peer._models)))
        return release_caches(diagram)


def test_runs_leave_no_memoised_obstacles_behind(monkeypatch):
    """Each run memoises LQG-Obstacles (the quadrotor one per loop cell, the planar robot its
    one); when it ends, its policy is either freed or, where pydrake keeps the diagram alive,
    holds none of them. The release is the same code for every robot, so the cheap planar
    robot shows it."""
    watch = ReleaseWatch(monkeypatch)
    scenario = load_scenario("l-corridor").with_overrides(duration=0.5)
    robot = scenario.robot_model()
    for seed in range(2):
        run_scenario(scenario, seed=seed, robot=robot)
    assert len(watch.seen) == 2
    assert all(held > 0 for _, held in watch.seen)
    gc.collect()
    for ref, _ in watch.seen:
        policy = ref()
        assert policy is None or (len(policy.memo.obstacles) == 0 and len(policy.memo.worlds) == 0)


def test_release_caches_reaches_the_mpc_peer_and_answers_are_unchanged(monkeypatch):
    watch = ReleaseWatch(monkeypatch)
    scenario = load_scenario("disc").with_overrides(duration=1.0)
    first = run_scenario(scenario, seed=5, method="cc-mpc")
    ((ref, held),) = watch.seen
    assert held > 0  # the run memoised QP models, and the release emptied them:
    gc.collect()
    assert ref() is None or len(ref()._models) == 0
    # A second run of the same seed after the release is bit-identical.
    again = run_scenario(scenario, seed=5, method="cc-mpc")
    np.testing.assert_array_equal(first.states, again.states)
    # Counting: one selector-like system per robot loop of a built diagram.
    diagram, _ = build_diagram(scenario)
    assert release_caches(diagram) == 1


def test_a_shared_memo_gives_the_same_runs_and_builds_no_obstacle_twice():
    """Runs of one scenario and robot model may share the selector's memo (a sweep does): the
    second run finds every loop cell's LQG-Obstacle the first one built, and its trajectory is
    bit for bit that of a run with fresh caches. Another model or scenario is refused."""
    scenario = load_scenario("3-window").with_overrides(duration=0.5)
    robot = scenario.robot_model()
    memo = PolicyMemo()
    run_scenario(scenario, seed=3, robot=robot, memo=memo)
    built = len(memo.obstacles)
    assert built == len(robot.cached_keys()) > 100  # one per cell warmed along the path
    again = run_scenario(scenario, seed=4, robot=robot, memo=memo)
    assert len(memo.obstacles) == built
    fresh = run_scenario(scenario, seed=4, robot=scenario.robot_model())
    np.testing.assert_array_equal(again.states, fresh.states)
    np.testing.assert_array_equal(again.targets, fresh.targets)
    timing = set(TIMING_COLUMNS)  # wall-clock measurements, not outcomes
    assert {k: v for k, v in again.summary.items() if k not in timing} == {
        k: v for k, v in fresh.summary.items() if k not in timing
    }
    with pytest.raises(LQGObsError, match="PolicyMemo"):
        run_scenario(scenario, seed=0, robot=scenario.robot_model(), memo=memo)
    with pytest.raises(LQGObsError, match="PolicyMemo"):
        run_scenario(scenario.with_overrides(p=0.01), seed=0, robot=robot, memo=memo)


# -- The compiled kernels' cache lives outside the installed package (core.kernels.jit) --------
def _files_under(folder):
    return {p for p in folder.rglob("*") if p.is_file()}


def test_cache_root_follows_the_documented_variables(tmp_path):
    assert jit.cache_root({jit.CACHE_ENV: str(tmp_path)}) == tmp_path
    assert jit.cache_root({jit.CACHE_ENV: ""}) is None  # the cache turned off
    xdg = jit.cache_root({"XDG_CACHE_HOME": str(tmp_path)})
    assert xdg == tmp_path / "lqgobs_drake" / "numba"
    home = jit.cache_root({})
    assert home == Path.home() / ".cache" / "lqgobs_drake" / "numba"
    folder = jit.cache_folder(tmp_path)
    assert folder.parent == tmp_path and folder.name.startswith(f"{lqgobs_drake.__version__}-")


def test_the_package_kernels_cache_outside_the_package():
    """Every kernel the package decorates has this package's locator, whose folder is not
    under the package (the default root, or ``LQGOBS_DRAKE_CACHE_DIR`` from the test run)."""
    package = jit.package_dir()
    kernels = [
        pair_kernel._first_pass, pair_kernel._near_pairs, pair_kernel._near_first_pass,
        ball_distance._balls_mahalanobis, risk_kernel._scaled_distances,
    ]  # fmt: skip
    for kernel in kernels:
        locator = kernel._cache._impl.locator
        assert isinstance(locator, jit.PackageCacheLocator), kernel
        path = Path(locator.get_cache_path()).resolve()
        assert package not in path.parents and path != package, path


def test_a_kernel_call_writes_its_cache_to_the_given_folder_only(tmp_path):
    """A kernel compiled with a temporary cache root writes its index (.nbi) and data (.nbc)
    there, and nothing under the package; a second dispatcher of the same function loads it
    (a cache hit, no compilation) and gives the same numbers."""
    package = jit.package_dir()
    before = _files_under(package)
    kernel = jit.jit(risk_kernel._scaled_distances.py_func, cache_dir=tmp_path)
    rng = np.random.default_rng(0)
    means, path = rng.normal(size=(2, 3, 4)), rng.normal(size=(2, 3, 5))
    s_max, s_min = rng.uniform(1, 2, 3), rng.uniform(0, 1, 3)
    out = np.empty((5, 3, 4)), np.empty((5, 3, 4))
    kernel(means, path, 0.1, s_max, s_min, *out)
    written = _files_under(tmp_path)
    assert {p.suffix for p in written} == {".nbi", ".nbc"}
    assert all(jit.cache_folder(tmp_path) in p.parents for p in written)
    assert _files_under(package) == before
    # The oracle: the kernel's formula in numpy (the clamped distance times each scale).
    d_e = np.maximum(np.linalg.norm(means[:, :, :, None] - path[:, :, None, :], axis=0) - 0.1, 0)
    np.testing.assert_allclose(out[0], np.moveaxis(d_e * s_max[:, None, None], 2, 0), rtol=1e-12)
    again = jit.jit(risk_kernel._scaled_distances.py_func, cache_dir=tmp_path)
    second = np.empty((5, 3, 4)), np.empty((5, 3, 4))
    again(means, path, 0.1, s_max, s_min, *second)
    assert sum(again.stats.cache_hits.values()) == 1
    np.testing.assert_array_equal(second[1], out[1])


def _outside_the_package(x):
    return x + 1.0


def test_without_a_cache_folder_a_kernel_is_uncached_and_works(tmp_path, monkeypatch):
    """An empty ``LQGOBS_DRAKE_CACHE_DIR`` (no cache) or a root that cannot be created (under
    a regular file) leaves a kernel uncached and working; a function outside the package gets
    no cache from this package's locator."""
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv(jit.CACHE_ENV, "")
    kernels = [
        jit.jit(risk_kernel._scaled_distances.py_func),
        jit.jit(risk_kernel._scaled_distances.py_func, cache_dir=blocker / "cache"),
    ]
    outside = jit.jit(_outside_the_package, cache_dir=tmp_path / "other")
    assert all(type(k._cache).__name__ == "NullCache" for k in [*kernels, outside])
    assert outside(1.0) == 2.0
    assert not (tmp_path / "other").exists()
