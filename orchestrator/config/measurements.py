"""The plant's instruments (``[measurements]`` of a scenario): what the loop measures, how often, how late, how noisy.

Without the table the loop reads the FMU's whole state, exactly, every step (state feedback: the
paper's cases).  With it, the listed states are measured::

    [measurements]
    seed = 1                      # the noise's seed
    [measurements.T_l]
    noise = 0.2                   # standard deviation, the state's unit (default 0: exact)
    [measurements.C_b]            # an analyzer
    period = 0.2                  # h between samples (default: every control step)
    dead_time = 0.4               # h from a sample to its result (default 0)
    noise = 0.01

and the controller, the triggers and the re-plans work from the estimate of a Kalman filter
(:mod:`solvers.estimation`); only the judge reads the plant's true state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from plant_models import PlantSpec, SpecError, SpecTable

__all__ = ["Instrument", "MeasurementSettings", "read_measurements", "DISTURBANCE_MODELS"]

#: ``[measurements] disturbance_model``: integrating disturbances on the measured states (offset-free), or none.
DISTURBANCE_MODELS = ("states", "none")


@dataclass(frozen=True)
class Instrument:
    """One measured state or quality output."""

    name: str
    """The state or quality output it measures."""
    period: float
    """Hours between two samples (a whole number of control steps)."""
    noise: float = 0.0
    """Standard deviation of its noise (the state's unit); 0: exact."""
    dead_time: float = 0.0
    """Hours from taking a sample to its result (a whole number of control steps)."""

    def steps(self, sample_time: float) -> tuple[int, int]:
        """(period, dead time) in control steps."""
        return round(self.period / sample_time), round(self.dead_time / sample_time)


@dataclass(frozen=True)
class MeasurementSettings:
    """What the loop measures (``[measurements]``) and the estimator's settings."""

    instruments: tuple[Instrument, ...] = ()
    """The measured states and quality outputs; empty: the whole state, exactly, every step (state feedback)."""
    seed: int = 0
    """Seed of the measurement noise (instrument j's samples are drawn from the generator seeded (seed, j))."""
    disturbance_model: str = "states"
    """``"states"``: an integrating disturbance on every measured state's equation (offset-free estimation);
    ``"none"``: the filter on the model alone."""
    disturbance_time: float | None = None
    """Hours the disturbance estimate takes to settle after an upset (about its time constant): sizes the
    disturbances' random walk (shorter: faster and noisier), every instrument's.  None: per instrument, as fast as its
    period and its noise against the grades' bands allow (:func:`orchestrator.loops.observer.disturbance_times`)."""
    process_noise: tuple[float, ...] | None = None
    """Standard deviation per state of the model's error over one step (default: the identification's
    derivative error on held-out points times the step)."""

    @property
    def state_feedback(self) -> bool:
        """True without instruments: the controller reads the plant's state."""
        return not self.instruments


def read_measurements(table: SpecTable, plant: PlantSpec, sample_time: float) -> MeasurementSettings:
    """``[measurements]`` checked: every error names the field and what was expected."""
    names = plant.state_names
    instruments = []
    settings_keys = ("seed", "disturbance_model", "disturbance_time", "process_noise")
    for name in [key for key in table.data if key not in settings_keys]:
        if name not in names and name not in plant.output_names:
            outputs = f"; quality outputs: {', '.join(plant.output_names)}" if plant.output_names else ""
            raise SpecError(f"{table.where}.{name}: not a state or quality output of plant {plant.name} (states: "
                            f"{', '.join(names)}{outputs})")
        instruments.append(_instrument(table.table(name), name, sample_time))
    model = table.string("disturbance_model", "states")
    if model not in DISTURBANCE_MODELS:
        raise SpecError(f"{table.where}.disturbance_model: expected one of {', '.join(DISTURBANCE_MODELS)}, got "
                        f"{model!r}")
    settings = MeasurementSettings(instruments=tuple(instruments), seed=table.integer("seed", 0, minimum=0),
                                   disturbance_model=model,
                                   disturbance_time=table.number("disturbance_time", positive=True))
    if "process_noise" in table.data:
        noise = table.numbers_by_name("process_noise")
        for key, value in noise.items():
            if key not in names or value < 0:
                raise SpecError(f"{table.where}.process_noise.{key}: expected a state of {plant.name} and a number "
                                f">= 0, got {key} = {value}")
        missing = [n for n in names if n not in noise]
        if missing:
            raise SpecError(f"{table.where}.process_noise: missing {', '.join(missing)} (give every state)")
        settings = MeasurementSettings(**{**settings.__dict__, "process_noise": tuple(noise[n] for n in names)})
    table.finish()
    return settings


def _instrument(table: SpecTable, name: str, sample_time: float) -> Instrument:
    period = table.number("period", sample_time, positive=True)
    dead_time = table.number("dead_time", 0.0, nonnegative=True)
    for key, value in (("period", period), ("dead_time", dead_time)):
        steps = value / sample_time
        if abs(steps - round(steps)) > 1e-6 * max(1.0, steps):
            raise SpecError(f"{table.where}.{key}: {value:g} h is not a whole number of control steps "
                            f"(sample_time {sample_time:g} h: {math.floor(steps) * sample_time:g} or "
                            f"{math.ceil(steps) * sample_time:g} h)")
    instrument = Instrument(name=name, period=period, noise=table.number("noise", 0.0, nonnegative=True),
                            dead_time=dead_time)
    table.finish()
    return instrument
