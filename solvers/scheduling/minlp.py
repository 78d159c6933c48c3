"""The original integrated problem on the nonlinear dynamics: the MINLP comparator (CasADi + Bonmin).

The same data as the MILP (`SchedulingProblem`), with the PWA model replaced by the plant's own
right-hand side f(x, u) (a CasADi function, normally imported from the FMU), as in the paper's
"original integration" column of Table 3:

- assignment binaries y_ps (eqs. 8-9), the only discrete variables;
- per slot s a transition of free length theta_s in E finite elements of length theta_s / E,
  each a Radau IIA collocation of degree d on f (the paper used implicit RK4; Radau is its
  A-stable relative of order 2d - 1), with the input held per element;
- the transition starts at the previous slot's steady state x_ss (eq. 31) next to its steady
  input (eq. 34, move-bounded), and ends inside the slot's quality band (eqs. 27-30: with a
  free theta_s the end is the last point and needs no end-detection binaries);
- moves bounded by du_max per control step, scaled to the element length (eq. 26), state and
  input bounds (eqs. 24-25);
- production times disaggregated per product (Theta_ps <= T y_ps), demand (eqs. 10-14), the
  cycle time (15-18; fixed, or free with the profit per hour maximized directly);
- the profit (39-42) per hour: revenue of production, raw material and utility costs of the
  inputs in transitions and production, and the inventory term c_p (G_p - W_p / T) Theta_p / 2.

Variables are scaled to [0, 1] by their bounds.  The derivatives of an FMU's f come from
finite differences (CasADi's FMU import), the Hessian from IPOPT's limited-memory update.
Bonmin's B-BB is exact only for convex problems; on this nonconvex one its answer is a local
optimum and its gap a heuristic one, as SBB's in the paper.
"""

from __future__ import annotations

import contextlib
import threading
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import SolverFailure, SolverInputError
from ..quiet import native_stdout_silenced
from .economics import cycle_economics
from .problem import SchedulingProblem
from .progress import BonminProgress
from .report import SolverReport
from .schedule import Schedule, SlotPlan

__all__ = ["MINLPSettings", "IntegratedMINLP"]


@contextlib.contextmanager
def _ticking(progress, started: float, every: float = 0.5):
    """Call progress(BonminProgress(elapsed)) from a thread while the block runs."""
    if progress is None:
        yield
        return
    done = threading.Event()

    def tick():
        while not done.wait(every):
            progress(BonminProgress(time=time.perf_counter() - started))

    thread = threading.Thread(target=tick, daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join()


@dataclass(frozen=True)
class MINLPSettings:
    """How the original MINLP is discretized and solved."""

    elements: int = 20
    """E: finite elements per transition (the paper: 20 sample steps)."""
    degree: int = 3
    """d: Radau collocation points per element."""
    time_limit: float = 600.0
    """Wall-time limit of Bonmin, s."""
    mip_gap: float = 0.01
    """Relative gap at which Bonmin stops (allowable_fraction_gap)."""
    node_limit: int = 2000
    """Branch-and-bound nodes at most."""
    algorithm: str = "B-BB"
    """Bonmin's algorithm: ``"B-BB"`` (NLP branch and bound, the one suited to nonconvex problems)
    or ``"B-Hyb"``/``"B-OA"`` (outer approximation, exact only for convex problems)."""
    verbose: bool = False
    """Let Bonmin and IPOPT print their logs."""

    def check(self) -> "MINLPSettings":
        if self.elements < 1:
            raise SolverInputError(f"elements: expected at least 1 finite element, got {self.elements}")
        if not 1 <= self.degree <= 9:
            raise SolverInputError(f"degree: expected 1 to 9 collocation points, got {self.degree}")
        if not self.time_limit > 0:
            raise SolverInputError(f"time_limit: expected a positive number of seconds, got {self.time_limit}")
        if not 0 <= self.mip_gap < 1:
            raise SolverInputError(f"mip_gap: expected a gap in [0, 1), got {self.mip_gap}")
        if self.algorithm not in ("B-BB", "B-Hyb", "B-OA"):
            raise SolverInputError(f"algorithm: expected 'B-BB', 'B-Hyb' or 'B-OA', got '{self.algorithm}'")
        return self


def _radau(degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Radau IIA collocation: points tau_0 = 0 < tau_1 .. tau_d = 1 and C[r, j] = dl_r/dtau (tau_j)."""
    tau = np.append(0.0, ca.collocation_points(degree, "radau"))
    C = np.zeros((degree + 1, degree + 1))
    for r in range(degree + 1):
        basis = np.poly1d([1.0])
        for m in range(degree + 1):
            if m != r:
                basis *= np.poly1d([1.0, -tau[m]]) / (tau[r] - tau[m])
        C[r] = np.polyder(basis)(tau)
    return tau, C


class _Vars:
    """Decision vector layout: named blocks of scaled variables with bounds, start and discreteness."""

    def __init__(self):
        self.blocks: list[tuple[str, ca.MX, np.ndarray, np.ndarray, np.ndarray, bool]] = []

    def add(self, name, shape, lo, hi, start, discrete=False) -> ca.MX:
        symbol = ca.MX.sym(name, *shape)
        full = [np.broadcast_to(np.asarray(v, float), shape).ravel(order="F") for v in (lo, hi, start)]
        self.blocks.append((name, symbol, *full, discrete))
        return symbol

    def vector(self) -> ca.MX:
        return ca.vertcat(*[ca.vec(b[1]) for b in self.blocks])

    def stacked(self, index: int) -> np.ndarray:
        return np.concatenate([b[index] for b in self.blocks])

    def discrete(self) -> list[bool]:
        return [b[5] for b in self.blocks for _ in range(b[2].size)]

    def values(self, solution: np.ndarray) -> dict[str, np.ndarray]:
        out, at = {}, 0
        for name, symbol, lo, *_ in self.blocks:
            out[name] = solution[at:at + lo.size].reshape(symbol.shape, order="F")
            at += lo.size
        return out


class IntegratedMINLP:
    """The original integrated scheduling and control MINLP (see the module docstring).

    Parameters
    ----------
    problem : SchedulingProblem
        The same data the MILP takes (products, economics, bounds, margins, cycle time; the
        transition grid's first step is the control step of the move bound and its span the
        longest transition).
    rhs : casadi.Function
        f(x, u) -> dx/dt on the problem's states and inputs (for an FMU plant:
        `plant_models.casadi_dynamics`).
    settings : MINLPSettings, optional
    """

    def __init__(self, problem: SchedulingProblem, rhs: ca.Function, settings: MINLPSettings | None = None):
        self.problem = problem
        self.settings = (settings or MINLPSettings()).check()
        nx, nu = len(problem.state_names), len(problem.input_names)
        if rhs.n_in() != 2 or rhs.size1_in(0) != nx or rhs.size1_in(1) != nu or rhs.size1_out(0) != nx:
            raise SolverInputError(f"rhs: expected f(x[{nx}], u[{nu}]) -> dx[{nx}], got {rhs}")
        own = [q.name for q in problem.products if q.band is not None]
        if own:
            raise SolverInputError(f"products.{own[0]}: the original MINLP bounds every product by one margin per "
                                   f"state; bands per product or on quality outputs are the MILP's")
        self.rhs = rhs
        self._build()

    # ------------------------------------------------------------------ the model

    def _build(self) -> None:
        p, s = self.problem, self.settings
        P, S, E, d = len(p.products), p.n_slots, s.elements, s.degree
        nx, nu = len(p.state_names), len(p.input_names)
        x_range = np.asarray(p.x_max, float) - np.asarray(p.x_min, float)
        u_range = np.asarray(p.u_max, float) - np.asarray(p.u_min, float)
        theta_lo, theta_hi = p.grid.sample_time, p.grid.max_time
        T_lo, T_hi = (p.cycle_time, p.cycle_time) if p.cycle_time is not None else p.cycle_time_bounds
        x_ss = ca.DM(np.array([q.x_ss for q in p.products]))
        u_ss = ca.DM(np.array([q.u_ss for q in p.products]))
        x_lo, x_span, u_lo, u_span = (ca.DM(np.asarray(v, float)) for v in (p.x_min, x_range, p.u_min, u_range))
        tau, C = _radau(d)
        v = _Vars()
        y_lo = np.zeros((P, S))
        y_hi = np.ones((P, S))
        names = p.product_names
        for label, slot in (("first_product", 0), ("last_product", S - 1)):
            if getattr(p, label) is not None:
                y_hi[:, slot] = 0.0
                y_hi[names.index(getattr(p, label)), slot] = 1.0
                y_lo[names.index(getattr(p, label)), slot] = 1.0
        y = v.add("y", (P, S), y_lo, y_hi, 1.0 / P, discrete=True)
        theta = v.add("theta", (S, 1), theta_lo / theta_hi, 1.0, 0.1)  # scaled by theta_hi
        Th = v.add("Theta", (P, S), 0.0, 1.0, 1.0 / (P * S))  # scaled by T_hi
        T = v.add("T", (1, 1), T_lo / T_hi, 1.0, 1.0)  # scaled by T_hi
        X = [v.add(f"x{k}", (nx, E * d + 1), 0.0, 1.0, 0.5) for k in range(S)]  # scaled states
        U = [v.add(f"u{k}", (nu, E), 0.0, 1.0, 0.5) for k in range(S)]  # scaled inputs
        g, g_lo, g_hi = [], [], []

        def rows(expr, lo, hi):
            g.append(ca.vec(expr))
            n = g[-1].shape[0]
            g_lo.append(np.broadcast_to(lo, (n,)).astype(float))
            g_hi.append(np.broadcast_to(hi, (n,)).astype(float))

        rows(ca.sum1(y).T, 1.0, 1.0)  # (8): one product per slot
        rows(ca.sum2(y), 1.0, np.inf)  # (9): every product made
        rows(Th - y, -np.inf, 0.0)  # (12-14): Theta_ps <= T_max y_ps (both scaled by T_max)
        x_of = [ca.repmat(x_lo, 1, E * d + 1) + ca.repmat(x_span, 1, E * d + 1) * X[k] for k in range(S)]
        u_of = [ca.repmat(u_lo, 1, E) + ca.repmat(u_span, 1, E) * U[k] for k in range(S)]
        f_map = self.rhs.map(E * d)
        h0 = p.grid.sample_time
        move = np.asarray(p.du_max, float) / u_range  # scaled move per control step
        transition_use = []
        for k in range(S):
            prev = (k - 1) % S
            target_x = ca.mtimes(x_ss.T, y[:, k])
            start_x = ca.mtimes(x_ss.T, y[:, prev])
            start_u = ca.mtimes(u_ss.T, y[:, prev])
            h_e = theta[k] * theta_hi / E
            rows((x_of[k][:, 0] - start_x) / x_span, 0.0, 0.0)  # (31): from the previous steady state
            band = np.asarray(p.quality_margin, float) / x_range
            rows((x_of[k][:, -1] - target_x) / x_span, -band, band)  # (27)
            points = ca.horzcat(*[x_of[k][:, e * d + j] for e in range(E) for j in range(1, d + 1)])
            inputs = ca.horzcat(*[u_of[k][:, e] for e in range(E) for _ in range(d)])
            slopes = f_map(points, inputs)
            residual = []
            for e in range(E):
                block = X[k][:, e * d:e * d + d + 1]
                for j in range(1, d + 1):
                    derivative = ca.mtimes(block, C[:, j])
                    residual.append(derivative - h_e * slopes[:, e * d + j - 1] / x_span)
            rows(ca.horzcat(*residual), 0.0, 0.0)
            finite = np.isfinite(move)
            if np.any(finite):
                rows_f = [int(i) for i in np.flatnonzero(finite)]
                limit = ca.DM(move[finite]) * h_e / h0
                moves = [U[k][rows_f, 0] - (start_u[rows_f] - u_lo[rows_f]) / u_span[rows_f]]
                moves += [U[k][rows_f, e] - U[k][rows_f, e - 1] for e in range(1, E)]
                for m in moves:  # (26)
                    rows(m - limit, -np.inf, 0.0)
                    rows(m + limit, 0.0, np.inf)
            transition_use.append(ca.sum2(u_of[k]) * h_e)
        # (15-18): the slots fill the cycle
        rows(ca.sum1(theta) * theta_hi + ca.sum1(ca.sum2(Th)) * T_hi - T * T_hi, 0.0, 0.0)
        rate = ca.DM([q.production_rate for q in p.products])
        produced = ca.sum2(Th) * T_hi  # Theta_p
        demand = np.array([q.demand_rate for q in p.products])
        rows((rate * produced - ca.DM(demand) * T * T_hi) / ca.DM(np.maximum(demand * T_hi, 1e-9)), 0.0, np.inf)  # (11)
        prices = ca.DM(p.input_price_vector)
        price = ca.DM([q.price for q in p.products])
        inventory_cost = ca.DM([q.inventory_cost for q in p.products])
        T_h = T * T_hi
        revenue = ca.dot(price * rate, produced)
        input_use = sum(transition_use) + ca.mtimes(u_ss.T, produced)
        spent = ca.dot(prices, input_use)
        inventory = ca.sum1(inventory_cost * (rate - rate * produced / T_h) * produced / 2)
        profit = (revenue - spent) / T_h - inventory
        scale = max(1.0, float(np.max(np.array(price * rate))))
        self._nlp = {"x": v.vector(), "f": -profit / scale, "g": ca.vertcat(*g)}
        self._g_bounds = (np.concatenate(g_lo), np.concatenate(g_hi))
        self._vars = v
        self._objective_scale = scale
        self._layout = {"theta_hi": theta_hi, "T_hi": T_hi, "E": E, "d": d, "x_lo": np.asarray(p.x_min, float),
                        "x_span": x_range, "u_lo": np.asarray(p.u_min, float), "u_span": u_range}

    def size(self) -> dict:
        """Variables, binaries and constraints of the MINLP."""
        discrete = self._vars.discrete()
        return {"variables": len(discrete), "binaries": int(sum(discrete)), "constraints": int(self._g_bounds[0].size)}

    # ------------------------------------------------------------------ solving

    def start_from(self, schedule: Schedule) -> None:
        """Start Bonmin from a schedule (for instance the MILP's): its sequence, times and transitions."""
        p, L = self.problem, self._layout
        names = p.product_names
        start = {b[0]: b[4].copy() for b in self._vars.blocks}
        shapes = {b[0]: b[1].shape for b in self._vars.blocks}
        y = np.zeros(shapes["y"])
        Th = np.zeros(shapes["Theta"])
        theta = np.zeros(shapes["theta"])
        for k, slot in enumerate(schedule.slots):
            y[names.index(slot.product), k] = 1.0
            Th[names.index(slot.product), k] = slot.production_time / L["T_hi"]
            theta[k] = slot.transition_time / L["theta_hi"]
            t = np.linspace(0.0, slot.transition_time, L["E"] * L["d"] + 1)
            grid = slot.grid_times[: slot.end_index + 1]
            states = np.column_stack([np.interp(t, grid,
                                                slot.x[: slot.end_index + 1, j]) for j in range(slot.x.shape[1])])
            start[f"x{k}"] = ((states - L["x_lo"]) / L["x_span"]).T.ravel(order="F")
            mid = (np.arange(L["E"]) + 0.5) * slot.transition_time / L["E"]
            step = np.clip(np.searchsorted(grid, mid, side="right") - 1, 0, max(slot.end_index - 1, 0))
            start[f"u{k}"] = ((slot.u[step] - L["u_lo"]) / L["u_span"]).T.ravel(order="F")
        start["y"], start["Theta"], start["theta"] = y.ravel(order="F"), Th.ravel(order="F"), theta.ravel(order="F")
        start["T"] = np.array([schedule.cycle_time / L["T_hi"]])
        for index, block in enumerate(self._vars.blocks):
            self._vars.blocks[index] = (*block[:4], np.clip(start[block[0]], block[2], block[3]), block[5])

    def solve(self, *, progress=None) -> Schedule:
        """Solve with Bonmin; the best integer solution found as a `Schedule` (raises when there is none).

        `progress`, if given, is called about every half second with ``{"stage": "bonmin",
        "time": seconds}`` from a helper thread while Bonmin works (CasADi releases the GIL).
        """
        s = self.settings
        options = {"discrete": self._vars.discrete(), "print_time": False,
                   "bonmin": {"algorithm": s.algorithm, "time_limit": s.time_limit, "node_limit": s.node_limit,
                              "allowable_fraction_gap": s.mip_gap, "hessian_approximation": "limited-memory",
                              "nlp_failure_behavior": "fathom", "print_level": 5 if s.verbose else 0,
                              "bb_log_level": 1 if s.verbose else 0, "nlp_log_level": 1 if s.verbose else 0,
                              "max_iter": 3000, "tol": 1e-6, "acceptable_tol": 1e-4,
                              "bound_relax_factor": 0.0}}  # an FMU refuses inputs outside its declared range
        solver = ca.nlpsol("original_minlp", "bonmin", self._nlp, options)
        started = time.perf_counter()
        try:
            with native_stdout_silenced(not s.verbose), _ticking(progress, started):  # Bonmin logs every node
                result = solver(x0=self._vars.stacked(4), lbx=self._vars.stacked(2), ubx=self._vars.stacked(3),
                                lbg=self._g_bounds[0], ubg=self._g_bounds[1])
        except RuntimeError as error:  # CasADi raises when an evaluation fails inside Bonmin
            reason = str(error).strip().splitlines()[-1]
            raise SolverFailure(f"Bonmin failed after {time.perf_counter() - started:.1f} s: {reason}") from None
        wall = time.perf_counter() - started
        stats = solver.stats()
        status = stats.get("return_status", "unknown")
        solution = np.asarray(result["x"]).ravel()
        if not stats.get("success", False) and status not in ("SUCCESS", "LIMIT_EXCEEDED", "MINLP_ERROR"):
            raise SolverFailure(f"Bonmin found no integer solution (status {status}) in {wall:.1f} s")
        if not self._feasible(solution):
            raise SolverFailure(f"Bonmin ended without a feasible integer solution (status {status}) in {wall:.1f} s")
        return self._schedule(solution, status, wall, float(result["f"]))

    def _feasible(self, solution: np.ndarray, tolerance: float = 1e-4) -> bool:
        g = np.asarray(ca.Function("g", [self._nlp["x"]], [self._nlp["g"]])(solution)).ravel()
        lo, hi = self._g_bounds
        y = self._vars.values(solution)["y"]
        integral = np.all(np.abs(y - np.round(y)) < 1e-4)
        return bool(np.all(g >= lo - tolerance) and np.all(g <= hi + tolerance) and integral)

    def _schedule(self, solution: np.ndarray, status: str, wall: float, objective: float) -> Schedule:
        p, L = self.problem, self._layout
        values = self._vars.values(solution)
        E, d = L["E"], L["d"]
        T = float(values["T"][0, 0] * L["T_hi"])
        plans, start = [], 0.0
        for k in range(p.n_slots):
            product = int(np.argmax(values["y"][:, k]))
            theta = float(values["theta"][k, 0] * L["theta_hi"])
            production = float(values["Theta"][:, k].sum() * L["T_hi"])
            x = (L["x_lo"][:, None] + L["x_span"][:, None] * values[f"x{k}"][:, ::d]).T
            u = (L["u_lo"][:, None] + L["u_span"][:, None] * values[f"u{k}"]).T
            q = p.products[product]
            plans.append(SlotPlan(product=q.name, start=start, transition_time=theta, production_time=production,
                                  amount=production * q.production_rate, grid_times=np.linspace(0.0, theta, E + 1),
                                  x=np.clip(x, p.x_min, p.x_max), u=np.clip(u, p.u_min, p.u_max), end_index=E))
            start += theta + production
        solver = SolverReport(name=f"Bonmin {self.settings.algorithm} (CasADi {ca.__version__})", status=status,
                              method="original MINLP", objective=-objective * self._objective_scale, solve_time=wall,
                              wall_time=wall, model_size=self.size(), time_limited=status == "LIMIT_EXCEEDED",
                              elements=E, degree=d)
        return Schedule(products=p.product_names, state_names=list(p.state_names), input_names=list(p.input_names),
                        slots=plans, cycle_time=T, economics=cycle_economics(p, plans, T), solver=solver,
                        x_ss={q.name: q.x_ss for q in p.products}, u_ss={q.name: q.u_ss for q in p.products})
