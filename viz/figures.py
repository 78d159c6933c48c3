"""Static figures (matplotlib, no display needed), written atomically."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["plot_pwa_fit", "plot_cubic_fit", "plot_run", "plot_transition", "plot_sweep_profit", "plot_predictions",
           "save_figure"]


def save_figure(figure, path: str | Path) -> None:
    """Save a matplotlib figure as PNG through a temporary file renamed into place."""
    path = Path(path)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".png")
    os.close(handle)
    try:
        figure.savefig(temporary, dpi=120, bbox_inches="tight")
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(temporary, 0o666 & ~mask)  # mkstemp creates 0600 files
        os.replace(temporary, path)
    finally:
        Path(temporary).unlink(missing_ok=True)


def plot_pwa_fit(model, f, path: str | Path, *, title: str = "", units: dict[str, str] | None = None) -> None:
    """The original function and its PWA approximation (paper Fig. 7).

    Two partitioned inputs: the original as a coloured surface, the PWA as a wire grid on
    its breakpoints, one panel per output.  Otherwise: each output along the first
    partitioned input, the other inputs at the model's reference point.

    Parameters
    ----------
    model : PWAModel
        The fitted model.
    f : callable
        The original function, (m, n) -> (m, p).
    path : path
        PNG file to write.
    title : str
        Figure title.
    units : dict, optional
        Variable name -> unit, shown on the axes (``PlantSpec.units()``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = model.n_outputs
    surface = len(model.partitioned) == 2 and model.n_inputs == 2
    figure = plt.figure(figsize=(6 * p, 5))
    units = units or {}

    def label(name):
        return f"{name} ({units[name]})" if name in units else name

    names = model.input_names or tuple(f"z{d}" for d in range(model.n_inputs))
    outputs = model.output_names or tuple(f"f{o}" for o in range(p))
    for o in range(p):
        if surface:
            axis = figure.add_subplot(1, p, o + 1, projection="3d")
            _surface_panel(axis, model, f, o)
            axis.set_xlabel(label(names[0]))
            axis.set_ylabel(label(names[1]))
            axis.set_zlabel(label(outputs[o]))
        else:
            axis = figure.add_subplot(1, p, o + 1)
            _slice_panel(axis, model, f, o)
            axis.set_xlabel(label(names[model.partitioned[0]]))
            axis.set_ylabel(label(outputs[o]))
            held = [f"{names[d]} = {model.reference[d]:.4g}" + (f" {units[names[d]]}" if names[d] in units else "")
                    for d in range(model.n_inputs) if d != model.partitioned[0]]
            axis.legend(title=("at " + ", ".join(held)) if held else None)
        axis.set_title(f"{outputs[o]}: RMS error {model.metrics.get('rms', [np.nan] * p)[o]:.3g}")
    if title:
        figure.suptitle(title)
    save_figure(figure, path)
    plt.close(figure)


def _surface_panel(axis, model, f, o):
    lo, hi = model.bounds[:, 0], model.bounds[:, 1]
    x, y = np.meshgrid(np.linspace(lo[0], hi[0], 60), np.linspace(lo[1], hi[1], 60))
    points = np.column_stack([x.ravel(), y.ravel()])
    original = np.asarray(f(points), float).reshape(len(points), -1)[:, o].reshape(x.shape)
    axis.plot_surface(x, y, original, cmap="viridis", alpha=0.75, linewidth=0, label="original")
    bx, by = np.meshgrid(*model.breakpoints)
    grid_points = np.column_stack([bx.ravel(), by.ravel()])
    pwa = model.evaluate(grid_points)[:, o].reshape(bx.shape)
    axis.plot_wireframe(bx, by, pwa, color="k", linewidth=0.8, label="PWA")


def _slice_panel(axis, model, f, o):
    d = model.partitioned[0]
    line = np.linspace(model.bounds[d, 0], model.bounds[d, 1], 400)
    points = np.tile(model.reference, (len(line), 1))
    points[:, d] = line
    original = np.asarray(f(points), float).reshape(len(points), -1)[:, o]
    axis.plot(line, original, label="original")
    axis.plot(line, model.evaluate(points)[:, o], "--", label="PWA")
    for b in model.breakpoints[0][1:-1]:
        axis.axvline(b, color="0.7", linewidth=0.8)


def _pyplot():
    """matplotlib's pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_cubic_fit(model, path: str | Path) -> None:
    """Fig. 2: x^3 on [-2, 2] and its continuous PWA approximation, the inner breakpoints marked."""
    plt = _pyplot()
    x = np.linspace(-2, 2, 401)
    figure, axis = plt.subplots(figsize=(6, 4))
    axis.plot(x, x**3, label="f(x) = x^3")
    axis.plot(x, model.evaluate(x[:, None])[:, 0], "--", label="continuous PWA, 3 pieces")
    for b in model.breakpoints[0][1:-1]:
        axis.axvline(b, color="grey", lw=0.6)
    axis.set_xlabel("x")
    axis.set_ylabel("f(x)")
    axis.set_title("Fig. 2: PWA approximation of a cubic (breakpoints optimized)")
    axis.legend()
    save_figure(figure, path)
    plt.close(figure)


def plot_run(result, spec, path: str | Path, title: str, hours: float) -> None:
    """A run's states against their references and its inputs over the first `hours`, its warnings and
    re-plans as red lines (Figs. 10-12)."""
    plt = _pyplot()
    n = int(np.searchsorted(result.time_h, hours))
    rows = len(spec.state_names) + len(spec.input_names)
    figure, axes = plt.subplots(rows, 1, figsize=(7, 2.2 * rows), sharex=True)
    for j, state in enumerate(spec.states):
        axes[j].plot(result.time_h[:n], result.x[:n, j], label=f"{state.name} (plant)")
        axes[j].plot(result.time_h[:n], result.x_ref[:n, j], "--", label=f"{state.name} reference")
        axes[j].set_ylabel(f"{state.name} ({state.unit})" if state.unit else state.name)
        axes[j].legend(loc="best", fontsize=8)
    for i, item in enumerate(spec.inputs):
        axis = axes[len(spec.state_names) + i]
        axis.step(result.time_h[:n], result.u[:n, i], where="pre", label=f"{item.name} (MPC)")
        axis.set_ylabel(f"{item.name} ({item.unit})" if item.unit else item.name)
        axis.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time (h)")
    axes[0].set_title(title)
    for event in result.events:
        if event.time <= hours and event.level != "INFO":
            for axis in axes:
                axis.axvline(event.time, color="red", lw=0.6)
    save_figure(figure, path)
    plt.close(figure)


def plot_transition(run, spec, path: str | Path, title: str) -> None:
    """One closed-loop transition: states and inputs against the target steady state (Figs. 8-9, 14-15)."""
    plt = _pyplot()
    n_states = len(spec.states)
    n = min(len(run.u), max(25, 4 * run.settle_steps))  # the transition and some settled time after it
    figure, axes = plt.subplots(n_states + len(spec.inputs), 1, figsize=(7, 2.2 * (n_states + len(spec.inputs))),
                                sharex=True)
    for j, state in enumerate(spec.states):
        axes[j].plot(run.time_h[:n + 1], run.x[:n + 1, j], label=f"{state.name} (plant)")
        axes[j].axhline(run.x_target[j], color="k", ls="--", lw=0.8, label=f"{state.name} target steady state")
    for i, item in enumerate(spec.inputs):
        axis = axes[n_states + i]
        axis.step(run.time_h[:n], run.u[:n, i], where="post", label=f"{item.name} (fast MPC)")
        axis.axhline(run.u_target[i], color="k", ls="--", lw=0.8, label=f"{item.name} target steady state")
    for axis, item in zip(axes, (*spec.states, *spec.inputs)):
        axis.set_ylabel(f"{item.name} ({item.unit})" if item.unit else item.name)
        axis.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time (h)")
    axes[0].set_title(title)
    save_figure(figure, path)
    plt.close(figure)


def plot_sweep_profit(spec, rows: list[dict], path: str | Path) -> None:
    """A sweep's realized profit per case against its first field, one series per controller."""
    plt = _pyplot()
    first = spec.fields[0]
    figure, axis = plt.subplots(figsize=(7, 4))
    for controller in spec.controllers:
        ok = [r for r in rows if r["controller"] == controller and r["status"] == "ok"
              and isinstance(r.get(first), (int, float))]
        axis.plot([r[first] for r in ok], [r["realized_profit"] for r in ok], "o", label=f"{controller} MPC")
    axis.set_xlabel(first)
    axis.set_ylabel("realized profit ($/h)")
    axis.set_title(f"Sweep {spec.name}: realized profit per case")
    axis.legend()
    save_figure(figure, path)
    plt.close(figure)


def plot_cycle_time_profit(curve: dict, path: str | Path, *, paper_cycle_time: float | None = None) -> None:
    """Profit per hour against the cycle time: the fixed-T_c curve, the free optimum and the paper's T_c marked
    (`curve` as :func:`studies.cycle_study.cycle_time_curve` returns it)."""
    plt = _pyplot()
    figure, axis = plt.subplots(figsize=(7, 4))
    points = [(T, p) for T, p in zip(curve["cycle_times"], curve["profit"]) if p is not None]
    axis.plot(*zip(*points), "-o", markersize=3, label="fixed cycle time")
    free = curve["free"]
    axis.plot([free["cycle_time"]], [free["profit"]], "r*", markersize=14,
              label=f"free optimum (Dinkelbach, {len(free['dinkelbach'])} iterations): {free['cycle_time']:.3g} h")
    if paper_cycle_time is not None:
        axis.axvline(paper_cycle_time, color="0.5", linestyle="--", label=f"the paper's {paper_cycle_time:g} h")
    axis.set_xlabel("cycle time T_c (h)")
    axis.set_ylabel("profit ($/h)")
    axis.set_title("MIMO: profit per hour against the cycle time (sequencing MILP, the model's transitions)")
    axis.legend()
    save_figure(figure, path)
    plt.close(figure)


def plot_policy_pareto(table: list[dict], path: str | Path) -> None:
    """The re-planning policies, per family of draws: mean realized profit against the share of cases that
    delivered every demand (each family its panel; `table` as :func:`studies.policy_study.policy_table`)."""
    plt = _pyplot()
    families = [f for f in dict.fromkeys(t["family"] for t in table) if f != "all"]
    figure, axes = plt.subplots(1, len(families), figsize=(4 * len(families), 3.6), squeeze=False)
    for axis, family in zip(axes[0], families):
        points: dict[tuple, list[str]] = {}  # policies that did the same share one label
        for t in (t for t in table if t["family"] == family):
            points.setdefault((round(t["delivered_share"] * 100, 6), round(t["realized_profit"], 3)),
                              []).append(t["policy"])
        for (share, profit), policies in points.items():
            axis.plot(share, profit, "o", markersize=8)
            axis.annotate(" = ".join(policies), (share, profit), textcoords="offset points", xytext=(5, 5))
        axis.ticklabel_format(useOffset=False, axis="y")
        axis.margins(0.25)
        axis.set_title(family)
        axis.set_xlabel("cases with every demand >= 99.5 % (%)")
    axes[0][0].set_ylabel("mean realized profit, shortfall priced ($/h)")
    figure.suptitle("Re-planning policies: delivery against profit (one cycle on the FMU per case)")
    figure.tight_layout()
    save_figure(figure, path)
    plt.close(figure)


def plot_predictions(recording, state: str, path: str | Path, *, start_h: float, end_h: float, title: str = "") -> None:
    """A state of a recording between `start_h` and `end_h`: the plant, the reference and band, and each of the
    MPC's prediction windows (``prediction/...``) drawn from the state it started at.

    Parameters
    ----------
    recording : viz.inspect.Recording
        A run's recording (:func:`viz.inspect.read_recording`).
    state : str
        The state's name.
    path : path
        The PNG to write.
    start_h, end_h : float
        The time window (h).
    title : str
    """
    plt = _pyplot()
    series = recording.series
    plant, reference = series[f"states/{state}/plant"], series[f"states/{state}/reference"]
    predicted, made = series[f"prediction/states/{state}/x"], series["prediction/made_at"]
    figure, axis = plt.subplots(figsize=(9, 3.6))
    shown = (plant.time_h >= start_h) & (plant.time_h <= end_h)
    for side, style in (("band_low", ":"), ("band_high", ":")):
        band = series.get(f"states/{state}/{side}")
        if band is not None:
            axis.plot(band.time_h[shown], band.value[shown], style, color="grey", lw=0.8)
    axis.plot(reference.time_h[shown], reference.value[shown], color="tab:green", lw=1.0, label="reference")
    axis.plot(plant.time_h[shown], plant.value[shown], color="tab:blue", lw=1.8, label="plant")
    h = float(np.median(np.diff(plant.time_h)))
    labelled = False
    for origin in np.unique(made.value):
        window = made.value == origin
        times = predicted.time_h[window]
        if times[0] < start_h or times[-1] > end_h:
            continue
        at = np.searchsorted(plant.step, int(origin))  # the plant's state the window starts from (x(t_k))
        start = plant.value[at - 1] if at > 0 else predicted.value[window][0]
        axis.plot(np.r_[origin * h, times], np.r_[start, predicted.value[window]], color="tab:orange", lw=1.0,
                  label=None if labelled else "MPC prediction (every N-th step)")
        labelled = True
    axis.set_xlabel("time (h)")
    axis.set_ylabel(state)
    axis.set_title(title)
    axis.legend(loc="best", fontsize=8)
    save_figure(figure, path)
    plt.close(figure)
