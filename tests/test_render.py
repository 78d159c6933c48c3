"""The text a command prints: warnings and errors of a loop, the controller's counts, the explicit law's
summary, a model's steady state with no solution."""

from orchestrator.app.render import controller_line, explicit_summary_line, loop_lines, steady_state_line
from orchestrator.loops.engine import ControllerCounts, LoopResult
from orchestrator.pipeline.fit_report import SteadyStateError
from solvers.mpc.info import ExplicitSummary, OfflineFigures

from common import Event


def test_a_loop_s_lines_keep_its_warnings_and_errors_and_its_counts():
    result = LoopResult(events=[Event(0.5, "INFO", "slot 2"), Event(1.25, "WARN", "deviation 0.1 exceeds 0.08")],
                        controller=ControllerCounts(steps=100, fallbacks=0, qp_fallbacks=2))
    lines = loop_lines(result, None, "reschedules: 0")
    assert lines[0] == "      1.250 h  WARN  deviation 0.1 exceeds 0.08" and "slot 2" not in "\n".join(lines)
    assert lines[1] == "  reschedules: 0"
    assert lines[2] == ("  controller: 100 steps, 0 with the previous input (no QP solution), 2 QPs solved by PIQP "
                        "after DAQP reported failure")
    assert controller_line(ControllerCounts(10, 1, 0)).startswith("  ERROR controller: 10 steps, 1 with")


def test_the_explicit_summary_line_names_an_in_loop_solve_as_an_error():
    summary = ExplicitSummary(laws=3, regions_total=40, regions_max=20, trees=1, coverage_min=1.0, memory_bytes=2e6,
                              offline=OfflineFigures(solved=2, loaded=1, solve_s=3.0, wall_s=1.5), steps=50,
                              fallbacks=1, law_solves_in_loop=1)
    line = explicit_summary_line(summary)
    assert line.startswith("  explicit MPC: 3 laws, 40 regions (at most 20, 1 with a search tree), 2.00 MB")
    assert "offline 1.50 s (2 solved, 1 from the cache)" in line and line.endswith("1 law(s) solved inside the loop")


def test_a_product_the_model_has_no_steady_state_for_says_so():
    row = SteadyStateError(product="B", piece=4, error=None, margin=None, within=None)
    assert steady_state_line(row, {}) == "product B: the model has no steady state there (singular A on piece 4)"
