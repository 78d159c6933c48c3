"""ExplicitMPC's online step in one compiled call: piece, bias, reference parameter, region, move.

Every law of an :class:`~solvers.mpc.ExplicitMPC`, its model data and its state (bias estimate,
last prediction, each piece's last region) are packed into one float and one integer array
(:func:`pack`), so the step is one numba call with eight arguments: numba's dispatch costs
about 0.1 us per argument, and the unpacked kernel took 29 (3 us of a 12 us step).  Inside:

1. the piece of z = (x, u_prev) on the rectangular PWA grid (binary search per partitioned
   dimension; the caller's piece for simplicial grids) and whether z lies in the domain;
2. the bias estimate d_hat, FastMPC's (the filtered last prediction error);
3. theta = (x, u_prev, d_hat, g), g = K_i x_ref over the preview (its last row held);
4. the region (:func:`~solvers.mpc.point_location.locate_region`: last region, tree, scan);
5. the region's first move, clipped to the move and input bounds.

A piece without a law returns at once with nothing changed, so that the caller can solve it.
"""

from __future__ import annotations

import numpy as np

from .point_location import locate_region

__all__ = ["pack", "explicit_step", "OUT_PIECE", "OUT_REGION", "OUT_VIOLATION", "OUT_INSIDE"]

#: Entries of the `out` vector.
OUT_PIECE, OUT_REGION, OUT_VIOLATION, OUT_INSIDE = 0, 1, 2, 3

# Integer header: sizes, then the offsets of every section (in I or F).
(_NX, _NU, _N_THETA, _HORIZON, _N_PIECES, _N_GRID, _GRID, _TABLE, _HINTS, _LAST_PIECE, _AB, _C, _DU_MAX, _U_MIN,
 _U_MAX, _LO, _HI, _BIAS, _LAST_Z, _THETA, _GAIN, _TOLERANCE, _HEADER) = range(23)
# Per-piece table entries.
(_PRESENT, _E, _ROWS, _F, _GAINS, _OFFSETS, _K, _SPLIT, _REGIONS, _STARTS, _NODES, _DIM, _LEFT, _RIGHT, _FIRST,
 _LAST, _LISTS, _N_LISTS, _ENTRIES) = range(19)


class _Builder:
    """Appends arrays to the float and integer parts and remembers where each went."""

    def __init__(self):
        self.floats: list[np.ndarray] = []
        self.ints: list[np.ndarray] = []
        self.n_floats = 0
        self.n_ints = _HEADER

    def float(self, array) -> int:
        array = np.ascontiguousarray(array, dtype=float).ravel()
        self.floats.append(array)
        self.n_floats += len(array)
        return self.n_floats - len(array)

    def int(self, array) -> int:
        array = np.ascontiguousarray(array, dtype=np.int64).ravel()
        self.ints.append(array)
        self.n_ints += len(array)
        return self.n_ints - len(array)


def pack(controller, previous: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(F, I): every law, the model data and the state of an ExplicitMPC, for :func:`explicit_step`.

    The state (bias estimate, last prediction, last regions) is zero, or `previous` (F, I)'s.
    """
    fast, grid = controller.fast, controller.fast.model.model
    nx, nu = fast.nx, fast.nu
    n_pieces = len(fast.model.A)
    header = np.zeros(_HEADER, dtype=np.int64)
    header[[_NX, _NU, _N_THETA, _HORIZON, _N_PIECES]] = nx, nu, controller.n_theta, fast.N, n_pieces
    b = _Builder()
    header[_AB] = b.float(fast.AB)
    header[_C] = b.float(fast.model.C)
    header[_DU_MAX] = b.float(fast.du_max)
    header[_U_MIN] = b.float(fast.u_bounds[:, 0])
    header[_U_MAX] = b.float(fast.u_bounds[:, 1])
    header[_LO] = b.float(grid.bounds[:, 0])
    header[_HI] = b.float(grid.bounds[:, 1])
    header[_BIAS] = b.float(np.zeros(nx))
    header[_LAST_Z] = b.float(np.zeros(nx + nu))
    header[_THETA] = b.float(np.zeros(controller.n_theta))
    header[_GAIN] = b.float([fast.settings.bias_gain])
    header[_TOLERANCE] = b.float([controller.tolerance])
    if grid.partition == "rectangular":
        strides = np.cumprod((grid.cells_shape[1:] + (1,))[::-1])[::-1] if grid.cells_shape else []
        rows = [(d, stride, len(points) - 2, b.float(points[1:-1]))
                for d, stride, points in zip(grid.partitioned, strides, grid.breakpoints)]
        header[_N_GRID] = len(rows)
        header[_GRID] = b.int(np.array(rows, dtype=np.int64).reshape(-1))
    else:
        header[_N_GRID] = -1  # the caller locates the piece
    table = np.zeros((n_pieces, _ENTRIES), dtype=np.int64)
    for piece, law in controller.laws.items():
        row, tree = table[piece], law.tree
        row[_PRESENT] = 1
        row[_E], row[_ROWS] = b.float(law.E), len(law.f)
        row[_F], row[_GAINS], row[_OFFSETS] = b.float(law.f), b.float(law.gains), b.float(law.offsets)
        row[_K], row[_SPLIT] = b.float(law.reference_map), b.float(tree.split)
        row[_REGIONS], row[_STARTS], row[_NODES] = law.n_regions, b.int(law.starts), len(tree.dim)
        row[_DIM], row[_LEFT], row[_RIGHT] = b.int(tree.dim), b.int(tree.left), b.int(tree.right)
        row[_FIRST], row[_LAST], row[_LISTS] = b.int(tree.first), b.int(tree.last), b.int(tree.regions)
        row[_N_LISTS] = len(tree.regions)
    header[_TABLE] = b.int(table)
    header[_HINTS] = b.int(np.full(n_pieces, -1))
    header[_LAST_PIECE] = b.int([-1])
    F = np.concatenate(b.floats) if b.floats else np.zeros(0)
    I = np.concatenate([header] + b.ints)
    if previous is not None:
        old_F, old_I = previous
        for section, size in ((_BIAS, nx), (_LAST_Z, nx + nu)):
            F[I[section]:I[section] + size] = old_F[old_I[section]:old_I[section] + size]
        for section, size in ((_HINTS, n_pieces), (_LAST_PIECE, 1)):
            I[I[section]:I[section] + size] = old_I[old_I[section]:old_I[section] + size]
    return F, I


def reset(F: np.ndarray, I: np.ndarray) -> None:
    """Zero the bias estimate and forget the last prediction and regions."""
    F[I[_BIAS]:I[_BIAS] + I[_NX]] = 0.0
    I[I[_HINTS]:I[_HINTS] + I[_N_PIECES]] = -1
    I[I[_LAST_PIECE]] = -1


def bias(F: np.ndarray, I: np.ndarray) -> np.ndarray:
    return F[I[_BIAS]:I[_BIAS] + I[_NX]].copy()


def set_bias(F: np.ndarray, I: np.ndarray, value) -> None:
    F[I[_BIAS]:I[_BIAS] + I[_NX]] = value


def theta(F: np.ndarray, I: np.ndarray) -> np.ndarray:
    """The last step's parameter theta = (x, u_prev, d_hat, g) (a copy)."""
    return F[I[_THETA]:I[_THETA] + I[_N_THETA]].copy()


def _explicit_step_python(x, u_prev, reference, piece, F, I, u, out):
    """One step (see the module docstring); returns 0, or 1 when `piece`'s law is missing (nothing changed)."""
    nx, nu, n_theta = I[_NX], I[_NU], I[_N_THETA]
    n_z = nx + nu
    inside = 1.0
    for i in range(n_z):
        value = x[i] if i < nx else u_prev[i - nx]
        if value < F[I[_LO] + i] or value > F[I[_HI] + i]:
            inside = 0.0
    if I[_N_GRID] >= 0:  # rectangular grid: binary search of each partitioned coordinate among its inner breakpoints
        piece = 0
        for k in range(I[_N_GRID]):
            base = I[_GRID] + 4 * k
            d, stride, count, start = I[base], I[base + 1], I[base + 2], I[base + 3]
            value = x[d] if d < nx else u_prev[d - nx]
            low, high = 0, count
            while low < high:
                middle = (low + high) // 2
                if F[start + middle] <= value:
                    low = middle + 1
                else:
                    high = middle
            piece += low * stride
    out[OUT_PIECE], out[OUT_INSIDE] = piece, inside
    row = I[_TABLE] + piece * _ENTRIES
    if I[row + _PRESENT] == 0:
        return 1
    # the bias estimate from the last prediction
    bias, last_z, theta = I[_BIAS], I[_LAST_Z], I[_THETA]
    last_piece = I[I[_LAST_PIECE]]
    gain = F[I[_GAIN]]
    if last_piece >= 0 and gain != 0.0:
        ab = I[_AB] + last_piece * nx * n_z
        for i in range(nx):
            predicted = F[I[_C] + last_piece * nx + i]
            for j in range(n_z):
                predicted += F[ab + i * n_z + j] * F[last_z + j]
            F[bias + i] = (1.0 - gain) * F[bias + i] + gain * (x[i] - predicted)
    # theta = (x, u_prev, d_hat, K x_ref)
    for i in range(nx):
        F[theta + i] = x[i]
        F[theta + nx + nu + i] = F[bias + i]
    for i in range(nu):
        F[theta + nx + i] = u_prev[i]
    n_g = n_theta - 2 * nx - nu
    rows = reference.shape[0]
    K = I[row + _K]
    width = I[_HORIZON] * nx
    for i in range(n_g):
        total = 0.0
        for k in range(I[_HORIZON]):
            r = min(k, rows - 1)
            for j in range(nx):
                total += F[K + i * width + k * nx + j] * reference[r, j]
        F[theta + 2 * nx + nu + i] = total
    # the region and its move
    n_rows, n_regions, n_nodes = I[row + _ROWS], I[row + _REGIONS], I[row + _NODES]
    E = F[I[row + _E]:I[row + _E] + n_rows * n_theta].reshape((n_rows, n_theta))
    f = F[I[row + _F]:I[row + _F] + n_rows]
    starts = I[I[row + _STARTS]:I[row + _STARTS] + n_regions]
    theta_view = F[theta:theta + n_theta]
    hint_slot = I[_HINTS] + piece
    region, violation = locate_region(E, f, starts, theta_view, I[hint_slot], F[I[_TOLERANCE]],
                                      I[I[row + _DIM]:I[row + _DIM] + n_nodes],
                                      F[I[row + _SPLIT]:I[row + _SPLIT] + n_nodes],
                                      I[I[row + _LEFT]:I[row + _LEFT] + n_nodes],
                                      I[I[row + _RIGHT]:I[row + _RIGHT] + n_nodes],
                                      I[I[row + _FIRST]:I[row + _FIRST] + n_nodes],
                                      I[I[row + _LAST]:I[row + _LAST] + n_nodes],
                                      I[I[row + _LISTS]:I[row + _LISTS] + I[row + _N_LISTS]])
    gains, offsets = I[row + _GAINS], I[row + _OFFSETS]
    for i in range(nu):
        move = F[offsets + region * nu + i]
        for j in range(n_theta):
            move += F[gains + (region * nu + i) * n_theta + j] * F[theta + j]
        du_max = F[I[_DU_MAX] + i]
        move = min(max(move, -du_max), du_max)
        u[i] = min(max(u_prev[i] + move, F[I[_U_MIN] + i]), F[I[_U_MAX] + i])
    # the last prediction's point and piece, the piece's region
    for i in range(nx):
        F[last_z + i] = x[i]
    for i in range(nu):
        F[last_z + nx + i] = u[i]
    I[I[_LAST_PIECE]] = piece
    I[hint_slot] = region
    out[OUT_REGION], out[OUT_VIOLATION] = region, violation
    return 0


try:
    import numba

    explicit_step = numba.njit(cache=True)(_explicit_step_python)
except ImportError:  # numba comes with PPOPT; without it the same loops run in Python
    explicit_step = _explicit_step_python
