"""Identifying the plant's PWA model from its FMU, with a cache keyed by the FMU's hash and the settings."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from plant_models import FmuPlant, work_dir
from solvers.errors import SolverInputError
from solvers.pwa import OutputMap, PWAModel, identify, identify_adaptive
from solvers.pwa.adaptive import ALGORITHM_VERSION, identify_from_data

from ..errors import UserError, one_line
from .experiment import read_runs
from .probes import PlantDerivatives
from ..config.scenario import Scenario

__all__ = ["IdentificationResult", "identify_plant", "with_trajectory_data", "identification_box", "operating_box",
           "default_cache_dir", "check_probes", "grade_rows"]


def default_cache_dir() -> Path:
    """The PWA models' cache when none is given: ``pwa`` in the project's work folder (``build/pwa`` in a checkout;
    the command line reads ``$ORCHESTRATOR_PWA_CACHE`` and ``--cache-dir`` and passes the folder on)."""
    return work_dir() / "pwa"


@dataclass
class IdentificationResult:
    """A plant's PWA model and where it came from."""

    model: PWAModel
    """The continuous-time PWA right-hand side, z = (x, u) -> dx/dt."""
    cached: bool
    """True when it was read from the cache instead of being fitted."""
    cache_file: Path
    """The cache entry."""


def identification_box(plant: FmuPlant, box: dict | None = None) -> np.ndarray:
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
    identification = {k: v for k, v in asdict(scenario.identification).items() if k not in ("max_pieces", "workers")}
    if identification.get("data") is not None:  # the file's content, not its place
        identification["data"] = hashlib.sha256(Path(identification["data"]).read_bytes()).hexdigest()
    elif "data" in identification:
        del identification["data"]
    settings = {
        "identification": identification,
        "bounds": bounds.tolist(),
        "parameters": spec.parameters,
        "feeds": {f.name: f.value for f in spec.feeds},
        "states": spec.state_names,
        "inputs": spec.input_names,
        "format": 1,
    }
    if scenario.identification.method == "adaptive":  # the fit is anchored at the products and aims at the grades
        settings["adaptive_version"] = ALGORITHM_VERSION
        settings["products"] = [[p.name, p.x.tolist(), p.u.tolist()] for p in spec.products]
        settings["grades"] = {name: margin.tolist() for name, margin in _bands(scenario).items()}
    if spec.outputs:
        settings["outputs"] = spec.output_names
    starts = {s.name: s.start_parameter for s in spec.states if s.start_parameter}
    if starts:  # only then, so that the built-in plants' cache keys stay as they were
        settings["start_parameters"] = starts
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
    bounds = identification_box(plant, config.bounds)
    if config.method == "adaptive" and not config.bounds:
        bounds = operating_box(spec, bounds, config.operating_box)
    fmu_hash, key = _cache_key(plant, scenario, bounds)
    cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    cache_file = cache_dir / f"{spec.name}_{key}.json"
    if use_cache and cache_file.is_file():
        cached = _cached_model(cache_file, names, bounds)
        if cached is not None:
            return IdentificationResult(model=cached, cached=True, cache_file=cache_file)
    nx = plant.n_states
    output_map = _output_map(plant)
    grades = grade_rows(scenario, spec, output_map)
    if config.data is not None:
        model = _identify_from_data(config, spec, bounds, _margins(scenario, spec), grades)
        return _store(model, plant, scenario, fmu_hash, key, cache_dir, cache_file, output_map)
    if not plant.can_evaluate_derivatives:
        check_probes(plant, bounds)
    if config.method == "adaptive":
        with PlantDerivatives(plant, workers=config.workers) as f:
            model = identify_adaptive(f, bounds, anchors=_product_points(spec),
                                      state_tolerance=_margins(scenario, spec), grades=grades,
                                      input_names=names, output_names=_equation_names(spec), n_states=nx,
                                      settings=config.adaptive, anchor_names=[p.name for p in spec.products])
            model.metrics["probe_workers"] = f.workers if f.pool is not None else 1
        return _store(model, plant, scenario, fmu_hash, key, cache_dir, cache_file, output_map)
    partitioned = [names.index(n) for n in config.cells]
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
        output_names=_equation_names(spec),
        n_states=nx,
        reference=reference,
        settings=config.settings,
    )
    return _store(model, plant, scenario, fmu_hash, key, cache_dir, cache_file, output_map)


def _output_map(plant: FmuPlant) -> OutputMap | None:
    """The quality outputs' affine pieces around the products, from the FMU (None without outputs)."""
    spec = plant.spec
    if not spec.outputs:
        return None
    nx = len(spec.states)
    return OutputMap.at_points(spec.output_names, lambda z: plant.output_values(z[:, :nx], z[:, nx:]),
                               _product_points(spec), spec.x_max - spec.x_min)


def grade_rows(scenario: Scenario, spec, output_map: OutputMap | None) -> np.ndarray | None:
    """Per product, the rows G_p that define its grade: a state error e is in band when max |G_p e| <= 1 (a state
    margin m_i gives e_i / m_i, an output margin m_j the row C_p,j / m_j of the output map); None when the grades
    are the same box on every state for every product (then the margins per state say it all) or there are none."""
    bands = _bands(scenario)
    if not bands or _margins(scenario, spec) is not None:
        return None
    nx = len(spec.states)
    rows = []
    for a, product in enumerate(spec.products):
        margin = bands[product.name]
        weights = np.where(np.isfinite(margin), 1.0 / margin, 0.0)
        output = output_map.C[a] if output_map is not None else np.zeros((0, nx))
        rows.append(np.vstack([np.diag(weights[:nx]), output * weights[nx:, None]]))
    return np.array(rows)


def _store(model, plant, scenario, fmu_hash, key, cache_dir, cache_file, output_map) -> IdentificationResult:
    model.output_map = output_map
    model.provenance.update({"plant": plant.spec.name, "fmu": str(plant.path), "fmu_sha256": fmu_hash,
                             "scenario": scenario.name, "cache_key": key})
    cache_dir.mkdir(parents=True, exist_ok=True)
    model.save(cache_file)
    return IdentificationResult(model=model, cached=False, cache_file=cache_file)


def with_trajectory_data(scenario: Scenario, path: Path) -> Scenario:
    """The scenario identified from the runs in `path` (``identify --from-data``) instead of probes."""
    import dataclasses

    path = Path(path)
    if not path.is_file():
        raise UserError(f"--from-data: no trajectory file {path}")
    if scenario.identification.method != "adaptive":
        raise UserError(f"--from-data: scenario {scenario.name} identifies on a grid (cells); data feeds the "
                        "adaptive method: remove [identification] cells")
    return dataclasses.replace(scenario, identification=dataclasses.replace(scenario.identification, data=path))


def _identify_from_data(config, spec, bounds: np.ndarray, margins, grades) -> PWAModel:
    """The adaptive model from the runs of `config.data`; the last run (of two or more) held out and predicted."""
    runs = read_runs(config.data, spec.state_names, spec.input_names)
    fitted, held_out = (runs[:-1], runs[-1:]) if len(runs) > 1 else (runs, [])
    names = spec.state_names + spec.input_names
    try:
        model = identify_from_data(fitted, bounds, anchors=_product_points(spec), state_tolerance=margins,
                                   grades=grades, input_names=names, output_names=_equation_names(spec),
                                   n_states=len(spec.state_names), settings=config.adaptive, validation=held_out,
                                   anchor_names=[p.name for p in spec.products])
    except SolverInputError as error:
        raise UserError(f"{config.data}: {one_line(error)}") from None
    model.metrics["data"] = {"file": str(config.data), "runs": len(runs), "samples": model.metrics["samples"]}
    return model


def _product_points(spec) -> np.ndarray:
    """z = (x, u) of every product of the spec, one row each."""
    return np.array([np.concatenate([p.x, p.u]) for p in spec.products])


def _equation_names(spec) -> tuple[str, ...]:
    return tuple(f"der({n})" for n in spec.state_names)


def _bands(scenario: Scenario) -> dict[str, np.ndarray]:
    """Every product's band (``[scheduling] quality_margin``: states, then outputs), {} without a [scheduling]."""
    return scenario.scheduling.quality_margin if scenario.scheduling else {}


def _margins(scenario: Scenario, spec) -> np.ndarray | None:
    """The quality margin per state in the paper's form (:meth:`SchedulingConfig.common_margin`), else None."""
    return scenario.scheduling.common_margin(len(spec.states)) if scenario.scheduling else None


def operating_box(spec, bounds: np.ndarray, widen: float) -> np.ndarray:
    """The products' bounding box over (x, u), widened by `widen` times its span on each side (at
    least 5 % of the spec's range), within the spec's `bounds`: where the plan and the MPC run."""
    points = _product_points(spec)
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = np.maximum(widen * (hi - lo), 0.05 * (bounds[:, 1] - bounds[:, 0]))
    return np.column_stack([np.maximum(lo - pad, bounds[:, 0]), np.minimum(hi + pad, bounds[:, 1])])


#: Where in the sampling box the probes are checked (fractions of each range, on the diagonal).
PROBE_CHECK_POINTS = (0.3, 0.5, 0.7)
#: Simulated step of the check, in multiples of the probe's response step.
PROBE_CHECK_STEP = 10.0


def check_probes(plant: FmuPlant, bounds: np.ndarray, *, response_step: float = 1e-5) -> None:
    """Check a Co-Simulation-only FMU's probed derivatives against a fresh simulation.

    A probe re-initializes an instance at (x, u) and takes one short step (see
    :meth:`FmuPlant.derivatives`). The independent estimate starts a new instance at (x, u)
    (:meth:`FmuPlant.response`) and simulates two consecutive steps of ``PROBE_CHECK_STEP / 2``
    response steps, combined as 2 D(H/2) - D(H). Both are f to O(h^2); an FMU whose short-step
    response is not its dynamics (a minimum internal step, an event at start, states it resets)
    makes them differ.

    Raises
    ------
    UserError
        Naming the state, the point and both values, when they differ by more than 0.1 % of
        the larger plus 1e-6 of the state's range per hour.
    """
    spec, nx = plant.spec, plant.n_states
    span = bounds[:nx, 1] - bounds[:nx, 0]
    step = PROBE_CHECK_STEP * response_step
    for fraction in PROBE_CHECK_POINTS:
        z = bounds[:, 0] + fraction * (bounds[:, 1] - bounds[:, 0])
        x, u = z[:nx], z[nx:]
        probed = plant.derivatives(x, u, response_step=response_step)
        half, whole = plant.response(x, u, [step / 2, step / 2])
        simulated = 2 * (half - x) / (step / 2) - (whole - x) / step
        wrong = np.flatnonzero(np.abs(probed - simulated) > 1e-3 * np.maximum(np.abs(probed), np.abs(simulated))
                               + 1e-6 * span)
        if wrong.size:
            i = wrong[0]
            raise UserError(f"{plant.path.name}: probed d{spec.state_names[i]}/dt = {probed[i]:.6g} at "
                            f"{dict(zip(spec.state_names + spec.input_names, np.round(z, 6).tolist()))}, a fresh "
                            f"simulation gives {simulated[i]:.6g}: the FMU's response to a short step is not its "
                            "dynamics (a minimum internal step, an event at the start?); identification stopped")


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


