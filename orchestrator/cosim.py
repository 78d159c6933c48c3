"""Co-simulation master for the inner loop: the FMU plant, the MPC, disturbances, the recording.

Every sample step h: measure x from the FMU, take the reference of the current campaign step
(a product's steady state), let the controller choose u, step the FMU with it, record.
Disturbances enter through the FMU's inputs: a pulse holds a state-disturbance input at
size / h for one step (the state moves by about `size`), a step changes an input's value from
its time on.  Once the state has reached the current product's band, a deviation above the
threshold is reported as an event (the outer loop will act on it; see issue 6).

Results are per campaign slot (a product may come back): the band is the scenario's quality
margin around the product (``[scheduling] quality_margin``; without one, 1 % of the steady
state and at least 0.001), and a slot's product counts as reached when the plant is in that
band at the slot's end; ``reached_h`` is the time from which it stayed in band to the end.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from plant_models import FmuPlant

from .scenario import Disturbance, Scenario

__all__ = ["TrackResult", "SlotTrack", "track_campaign", "apply_disturbances", "pending_steps", "BAND_FRACTION"]

BAND_FRACTION = 0.01
"""Without a quality margin, the band is 1 % of the steady state (0.001 at least)."""


@dataclass
class SlotTrack:
    """What one campaign slot did."""

    product: str
    """The slot's product."""
    start_h: float
    """Start of the slot."""
    end_h: float
    """End of the slot (earlier when the run was interrupted)."""
    band: list[float]
    """Half-width of the band around the product, per state."""
    reached_h: float | None = None
    """Time from which the plant stayed in band to the slot's end (None: not in band at its end)."""
    in_band_h: float = 0.0
    """Hours of the slot the plant spent in band."""

    @property
    def reached(self) -> bool:
        """The plant was in band when the slot ended."""
        return self.reached_h is not None


@dataclass
class TrackResult:
    """What a tracked campaign did."""

    time_h: np.ndarray
    """Times of the states, t_1 ... t_K."""
    x: np.ndarray
    """States after every step, shape (K, n_x)."""
    u: np.ndarray
    """Inputs applied over every step, shape (K, n_u)."""
    x_ref: np.ndarray
    """References, shape (K, n_x)."""
    pieces: np.ndarray
    """PWA piece of every step."""
    solve_time_s: np.ndarray
    """Controller solver time of every step."""
    events: list[tuple[float, str, str]] = field(default_factory=list)
    """(time h, level, text)."""
    slots: list[SlotTrack] = field(default_factory=list)
    """Per campaign slot, in order."""
    interrupted: bool = False
    """True when Ctrl-C ended the run early (everything up to then is kept)."""
    wall_time_s: float = 0.0
    """Wall time of the loop."""


def product_band(scenario: Scenario, x_ss: np.ndarray) -> np.ndarray:
    """Half-width of a product's band: the quality margin, else 1 % of the steady state (0.001 at least)."""
    if scenario.scheduling is not None and scenario.scheduling.quality_margin:
        return np.array([scenario.scheduling.quality_margin[n] for n in scenario.plant.state_names])
    return np.maximum(BAND_FRACTION * np.abs(x_ss), 1e-3)


def _disturbance_inputs(disturbances: tuple[Disturbance, ...], t: float, h: float, step: int) -> dict[str, float]:
    """Values to set on the FMU's inputs over the step starting at t (only the ones that change)."""
    values = {}
    for d in disturbances:
        if d.kind == "pulse":
            if d.time <= t + 1e-9 < d.time + h:
                values[d.input] = values.get(d.input, 0.0) + d.size / h
            elif d.time + h <= t + 1e-9 < d.time + 2 * h:
                values.setdefault(d.input, 0.0)  # the pulse ends: back to zero
        elif d.kind == "random":
            if d.time <= t + 1e-9 < d.end:
                noise = np.random.default_rng([d.seed, step]).normal(0.0, d.size)  # reproducible per step
                values[d.input] = values.get(d.input, 0.0) + noise / h
            elif d.end <= t + 1e-9 < d.end + h:
                values.setdefault(d.input, 0.0)
    return values


def apply_disturbances(plant: FmuPlant, disturbances: tuple[Disturbance, ...], pending_steps: dict, t: float, h: float,
                       step: int, event) -> None:
    """Set the FMU's disturbance inputs for the step starting at t, reporting each through `event`.

    `pending_steps` (from :func:`pending_steps`) holds the step disturbances not applied yet (emptied as
    they fire).
    """
    for name, value in _disturbance_inputs(disturbances, t, h, step).items():
        plant.set_input(name, value)
    for d in disturbances:
        if d.kind == "pulse" and d.time <= t + 1e-9 < d.time + h:
            event(t, "WARN", f"disturbance on {d.input}: {d.size:+g} over one step")
        elif d.kind == "random" and d.time <= t + 1e-9 < d.time + h:
            event(t, "WARN", f"random disturbance on {d.input}: std {d.size:g} per step until {d.end:g} h (seed {d.seed})")
    for key, d in list(pending_steps.items()):
        if t + 1e-9 >= d.time:
            value = plant.values([d.input])[0] + d.size
            if d.parameter:
                plant.set_parameter(d.input, value)
            else:
                plant.set_input(d.input, value)
            event(t, "WARN", f"step disturbance on {'parameter ' if d.parameter else ''}{d.input}: {d.size:+g}")
            del pending_steps[key]


def pending_steps(scenario: Scenario, plant: FmuPlant) -> dict:
    """The scenario's step disturbances, not applied yet, for :func:`apply_disturbances` (parameters checked
    tunable on the FMU now, before the run)."""
    steps = {}
    for index, d in enumerate(scenario.disturbances):
        if d.kind == "step":
            if d.parameter:
                plant.check_tunable(d.input)
            steps[index] = d
    return steps


def track_campaign(scenario: Scenario, plant: FmuPlant, controller, *, recorder=None) -> TrackResult:
    """Run the inner loop against the FMU along the scenario's campaign.

    Parameters
    ----------
    scenario : Scenario
        Supplies the campaign, disturbances, sample time and threshold.
    plant : FmuPlant
        Initialized at the first campaign product's steady state.
    controller : FastMPC or ExplicitMPC
        Anything with ``control(x, u_prev, x_ref, u_ref) -> (u, info)``.
    recorder : viz.recording.RunRecorder, optional
        Where the run is streamed (a sink: it changes nothing).
    """
    spec, h = scenario.plant, scenario.control.sample_time
    products = [spec.product(step.product) for step in scenario.campaign]
    ends = np.cumsum([step.hours for step in scenario.campaign])
    n_steps = int(round(ends[-1] / h))
    scale = spec.x_max - spec.x_min
    steps = {name: [] for name in ("x", "u", "x_ref", "piece", "solve")}
    result = TrackResult(time_h=np.empty(0), x=np.empty(0), u=np.empty(0), x_ref=np.empty(0), pieces=np.empty(0),
                         solve_time_s=np.empty(0))
    result.slots = [SlotTrack(p.name, float(start), float(end), product_band(scenario, p.x).tolist())
                    for p, start, end in zip(products, np.r_[0.0, ends[:-1]], ends)]
    bands = [np.array(s.band) for s in result.slots]
    feed_steps = pending_steps(scenario, plant)
    x, u = plant.x, products[0].u.copy()
    slot, reached, warned = 0, False, False
    started = time.perf_counter()

    def event(t, level, text):
        result.events.append((t, level, text))
        if recorder is not None:
            recorder.log_event(t, text, level)

    try:
        for k in range(n_steps):
            t = k * h
            while slot < len(products) - 1 and t >= ends[slot] - 1e-9:
                slot, reached, warned = slot + 1, False, False
                event(t, "INFO", f"slot {slot + 1}: reference is now product {products[slot].name}")
            product = products[slot]
            apply_disturbances(plant, scenario.disturbances, feed_steps, t, h, k, event)
            u, info = controller.control(x, u, product.x, product.u)
            x = plant.step(u, h).copy()
            deviation = float(np.max(np.abs(x - product.x) / scale * scale[0]))
            inside = bool(np.all(np.abs(x - product.x) <= bands[slot]))
            record = result.slots[slot]
            record.in_band_h += h if inside else 0.0
            record.reached_h = (record.reached_h if record.reached_h is not None else t + h) if inside else None
            if not reached and inside:
                reached = True
            elif reached and deviation > scenario.control.threshold and not warned:
                warned = True
                event(t + h, "WARN", f"deviation {deviation:.3g} exceeds the threshold "
                                     f"{scenario.control.threshold:g} while making {product.name}")
            for name, value in (("x", x), ("u", u), ("x_ref", product.x), ("piece", info.piece),
                                ("solve", info.solve_time_s)):
                steps[name].append(value)
            if recorder is not None:
                recorder.log_step(k + 1, t + h, x, product.x, u, product.u, piece=info.piece, slot=slot + 1,
                                  product=spec.products.index(product), solve_time_s=info.solve_time_s)
    except KeyboardInterrupt:
        result.interrupted = True
        event(len(steps["x"]) * h, "ERROR", "interrupted")
        result.slots = [s for s in result.slots if s.start_h < len(steps["x"]) * h]
        if result.slots:
            result.slots[-1].end_h = len(steps["x"]) * h
    result.wall_time_s = time.perf_counter() - started
    count = len(steps["x"])
    result.time_h = h * np.arange(1, count + 1)
    result.x, result.u, result.x_ref = (np.array(steps[n]).reshape(count, -1) for n in ("x", "u", "x_ref"))
    result.pieces = np.array(steps["piece"], dtype=int)
    result.solve_time_s = np.array(steps["solve"])
    return result
