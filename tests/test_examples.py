"""Every example runs with --smoke."""

import importlib.util
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).resolve().parents[1] / "examples").glob("*.py"))
SLOW = {"compare_models"}  # its smoke run still fits five models on several records (~10 s)


def test_there_are_examples():
    assert EXAMPLES


@pytest.mark.parametrize(
    "path",
    [pytest.param(p, marks=pytest.mark.slow) if p.stem in SLOW else p for p in EXAMPLES],
    ids=[p.stem for p in EXAMPLES],
)
def test_example_smoke(path, capsys):
    spec = importlib.util.spec_from_file_location(f"example_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert callable(module.main)
    result = module.main(["--smoke"])
    assert capsys.readouterr().out.strip()
    if path.stem == "estimate_jumps":
        assert result["f1"] > 0.8
    if path.stem == "fit_operator":
        assert 2.0 < result["theta_min"] <= result["theta_max"] < 3.0 and result["casadi_err"] < 1e-10
        assert result["accuracy"] > 0.95
    if path.stem == "calibration":
        assert 0.75 < result["true propagated"][1.0] <= 1.0 and result["true paper"][2.0] < 0.2
    if path.stem == "compare_models":
        assert result["SINDy known"] < result["no motion"] and result["NLL known"] < result["no motion"]
    if path.stem == "reachability_figures":
        assert result["fig5"].stat().st_size > 10_000 and result["fig8"].stat().st_size > 10_000
