"""What identify reports of a model (FitReport): unstable pieces flagged, steady-state errors against the band."""

from pathlib import Path

import numpy as np
import pytest

from orchestrator import load_scenario


def test_fit_report_flags_unstable_pieces():
    """A piece with dx/dt = +2 x is unstable at any step: the report lists it and identify warns."""
    from orchestrator.app.render import fit_report_lines
    from orchestrator.pipeline.fit_report import fit_report
    from orchestrator.pipeline.identification import IdentificationResult
    from solvers.pwa import PWAModel

    coefficients = np.array([[[-1.0, 0.5, 0.0]], [[2.0, 0.5, 0.0]]])  # pieces over x in [0, 1] and [1, 2]
    model = PWAModel(bounds=np.array([[0.0, 2.0], [0.0, 1.0]]), partitioned=(0,),
                     breakpoints=(np.array([0.0, 1.0, 2.0]),), coefficients=coefficients, input_names=("x", "u"),
                     output_names=("der(x)",), n_states=1,
                     metrics={"rms": [0.0], "max_abs": [0.0], "uniform": None, "continuity_error": 0.0,
                              "wall_time_s": 0.0})
    report = fit_report(model, 0.02)
    assert report.stability.unstable_pieces == [1] and report.stability.pieces_failing_eq54 == [1]
    scenario = load_scenario("siso_paper")
    out = "\n".join(fit_report_lines(scenario, model, report, IdentificationResult(model=model, cached=False,
                                                                                  cache_file=Path("."))))
    assert "warning: 1 piece(s) unstable at this sample step: [1]" in out and "eq. 54" in out


def test_steady_state_errors_of_the_model_against_the_margin(capsys):
    """f = -2 (x - 0.3) + 0.5 (u - 1) on x in [0, 1]: at u = 1 the model rests at x = 0.3, so a product
    at (0.32, 1) is 0.02 off; and at u = 3 it rests at 0.8, so a product at (0.8, 3) is exact."""
    from types import SimpleNamespace

    from orchestrator.app.render import steady_state_line
    from orchestrator.pipeline.fit_report import steady_state_errors
    from solvers.pwa import PWAModel

    model = PWAModel(bounds=np.array([[0.0, 1.0], [0.0, 4.0]]), partitioned=(0,), breakpoints=(np.array([0.0, 1.0]),),
                     coefficients=np.array([[[-2.0, 0.5, 0.1]]]), input_names=("x", "u"), output_names=("der(x)",),
                     n_states=1)
    products = [SimpleNamespace(name="P", x=np.array([0.32]), u=np.array([1.0])),
                SimpleNamespace(name="Q", x=np.array([0.8]), u=np.array([3.0]))]
    tight, loose = (steady_state_errors(model, products, {name: np.array([margin]) for name in "PQ"})
                    for margin in (0.01, 0.05))
    assert tight[0].error["x"] == pytest.approx(-0.02) and tight[1].error["x"] == pytest.approx(0.0, abs=1e-12)
    assert [r.within for r in tight] == [False, True] and [r.within for r in loose] == [True, True]
    assert steady_state_errors(model, products)[0].within is None
    line = steady_state_line(tight[0], {"x": "mol/L"})
    assert line == ("steady state of the model at product P: x -0.02 mol/L (margin 0.01)  <- exceeds the quality "
                    "margin (refine the partition near it?)")


