"""The three methods' traces on one seed (``lqgobs experiment method-traces``), cut short: the
files, their fields against independent runs of the same seed, and the refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lqgobs_drake import load_scenario
from lqgobs_drake.cli import main
from lqgobs_drake.experiments.method_traces import (
    METHOD_TRACE_FIELDS,
    method_traces_experiment,
    run_method_traces,
)
from lqgobs_drake.peers import METHODS
from lqgobs_drake.simulate import run_scenario

#: 1.5 simulated s of disc: each method has 45 control cycles to differ in.
SHORT = load_scenario("disc").with_overrides(duration=1.5)


def _no_constant(name):
    raise ValueError(f"non-strict JSON constant {name}")


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    out = tmp_path_factory.mktemp("method-traces")
    js, png = method_traces_experiment(out, seed=4, scenario=SHORT)
    return out, js, png, json.loads(js.read_text(), parse_constant=_no_constant)


def test_files_and_fields(written):
    out, js, png, data = written
    assert (js, png) == (out / "method-traces.json", out / "method-traces.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert data["scenario"] == "disc" and data["seed"] == 4 and data["p"] == SHORT.p
    assert list(data["methods"]) == list(METHODS)
    for entry in data["methods"].values():
        assert set(entry) == set(METHOD_TRACE_FIELDS)


def test_each_method_matches_its_own_run_of_the_seed(written):
    """The experiment's numbers are those of ``run_scenario`` with the same seed and method
    (seeded: bit-identical positions, so identical clearance), and the methods differ."""
    data = written[3]
    positions = {}
    for method in ("mpc", "lqg-obstacles"):
        run = run_scenario(SHORT, seed=4, method=method)
        assert data["methods"][method]["min_clearance_m"] == run.summary["min_clearance_m"]
        assert data["methods"][method]["collided"] is run.summary["collided"] is False
        positions[method] = run.positions
    # The controllers differ, so the traces do (the noise draws are the same).
    n = min(len(v) for v in positions.values())
    gap = np.abs(positions["mpc"][:n] - positions["lqg-obstacles"][:n]).max()
    assert gap > 0.01


def test_positions_start_at_the_start():
    result = run_method_traces(seed=1, scenario=SHORT.with_overrides(duration=0.2))
    for entry in result["methods"].values():
        np.testing.assert_allclose(entry["positions"][0], SHORT.start, atol=1e-9)


def test_a_team_is_refused_before_any_work(tmp_path, capsys):
    assert main(["experiment", "method-traces", "--scenario", "swap-4", "--out",
                 str(tmp_path / "o")]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a team" in err[0]
    assert not (tmp_path / "o").exists()
