"""HiGHS for the scheduling MILPs: a :class:`LinearModel` passed to highspy, solved, read as a :class:`HighsRun`."""

from __future__ import annotations

import importlib.metadata
import time
from dataclasses import dataclass

import highspy
import numpy as np

from ..errors import SolverFailure
from ..quiet import native_stdout_silenced
from .linear import INF, LinearModel
from .problem import MILPSettings
from .progress import MipProgress

__all__ = ["HIGHS_VERSION", "HighsRun", "run_highs"]

try:
    HIGHS_VERSION = importlib.metadata.version("highspy")
except importlib.metadata.PackageNotFoundError:  # pragma: no cover
    HIGHS_VERSION = "?"


@dataclass(frozen=True)
class HighsRun:
    """One HiGHS solve of a scheduling MILP (maximizing: objective and bound are the profit's)."""

    status: str
    """HiGHS's model status (``"Optimal"``, ``"Time limit reached"``, ``"Infeasible"``, ...)."""
    values: np.ndarray | None
    """The columns' values (None: no solution)."""
    time: float
    """Wall time of the solve, s."""
    gap: float
    """HiGHS's relative MIP gap."""
    objective: float | None
    """The solution's objective (None: no solution)."""
    bound: float
    """HiGHS's bound on the objective."""
    nodes: int
    """Branch-and-bound nodes."""


def run_highs(lm: LinearModel, cost: np.ndarray, settings: MILPSettings, *, matrix=None, start=None,
              relaxed_groups=(), time_limit=None, gap=None, abs_gap=None, progress=None, node_limit=None) -> HighsRun:
    """Maximize ``cost @ x`` over `lm` on HiGHS.

    Parameters
    ----------
    lm : LinearModel
        The built model.
    cost : ndarray
        The objective per column (maximized).
    settings : MILPSettings
        Time limit, gap, threads and log; the keyword arguments override the first two.
    matrix : scipy.sparse.csc_matrix, optional
        ``lm.matrix()``, when the caller keeps it between solves.
    start : ndarray, optional
        A full column vector HiGHS checks and uses as its first incumbent when feasible.
    relaxed_groups : iterable of str
        Row groups solved without their bounds (the infeasibility diagnosis).
    progress : callable, optional
        Called with a :class:`~.progress.MipProgress` while HiGHS works.

    Raises
    ------
    SolverFailure
        HiGHS refused to run.
    """
    h = _new_highs()
    h.setOptionValue("output_flag", bool(settings.verbose))
    h.setOptionValue("time_limit", float(time_limit if time_limit is not None else settings.time_limit))
    if node_limit is not None:
        h.setOptionValue("mip_max_nodes", int(node_limit))
    h.setOptionValue("mip_rel_gap", float(gap if gap is not None else settings.mip_gap))
    h.setOptionValue("threads", int(settings.threads))
    if abs_gap is not None:
        h.setOptionValue("mip_abs_gap", float(abs_gap))
    h.setOptionValue("random_seed", 0)
    h.passModel(_highs_lp(lm, cost, lm.matrix() if matrix is None else matrix, relaxed_groups))
    if progress is not None:
        _subscribe_progress(h, progress)
    if start is not None:
        solution = highspy.HighsSolution()
        solution.col_value = list(start)
        solution.value_valid = True
        h.setSolution(solution)
    started = time.perf_counter()
    if h.run() == highspy.HighsStatus.kError:
        raise SolverFailure("HiGHS refused to run (status Error): for instance a `threads` setting other than "
                            "the first solve's in this process (HiGHS keeps one thread pool per process)", "Error")
    elapsed = time.perf_counter() - started
    info = h.getInfo()
    has_solution = info.primal_solution_status == 2
    return HighsRun(status=h.modelStatusToString(h.getModelStatus()),
                    values=np.array(h.getSolution().col_value) if has_solution else None, time=elapsed,
                    gap=info.mip_gap, objective=-info.objective_function_value if has_solution else None,
                    bound=-info.mip_dual_bound, nodes=info.mip_node_count)


def _highs_lp(lm: LinearModel, cost: np.ndarray, A, relaxed_groups) -> highspy.HighsLp:
    """The model as HiGHS's LP (minimizing -cost), the rows of `relaxed_groups` unbounded."""
    lp = highspy.HighsLp()
    lp.num_col_ = lm.n_cols
    lp.num_row_ = lm.n_rows
    lb, ub = lm.bounds()
    lp.col_cost_ = -cost  # HiGHS minimizes
    lp.col_lower_ = lb
    lp.col_upper_ = ub
    row_lo = np.array(lm.row_lo)
    row_hi = np.array(lm.row_hi)
    if relaxed_groups:
        mask = np.isin(np.array(lm.row_group), list(relaxed_groups))
        row_lo[mask], row_hi[mask] = -INF, INF
    lp.row_lower_ = row_lo
    lp.row_upper_ = row_hi
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = A.indptr
    lp.a_matrix_.index_ = A.indices
    lp.a_matrix_.value_ = A.data
    lp.integrality_ = [highspy.HighsVarType.kInteger if flag else highspy.HighsVarType.kContinuous
                       for flag in lm.integrality]
    return lp


_BANNER_SHOWN = [False]


def _new_highs() -> highspy.Highs:
    """A HiGHS instance; the first one of the process prints a banner on stdout before any
    option applies, so it is created with the C-level stdout sent to /dev/null."""
    if _BANNER_SHOWN[0]:
        return highspy.Highs()
    _BANNER_SHOWN[0] = True
    with native_stdout_silenced():
        return highspy.Highs()


def _subscribe_progress(h, progress, every: float = 0.5) -> None:
    """Report improving solutions at once and the search state at most every `every` seconds."""
    last = [-every]

    def report(out, force=False):
        if force or out.running_time - last[0] >= every:
            last[0] = out.running_time
            progress(MipProgress(time=out.running_time, objective=-out.mip_primal_bound, bound=-out.mip_dual_bound,
                                 gap=out.mip_gap, nodes=out.mip_node_count))

    h.cbMipImprovingSolution.subscribe(lambda event: report(event.data_out, force=True))
    h.cbMipInterrupt.subscribe(lambda event: report(event.data_out))
