"""What `identify` reports of a PWA model: the fit per equation, stability, and the model's steady states (typed)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from solvers.pwa import PWAModel, stability_report

__all__ = ["EquationFit", "StabilitySummary", "SteadyStateError", "DataSummary", "PredictionSummary", "FitReport",
           "fit_report", "steady_state_errors"]


@dataclass(frozen=True)
class EquationFit:
    """The fit of one right-hand side equation."""

    equation: str
    """The equation's name (``der(x)``)."""
    pieces: int
    """Pieces of the model."""
    rms: float
    """RMS error on the fit's check points."""
    max_abs: float
    """Largest absolute error there."""
    uniform_rms: float | None
    """The RMS error with uniform breakpoints (None: not computed)."""


@dataclass(frozen=True)
class StabilitySummary:
    """The discrete pieces' stability at the control step."""

    sample_time: float
    """h, hours."""
    max_spectral_radius: float
    """The largest spectral radius of any piece's A."""
    unstable_pieces: list[int]
    """Pieces with a spectral radius of 1 or more."""
    pieces_failing_eq54: list[int]
    """Pieces failing the paper's necessary condition (eq. 54)."""


@dataclass(frozen=True)
class SteadyStateError:
    """How far the model's steady state at a product's inputs lies from the product's (:func:`steady_state_errors`)."""

    product: str
    """The product."""
    piece: int
    """The piece holding the product's steady state."""
    error: dict[str, float] | None
    """Per state and quality output, the model's steady state minus the product's (None: the piece's A is singular)."""
    margin: dict[str, float] | None
    """Per variable the grade bounds, its margin (None: no band given)."""
    within: bool | None
    """Whether every bounded error lies within its margin (None without a band or an error)."""


@dataclass(frozen=True)
class DataSummary:
    """The trajectory data a model was fitted to."""

    file: str
    """The data file."""
    runs: int
    """Runs in it."""
    samples: int
    """Derivative samples fitted."""


@dataclass(frozen=True)
class PredictionSummary:
    """Held-out runs predicted by the model from their first states."""

    runs: list[str]
    """The held-out runs."""
    rms: list[float]
    """RMS error per state."""
    steps: int
    """Steps predicted."""
    rms_margins: list[float]
    """RMS error per state, in margins."""
    worst_margins: float
    """The worst error, in margins."""


@dataclass(frozen=True)
class FitReport:
    """What `identify` prints and writes of a model (``to_dict`` for JSON)."""

    equations: list[EquationFit]
    breakpoints: list[list[float]]
    """Per partitioned axis, its breakpoints."""
    partitioned: list[str]
    """The partitioned variables."""
    solver: str | None
    ipopt_status: str | None
    """IPOPT's status of the breakpoint optimization (None: not run)."""
    ipopt_iterations: int | None
    optimized_breakpoints_accepted: bool | None
    wall_time_s: float | None
    """The fit's wall time."""
    continuity_error: float | None
    """The largest jump between neighbouring pieces at a shared vertex."""
    stability: StabilitySummary
    steady_states: list[SteadyStateError]
    method: str
    """``"grid"`` or ``"adaptive"``."""
    structure: list[str] | None
    """The adaptive method's structure lines."""
    stopped: str | None
    """Why refinement stopped."""
    path_defect_margins: float | None
    """The model's steady states along the product paths, in margins of the plant's."""
    source: str
    """``"probes"`` (the FMU) or ``"data"``."""
    prediction: PredictionSummary | None
    data: DataSummary | None
    evaluations: int | None
    """Evaluations of f."""
    peak_rss_mb: float | None

    def to_dict(self) -> dict:
        """The report as JSON-ready data."""
        return dataclasses.asdict(self)


def steady_state_errors(model: PWAModel, products,
                        bands: dict[str, np.ndarray] | None = None) -> list[SteadyStateError]:
    """How far the PWA model's steady state is from each product's, against the product's band.

    For product p with steady state (x_p, u_p) of the plant, the model's steady state at u_p on
    the piece that holds (x_p, u_p) solves A x + B u_p + c = 0 (the piece's affine f); its
    distance from x_p, per state, and what it moves each quality output (through the output map,
    C_p (x - x_p)), is what the MPC's offset-free target and the scheduling MILP's bands must absorb.
    A product whose error exceeds its band (on a state or output its grade bounds) is flagged: the
    steady-state input and the transitions the plan computes there rest on a model that misplaces the
    steady state by more than the band (feedback may still hold the plant in band: check the run's
    realized figures, or refine the partition near it).

    Parameters
    ----------
    model : PWAModel
        The continuous-time right-hand side (``n_states`` set; its ``output_map`` with quality outputs).
    products : sequence
        Items with ``name``, ``x`` and ``u`` (the plant spec's products).
    bands : dict, optional
        Per product name, the margins on the states and then the outputs (inf: not bounded); the scenario's
        ``[scheduling] quality_margin``.
    """
    nx = model.n_states
    names = list(model.input_names[:nx]) + (list(model.output_map.names) if model.output_map else [])
    rows = []
    for a, product in enumerate(products):
        z = np.concatenate([product.x, product.u])
        piece = int(model.locate(z))
        W = model.coefficients[piece]
        A, B, c = W[:, :nx], W[:, nx:-1], W[:, -1]
        try:
            offset = np.linalg.solve(A, -(B @ product.u + c)) - product.x
            if model.output_map is not None:
                offset = np.concatenate([offset, model.output_map.C[a] @ offset])
            error = dict(zip(names, offset.tolist()))
        except np.linalg.LinAlgError:
            error = None
        band = (bands or {}).get(product.name)
        margins = ({n: float(m) for n, m in zip(names, band) if np.isfinite(m)} or None) if band is not None else None
        within = (None if margins is None or error is None
                  else all(abs(error[n]) <= m for n, m in margins.items()))
        rows.append(SteadyStateError(product=product.name, piece=piece, error=error, margin=margins, within=within))
    return rows


def fit_report(model: PWAModel, sample_time: float, products=(), bands: dict[str, np.ndarray] | None = None
               ) -> FitReport:
    """Per state equation: pieces, RMS and maximum error, solver status, wall time; stability per piece;
    with `products`, each one's steady-state error against its band (:func:`steady_state_errors`)."""
    metrics = model.metrics
    uniform = metrics.get("uniform")
    equations = [EquationFit(equation=name, pieces=model.n_pieces, rms=metrics["rms"][o], max_abs=metrics["max_abs"][o],
                             uniform_rms=uniform["rms"][o] if uniform else None)
                 for o, name in enumerate(model.output_names)]
    stability = stability_report(model.discretize(sample_time))
    prediction, data = metrics.get("prediction"), metrics.get("data")
    return FitReport(
        equations=equations, breakpoints=[b.tolist() for b in model.breakpoints],
        partitioned=[model.input_names[d] for d in model.partitioned], solver=metrics.get("solver"),
        ipopt_status=metrics.get("ipopt_status"), ipopt_iterations=metrics.get("ipopt_iterations"),
        optimized_breakpoints_accepted=metrics.get("optimized_breakpoints_accepted"),
        wall_time_s=metrics.get("wall_time_s"), continuity_error=metrics.get("continuity_error"),
        stability=StabilitySummary(sample_time=sample_time,
                                   max_spectral_radius=max(s.spectral_radius for s in stability),
                                   unstable_pieces=[s.piece for s in stability if not s.stable],
                                   pieces_failing_eq54=[s.piece for s in stability if not s.necessary_condition]),
        steady_states=steady_state_errors(model, products, bands), method=model.provenance.get("method", "grid"),
        structure=metrics.get("structure_lines"), stopped=metrics.get("stopped"),
        path_defect_margins=metrics.get("path_defect_margins"), source=model.provenance.get("source", "probes"),
        prediction=PredictionSummary(**prediction) if prediction else None,
        data=DataSummary(**data) if data else None, evaluations=metrics.get("evaluations"),
        peak_rss_mb=metrics.get("peak_rss_mb"))
