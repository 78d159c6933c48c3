"""Identifying the plant's PWA model from its FMU, with a cache keyed by the FMU's hash and the settings."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from plant_models import FmuPlant, default_build_dir
from solvers.errors import SolverInputError
from solvers.pwa import PWAModel, identify, stability_report

from .errors import UserError, one_line
from .scenario import Scenario

__all__ = ["IdentificationResult", "identify_plant", "plant_bounds", "fit_report", "default_cache_dir"]


def default_cache_dir() -> Path:
    """Cached PWA models live beside the built FMUs."""
    return default_build_dir().parent / "pwa"


@dataclass
class IdentificationResult:
    """A plant's PWA model and where it came from."""

    model: PWAModel
    """The continuous-time PWA right-hand side, z = (x, u) -> dx/dt."""
    cached: bool
    """True when it was read from the cache instead of being fitted."""
    cache_file: Path
    """The cache entry."""


def plant_bounds(plant: FmuPlant, box: dict | None = None) -> np.ndarray:
    """Identification box from the plant spec (or the scenario's narrower `box`), checked against the FMU's limits."""
    spec = plant.spec
    bounds = []
    for item in list(spec.states) + list(spec.inputs):
        if box and item.name in box:
            bounds.append(box[item.name])
            continue
        lo, hi = plant.limits(item.name)
        if lo is not None and item.min < lo:
            raise UserError(f"{spec.path}: {item.name}: sample bound min = {item.min:g} is below the FMU's min {lo:g}")
        if hi is not None and item.max > hi:
            raise UserError(f"{spec.path}: {item.name}: sample bound max = {item.max:g} is above the FMU's max {hi:g}")
        bounds.append((item.min, item.max))
    return np.array(bounds)


def _cache_key(plant: FmuPlant, scenario: Scenario, bounds: np.ndarray) -> tuple[str, str]:
    fmu_hash = plant.sha256()
    spec = plant.spec
    settings = {
        "identification": asdict(scenario.identification),
        "bounds": bounds.tolist(),
        "parameters": spec.parameters,
        "feeds": {f.name: f.value for f in spec.feeds},
        "states": spec.state_names,
        "inputs": spec.input_names,
        "format": 1,
    }
    digest = hashlib.sha256((fmu_hash + json.dumps(settings, sort_keys=True)).encode()).hexdigest()[:16]
    return fmu_hash, digest


def identify_plant(scenario: Scenario, plant: FmuPlant, *, cache_dir: Path | None = None,
                   use_cache: bool = True) -> IdentificationResult:
    """Fit (or read from the cache) the PWA model of every state equation of `plant`.

    The right-hand side is sampled from the FMU (Model Exchange derivatives, or short
    responses for a Co-Simulation-only FMU) within the plant spec's bounds; all state
    equations share one grid so that the pieces are common to the whole state vector.
    """
    spec = plant.spec
    config = scenario.identification
    names = spec.state_names + spec.input_names
    bounds = plant_bounds(plant, config.bounds)
    fmu_hash, key = _cache_key(plant, scenario, bounds)
    cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    cache_file = cache_dir / f"{spec.name}_{key}.json"
    if use_cache and cache_file.is_file():
        cached = _cached_model(cache_file, names, bounds)
        if cached is not None:
            return IdentificationResult(model=cached, cached=True, cache_file=cache_file)
    partitioned = [names.index(n) for n in config.cells]
    nx = plant.n_states
    reference = None
    if config.reference:
        reference = bounds.mean(axis=1)
        for name, value in config.reference.items():
            reference[names.index(name)] = value
    model = identify(
        lambda z: plant.derivatives(z[:, :nx], z[:, nx:]),
        bounds,
        [config.cells[names[d]] for d in sorted(partitioned)],
        partitioned=partitioned,
        input_names=names,
        output_names=tuple(f"der({n})" for n in spec.state_names),
        n_states=nx,
        partition=config.partition,
        continuity=config.continuity,
        optimize_breakpoints=config.optimize_breakpoints,
        reference=reference,
    )
    model.provenance.update({"plant": spec.name, "fmu": str(plant.path), "fmu_sha256": fmu_hash,
                             "scenario": scenario.name, "cache_key": key})
    cache_dir.mkdir(parents=True, exist_ok=True)
    model.save(cache_file)
    return IdentificationResult(model=model, cached=False, cache_file=cache_file)


def _cached_model(path: Path, names: list[str], bounds: np.ndarray) -> PWAModel | None:
    """The cached model if it reads back whole and fits this plant; None (with a warning) to fit it again."""
    import sys

    try:
        model = PWAModel.load(path)
        problem = None
        if list(model.input_names) != list(names):
            problem = f"its variables {list(model.input_names)} are not {names}"
        elif not np.allclose(model.bounds, bounds) or not np.all(np.isfinite(model.coefficients)):
            problem = "its bounds or coefficients do not match the plant's"
    except (SolverInputError, ValueError, TypeError, IndexError, KeyError) as error:
        problem = one_line(error)
    if problem is None:
        return model
    print(f"warning: cached PWA model {path} is unusable ({problem}); fitting it again", file=sys.stderr)
    return None


def fit_report(model: PWAModel, sample_time: float) -> dict:
    """Per state equation: pieces, RMS and maximum error, solver status, wall time; stability per piece."""
    metrics = model.metrics
    equations = []
    for o, name in enumerate(model.output_names):
        equations.append({
            "equation": name,
            "pieces": model.n_pieces,
            "rms": metrics["rms"][o],
            "max_abs": metrics["max_abs"][o],
            "uniform_rms": metrics["uniform"]["rms"][o] if metrics.get("uniform") else None,
        })
    stability = stability_report(model.discretize(sample_time))
    unstable = [s.piece for s in stability if not s.stable]
    failing_54 = [s.piece for s in stability if not s.necessary_condition]
    return {
        "equations": equations,
        "breakpoints": [b.tolist() for b in model.breakpoints],
        "partitioned": [model.input_names[d] for d in model.partitioned],
        "solver": metrics.get("solver"),
        "ipopt_status": metrics.get("ipopt_status"),
        "ipopt_iterations": metrics.get("ipopt_iterations"),
        "optimized_breakpoints_accepted": metrics.get("optimized_breakpoints_accepted"),
        "wall_time_s": metrics.get("wall_time_s"),
        "continuity_error": metrics.get("continuity_error"),
        "stability": {
            "sample_time": sample_time,
            "max_spectral_radius": max(s.spectral_radius for s in stability),
            "unstable_pieces": unstable,
            "pieces_failing_eq54": failing_54,
        },
    }
