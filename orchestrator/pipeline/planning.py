"""The outer loop from a scenario: the scheduling problem's data, its solution, and the plan replayed on the FMU."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from plant_models import FmuPlant
from plant_models.casadi_dynamics import casadi_dynamics
from solvers.pwa import PWAModel
from solvers.scheduling import (IntegratedMINLP, MILPSettings, MINLPSettings, ProductData, QualityBand, Schedule,
                                SchedulingProblem, TransitionGrid, solve_schedule)
from solvers.scheduling.realized import band_arrays

from ..errors import UserError
from ..loops.engine import judged
from ..config.scenario import Scenario

__all__ = ["scheduling_problem", "PlantBounds", "plant_bounds", "milp_settings", "minlp_settings", "plan_cycle",
           "plan_cycle_original", "replay_plan",
           "ReplaySlot", "schedule_table"]


def scheduling_problem(scenario: Scenario, model: PWAModel) -> SchedulingProblem:
    """The integrated problem's data: the plant spec's steady states and bounds, the scenario's economics.

    State and input bounds are the plant spec's, narrowed to the PWA model's domain (the
    model is not valid outside it).
    """
    config = scenario.scheduling
    if config is None:
        raise UserError(f"{scenario.path}: no [scheduling] table (needed by the outer loop)")
    spec = scenario.plant
    economics = scenario.products
    bounds = plant_bounds(spec, model)
    (x_min, x_max), (u_min, u_max) = bounds.x.T, bounds.u.T
    common = config.common_margin(len(spec.states))
    data = tuple(ProductData(name=p.name, x_ss=p.x, u_ss=p.u, **dataclasses.asdict(economics[p.name]),
                             band=None if common is not None else _band(p, config.quality_margin[p.name], model,
                                                                        scenario))
                 for p in spec.products)
    return SchedulingProblem(
        products=data, n_slots=config.slots, state_names=tuple(spec.state_names), input_names=tuple(spec.input_names),
        x_min=x_min, x_max=x_max, u_min=u_min, u_max=u_max, du_max=spec.du_max,
        quality_margin=common if common is not None else np.full(len(spec.states), np.inf),
        output_names=tuple(spec.output_names) if common is None else (),
        grid=TransitionGrid(scenario.control.sample_time, config.transition_steps, config.max_transition_time),
        cycle_time=config.cycle_time,
        cycle_time_bounds=config.cycle_time_bounds,
        input_prices=dict(scenario.input_costs),
        first_product=config.first_product, production_step=scenario.control.sample_time)


def _band(product, margin: np.ndarray, model: PWAModel, scenario: Scenario) -> QualityBand:
    """A product's own band: its margins, and on the quality outputs the output map's piece at the product."""
    nx = len(product.x)
    y_margin = margin[nx:]
    if not len(y_margin):
        return QualityBand(x_margin=margin[:nx])
    output_map = model.output_map
    if output_map is None or list(output_map.names) != scenario.plant.output_names:
        raise UserError(f"{scenario.path}: the PWA model has no output map of {', '.join(scenario.plant.output_names)}"
                        f" (identify it again: --no-cache)")
    piece = int(output_map.piece(product.x))
    return QualityBand(x_margin=margin[:nx], y_target=np.where(np.isfinite(y_margin), product.y, 0.0),
                       y_margin=y_margin, C=output_map.C[piece], y_at_ss=output_map.evaluate(product.x))


@dataclass(frozen=True)
class PlantBounds:
    """The bounds the controllers and the scheduling problem work within (:func:`plant_bounds`)."""

    x: np.ndarray
    """State bounds, shape (n_x, 2): [min, max] per state."""
    u: np.ndarray
    """Input bounds, shape (n_u, 2)."""
    du_max: np.ndarray
    """The largest move of each input per control step (inf: none)."""


def plant_bounds(spec, model: PWAModel) -> PlantBounds:
    """The plant spec's bounds, the state and input boxes narrowed to the PWA model's domain
    (:meth:`PWAModel.within_domain`), for the MPC and the scheduling problem."""
    nx = len(spec.state_names)
    lo, hi = model.within_domain(np.concatenate([spec.x_min, spec.u_min]), np.concatenate([spec.x_max, spec.u_max]))
    return PlantBounds(x=np.column_stack([lo[:nx], hi[:nx]]), u=np.column_stack([lo[nx:], hi[nx:]]),
                       du_max=spec.du_max)


def milp_settings(scenario: Scenario, *, time_limit: float | None = None, gap: float | None = None,
                  threads: int | None = None) -> MILPSettings:
    """HiGHS settings from the scenario, with command-line overrides (None: the scenario's)."""
    milp = scenario.scheduling.milp
    return dataclasses.replace(milp, time_limit=time_limit or milp.time_limit,
                               mip_gap=milp.mip_gap if gap is None else gap,
                               threads=milp.threads if threads is None else threads).check()


def minlp_settings(scenario: Scenario, *, time_limit: float | None = None, gap: float | None = None) -> MINLPSettings:
    """Bonmin settings for the original MINLP (``[scheduling.minlp]``), with command-line overrides."""
    minlp = scenario.scheduling.minlp
    return dataclasses.replace(minlp, time_limit=time_limit or minlp.time_limit,
                               mip_gap=minlp.mip_gap if gap is None else gap).check()


def plan_cycle_original(scenario: Scenario, model: PWAModel, *, settings: MINLPSettings | None = None,
                        progress=None) -> Schedule:
    """Solve the scenario's original integrated MINLP (the plant's own f from its FMU, CasADi + Bonmin).

    `model` only narrows the bounds as for the MILP, so that both solve the same data.
    """
    problem = scheduling_problem(scenario, model)
    rhs, opened = casadi_dynamics(scenario.plant)
    try:
        return IntegratedMINLP(problem, rhs, settings or minlp_settings(scenario)).solve(progress=progress)
    finally:
        opened.tempdir.cleanup()


def plan_cycle(scenario: Scenario, model: PWAModel, *, settings: MILPSettings | None = None, progress=None,
               check=None, problem: SchedulingProblem | None = None, cache_dir: Path | None = None) -> Schedule:
    """Solve the scenario's integrated problem on `model` (see :func:`solvers.scheduling.solve_schedule`).

    `check` (a :class:`~orchestrator.pipeline.plant_check.PlantCheck`) checks the plan on the plant
    before it is accepted; None accepts the model's plan.  `problem`: the scenario's problem on
    `model`, already built (default: :func:`scheduling_problem`).  `cache_dir`: the PWA cache
    folder, whose ``transitions`` folder keeps planned pair tables (None: planned here).
    """
    problem = problem if problem is not None else scheduling_problem(scenario, model)
    return solve_schedule(problem, model, settings or milp_settings(scenario), progress=progress, realize=check,
                          cache_dir=Path(cache_dir) / "transitions" if cache_dir is not None else None)


@dataclass
class ReplaySlot:
    """How the plant followed the plan's inputs open loop through one slot."""

    product: str
    transition_end_state: np.ndarray
    """Plant state at the planned end of the transition."""
    transition_end_excess: np.ndarray
    """How far each state (then each quality output) lies outside the band there (0 inside or free), in its
    unit."""
    production_end_state: np.ndarray
    """Plant state at the end of the slot."""
    production_end_excess: np.ndarray

    def to_dict(self) -> dict:
        """For JSON (``schedule --json``'s ``replay``)."""
        return {"product": self.product, "transition_end_state": self.transition_end_state.tolist(),
                "transition_end_excess": self.transition_end_excess.tolist(),
                "slot_end_state": self.production_end_state.tolist(),
                "slot_end_excess": self.production_end_excess.tolist()}


def replay_plan(schedule: Schedule, plant: FmuPlant, sample_time: float,
                problem: SchedulingProblem) -> list[ReplaySlot]:
    """Apply u_ref open loop on the FMU over one cycle from the last product's steady state.

    The plant is initialized at the steady state of the last slot's product; what each product's grade
    bounds in `problem` (its band on the states and then the quality outputs the FMU computes:
    :func:`~solvers.scheduling.realized.band_arrays`) at each planned transition end and slot end is
    compared with the band, so the PWA model's mismatch is visible (no feedback corrects it here).
    """
    refs = schedule.references(sample_time)
    last = schedule.slots[-1].product
    plant.initialize(x0=schedule.x_ss[last], u0=schedule.u_ss[last])
    bands = dict(zip(problem.product_names, zip(*band_arrays(problem))))
    n = len(next(iter(bands.values()))[0])
    judged_rows = np.empty((len(refs.u_ref), n))
    for j, u in enumerate(refs.u_ref):
        judged_rows[j] = judged(plant, plant.step(u, sample_time), n)
    report = []
    times = refs.time + sample_time  # row j is the plant at t_j + h
    nx = len(schedule.state_names)
    for slot in schedule.slots:
        target, margin = bands[slot.product]
        marks = []
        for t in (slot.start + slot.transition_time, slot.end):
            j = int(np.clip(np.searchsorted(times, t - 1e-9), 0, len(times) - 1))
            marks.append((judged_rows[j, :nx], np.maximum(np.abs(judged_rows[j] - target) - margin, 0.0)))
        report.append(ReplaySlot(slot.product, marks[0][0], marks[0][1], marks[1][0], marks[1][1]))
    return report


def schedule_table(schedule: Schedule, replay: list[ReplaySlot] | None = None) -> str:
    """The schedule in the form of the paper's Tables 3 and 6."""
    solver = schedule.solver
    size = solver.model_size
    econ = schedule.economics
    lines = [
        f"sequence            {'-'.join(schedule.sequence)}",
        f"cycle time (h)      {schedule.cycle_time:.3f}"
        + (f"   (idle {schedule.idle_time:.3f})" if schedule.idle_time > 1e-6 else ""),
        "transition times    " + ", ".join(f"{s.transition_time:.3f}" for s in schedule.slots),
        "production times    " + ", ".join(f"{s.production_time:.3f}" for s in schedule.slots),
        f"revenue ($/h)       {econ.revenue:.2f}",
    ]
    for label, value in econ.costs.items():
        lines.append(f"{label + ' ($/h)':<20}{value:.2f}")
    if econ.inventory:
        lines.append(f"{'inventory ($/h)':<20}{econ.inventory:.2f}")
    lines += [
        f"profit ($/h)        {econ.profit:.2f}",
        (f"gap                 {solver.mip_gap * 100:.2f} % (bound {solver.profit_bound or float('nan'):.2f} $/h)"
         if solver.mip_gap is not None else "gap                 none certified (a local optimum of a nonconvex MINLP)")
        + ("   [time limit: best schedule found]" if solver.time_limited else ""),
        f"solve time (s)      {solver.wall_time:.2f}"
        + (f" (transitions {solver.transition_time:.2f}{', read from the cache' if solver.transition_cache else ''}, "
           f"sequencing {solver.solve_time:.3f})" if solver.transition_time is not None else ""),
        f"model size          {size.get('variables', 0)} variables ({size.get('binaries', 0)} binary), "
        f"{size.get('constraints', 0)} constraints",
    ]
    if replay:
        lines.append("plan replayed open loop on the FMU (distance outside the band):")
        for r in replay:
            lines.append(f"  {r.product}: transition end {np.array2string(r.transition_end_excess, precision=4)}, "
                         f"slot end {np.array2string(r.production_end_excess, precision=4)}")
    return "\n".join(lines)
