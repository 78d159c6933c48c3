"""Static figures (matplotlib, no display needed), written atomically."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["plot_pwa_fit", "save_figure"]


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
