"""The outer loop's answer: sequence, times, economics and the reference trajectories."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from .report import CycleEconomics, SolverReport

__all__ = ["SlotPlan", "Schedule", "References", "transition_reference", "rate_limited"]


@dataclass
class SlotPlan:
    """One slot s of the cycle."""

    product: str
    """Product made in the slot."""
    start: float
    """t_s^s: start of the slot (its transition), h from the start of the cycle (eqs. 15-17)."""
    transition_time: float
    """theta_s: from the previous product's steady state into this product's quality band (eq. 30)."""
    production_time: float
    """Theta_s: time spent producing (eq. 14)."""
    amount: float
    """G_p Theta_s: amount made."""
    grid_times: np.ndarray
    """t_k of the transition grid, k = 0..K (relative to `start`)."""
    x: np.ndarray
    """Planned states on the transition grid, shape (K + 1, n_x)."""
    u: np.ndarray
    """Planned inputs on the transition grid, shape (K, n_u) (u[k] held on [t_k, t_k+1))."""
    end_index: int
    """k at which the planned trajectory ends (on the model, theta_s = t_k; a plant-checked
    transition can last longer: the reference then holds the product's steady state)."""
    transition_use: np.ndarray | None = None
    """Integral of every input over the transition (None: from `u` on the grid)."""

    @property
    def reference_end(self) -> float:
        """When the planned trajectory ends (h from `start`); `transition_time` may differ."""
        return float(self.grid_times[self.end_index])

    @property
    def end(self) -> float:
        """t_s^e: end of the slot (eq. 16)."""
        return self.start + self.transition_time + self.production_time


@dataclass
class References:
    """x_ref(t), u_ref(t) for a whole cycle on the control sample grid."""

    time: np.ndarray
    """t_j = j h, j = 0..n-1 (h from the cycle start)."""
    x_ref: np.ndarray
    """Shape (n, n_x)."""
    u_ref: np.ndarray
    """Shape (n, n_u)."""
    slot: np.ndarray
    """Slot index active at t_j."""
    producing: np.ndarray
    """True where the slot's transition has ended (production), False during the transition."""


@dataclass
class Schedule:
    """A solved integrated problem (a MILP's or the MINLP comparator's)."""

    products: list[str]
    """All products, in the problem's order."""
    state_names: list[str]
    input_names: list[str]
    slots: list[SlotPlan]
    """The slots in order; slot 1 starts at t = 0 from the last slot's product (cyclic)."""
    cycle_time: float
    """T_c (h)."""
    economics: CycleEconomics | None
    """Per hour of cycle: revenue, each cost category, inventory, profit (None: a pair MILP's
    one-slot schedule, which has no cycle economics)."""
    solver: SolverReport
    """Solver name, status, MIP gap, objective bound, times, model size."""
    x_ss: dict = field(default_factory=dict)
    """Product name -> steady state (for the references' production phases)."""
    u_ss: dict = field(default_factory=dict)
    transitions: dict = field(default_factory=dict, repr=False)
    """(from, to) product names -> the planned transition (decomposition only; reused by re-plans)."""
    du_max: np.ndarray | None = None
    """Largest input move per control step: the references' inputs are held to it (None: not)."""
    checked_x: np.ndarray | None = field(default=None, repr=False)
    """The plant's states after every control step of the plan as the plant check replayed it closed loop,
    shape (steps, n_x) on the grid of :meth:`references` (None: not replayed)."""
    checked_made: dict | None = None
    """Product name -> the amount the plant check's replay made in the product's band during the plan's production
    of it (None: not replayed)."""

    @property
    def sequence(self) -> list[str]:
        return [slot.product for slot in self.slots]

    @property
    def profit(self) -> float:
        """Profit per unit time (eq. 39)."""
        return self.economics.profit

    @property
    def idle_time(self) -> float:
        """T_c minus the end of the last slot (eq. 18 allows slack)."""
        return self.cycle_time - self.slots[-1].end

    def references(self, sample_time: float) -> References:
        """x_ref, u_ref on the grid j h over one cycle.

        Each slot's reference is :func:`transition_reference` of its planned transition, then
        the product's steady state; a step is production from the slot's `transition_time`
        on.  Idle time at the end of the cycle holds the last product.  With `du_max`, the
        inputs are held to the move bound (:func:`rate_limited`).
        """
        n = int(round(self.cycle_time / sample_time))
        t = np.arange(n) * sample_time
        x_ref = np.empty((n, len(self.state_names)))
        u_ref = np.empty((n, len(self.input_names)))
        starts = np.array([plan.start for plan in self.slots])
        slot_index = np.clip(np.searchsorted(starts, t + 1e-9, side="right") - 1, 0, len(self.slots) - 1)
        local = t - starts[slot_index]
        producing = np.ones(n, dtype=bool)
        for s, plan in enumerate(self.slots):
            mine = np.flatnonzero(slot_index == s)
            x_ref[mine], u_ref[mine] = transition_reference(plan.grid_times, plan.x, plan.u, plan.end_index,
                                                            self.x_ss[plan.product], self.u_ss[plan.product],
                                                            local[mine], sample_time)
            producing[mine] = local[mine] >= plan.transition_time - 1e-9
        if self.du_max is not None:
            u_ref = rate_limited(u_ref, self.du_max)
        return References(time=t, x_ref=x_ref, u_ref=u_ref, slot=slot_index, producing=producing)

    def to_markdown(self, title: str) -> str:
        """The schedule as a Markdown table under `title` (the recording's schedule document)."""
        rows = ["| slot | product | start (h) | transition (h) | production (h) | amount |",
                "|---|---|---|---|---|---|"]
        for s, slot in enumerate(self.slots):
            rows.append(f"| {s + 1} | {slot.product} | {slot.start:.3f} | {slot.transition_time:.3f} | "
                        f"{slot.production_time:.3f} | {slot.amount:.4g} |")
        return (f"## {title}\n\nsequence {'-'.join(self.sequence)}, profit {self.economics.profit:.2f} $/h, "
                f"gap {self.solver.mip_gap * 100:.2f} %\n\n" + "\n".join(rows))

    def to_dict(self, sample_time: float | None = None) -> dict:
        """JSON-ready form; with `sample_time`, the references on that grid are included."""
        data = {
            "format": "schedule/1",
            "products": self.products,
            "states": self.state_names,
            "inputs": self.input_names,
            "sequence": self.sequence,
            "cycle_time": self.cycle_time,
            "idle_time": self.idle_time,
            "slots": [{
                "product": p.product, "start": p.start, "transition_time": p.transition_time,
                "production_time": p.production_time, "end": p.end, "amount": p.amount,
                "transition": {"t": p.grid_times[: p.end_index + 1].tolist(), "x": p.x[: p.end_index + 1].tolist(),
                               "u": p.u[: max(p.end_index, 1)].tolist()},
            } for p in self.slots],
            "economics": self.economics.to_dict() if self.economics is not None else None,
            "solver": self.solver.to_dict(),
        }
        if sample_time is not None:
            refs = self.references(sample_time)
            data["references"] = {"h": sample_time, "t": refs.time.tolist(), "x_ref": refs.x_ref.tolist(),
                                  "u_ref": refs.u_ref.tolist(), "slot": refs.slot.tolist(),
                                  "producing": refs.producing.tolist()}
        return data

    def to_json(self, sample_time: float | None = None) -> str:
        return json.dumps(self.to_dict(sample_time), indent=1)


def transition_reference(grid_times, x, u, end_index: int, x_target, u_target, local, sample_time: float):
    """x_ref and u_ref of one slot at the times `local` (h from the slot's start).

    Until the planned trajectory ends (``grid_times[end_index]``) the states are interpolated
    linearly between the grid points, and the inputs linearly between the centres of the grid
    steps, sampled at the centre of every control step [t, t + h): on the geometric grid the
    move bound between steps k - 1 and k is du_max (h_k-1 + h_k) / (2 h_0) (eq. 26), so this
    ramp keeps every control step's move within du_max.  Afterwards both are the target's
    steady state.
    """
    local = np.asarray(local, float)
    x_ref = np.tile(np.asarray(x_target, float), (len(local), 1))
    u_ref = np.tile(np.asarray(u_target, float), (len(local), 1))
    if end_index < 1:
        return x_ref, u_ref
    times = np.asarray(grid_times, float)[: end_index + 1]
    moving = local < times[-1] - 1e-9
    centres = 0.5 * (times[:-1] + times[1:])
    for j in range(x_ref.shape[1]):
        x_ref[moving, j] = np.interp(local[moving], times, x[: end_index + 1, j])
    for i in range(u_ref.shape[1]):
        u_ref[moving, i] = np.interp(local[moving] + 0.5 * sample_time, centres, u[:end_index, i])
    return x_ref, u_ref


def rate_limited(u, du_max) -> np.ndarray:
    """u with every move u[j] - u[j-1] clipped to +-du_max (a forward pass from u[0])."""
    u = np.array(u, float)
    du = np.asarray(du_max, float)
    for j in range(1, len(u)):
        u[j] = np.clip(u[j], u[j - 1] - du, u[j - 1] + du)
    return u
