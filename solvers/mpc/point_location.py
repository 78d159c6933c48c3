"""Point location in an explicit law's critical regions: a linear scan, or a tree over bounding boxes.

An explicit MPC law is a polyhedral partition {theta : E_r theta <= f_r} of its parameter box
with one affine law per region; the online work is finding the region of theta.

- **Scan** (few regions): every region's inequalities in turn, a region left at its first
  violated row; the region of the last step is tried first (in closed loop theta moves little,
  so it is usually still the one).
- **Bounding-box tree** (many regions; Christophersen, Kvasnica, Jones & Morari, "Efficient
  evaluation of piecewise control laws defined over a large number of polyhedra", ECC 2007):
  offline, each region's bounding box comes from 2 n_theta LPs (HiGHS); the parameter box is
  split recursively at the median of the box centres along the dimension that best separates
  them, a region going to every side its box touches.  Online, theta descends to a leaf in
  O(depth) comparisons and only that leaf's regions (a handful) are tested.  The search is
  exact: a region that contains theta has a box that contains it, so it is in theta's leaf.

Both end in the same fallback when theta is in no region (outside the parameter box, or in a
gap PPOPT left): the least violated region over a full scan, reported with its violation.
:func:`locate_region` runs either, compiled with numba when available.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["RegionTree", "bounding_boxes", "build_tree", "coverage", "locate_region", "voronoi_partition",
           "TREE_MIN_REGIONS"]

#: Region count from which a law gets a bounding-box tree (the scan is faster below; see
#: ``python -m benchmarks --only location``).
TREE_MIN_REGIONS = 48


@dataclass
class RegionTree:
    """A bounding-box tree in flat arrays (node 0 is the root)."""

    dim: np.ndarray     # split dimension per node, -1 at a leaf
    split: np.ndarray   # split value per node
    left: np.ndarray    # child for theta[dim] <= split
    right: np.ndarray   # child for theta[dim] > split
    first: np.ndarray   # a leaf's first entry in `regions`
    last: np.ndarray    # one past its last entry
    regions: np.ndarray  # the leaves' region lists, concatenated

    @property
    def depth(self) -> int:
        depth, frontier = 0, [0]
        while frontier:
            frontier = [c for n in frontier if self.dim[n] >= 0 for c in (self.left[n], self.right[n])]
            depth += 1
        return depth

    @property
    def mean_leaf_size(self) -> float:
        leaves = self.dim < 0
        return float(np.mean(self.last[leaves] - self.first[leaves]))

    def arrays(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in ("dim", "split", "left", "right", "first", "last", "regions")}

    @classmethod
    def empty(cls) -> "RegionTree":
        """A tree with no node (the law is scanned)."""
        none = np.zeros(0, dtype=np.intp)
        return cls(none, np.zeros(0), none, none, none, none, none)


def bounding_boxes(E: np.ndarray, f: np.ndarray, starts: np.ndarray, box: np.ndarray, pad: float) -> np.ndarray:
    """Each region's bounding box within `box` (shape (n_theta, 2)), widened by `pad`; shape (regions, n_theta, 2).

    Two LPs per dimension and region (HiGHS, the model passed once per region and only its
    objective changed between the LPs).  A region whose LP is not solved keeps the whole box.
    """
    import highspy

    highs = highspy.Highs()
    highs.setOptionValue("output_flag", False)
    n_theta = E.shape[1]
    ends = np.r_[starts[1:], len(f)]
    boxes = np.repeat(box[None], len(starts), axis=0).astype(float)
    for r, (start, end) in enumerate(zip(starts, ends)):
        _pass_region(highs, E[start:end], f[start:end], box)
        for j in range(n_theta):
            for sense, side in ((1.0, 0), (-1.0, 1)):
                highs.changeColCost(j, sense)
                highs.run()
                if highs.getModelStatus() == highspy.HighsModelStatus.kOptimal:
                    boxes[r, j, side] = highs.getSolution().col_value[j]
            highs.changeColCost(j, 0.0)
    boxes[:, :, 0] -= pad
    boxes[:, :, 1] += pad
    return boxes


def _pass_region(highs, E: np.ndarray, f: np.ndarray, box: np.ndarray) -> None:
    import highspy

    rows, cols = E.shape
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = cols, rows
    lp.col_cost_ = np.zeros(cols)
    lp.col_lower_, lp.col_upper_ = box[:, 0].copy(), box[:, 1].copy()
    lp.row_lower_ = np.full(rows, -highspy.kHighsInf)
    lp.row_upper_ = np.asarray(f, dtype=float)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = np.arange(0, rows * cols + 1, rows)
    lp.a_matrix_.index_ = np.tile(np.arange(rows), cols)
    lp.a_matrix_.value_ = np.asarray(E, dtype=float).ravel(order="F")
    highs.passModel(lp)


def build_tree(boxes: np.ndarray, box: np.ndarray, *, leaf_size: int = 8, max_depth: int = 40,
               shrink: float = 0.8) -> RegionTree:
    """The bounding-box tree of regions with `boxes` (from :func:`bounding_boxes`) over the parameter `box`.

    A node becomes a leaf at `leaf_size` regions or fewer, at `max_depth`, or when no split
    leaves at most `shrink` times its regions on either side (regions whose boxes straddle the
    split go to both sides; without that bound the tree duplicates them without end).
    """
    nodes: list[list] = []  # [dim, split, left, right, first, last]
    regions: list[np.ndarray] = []
    count = 0
    pending = [(np.arange(len(boxes)), 0, -1, 0)]  # (regions, depth, parent, side)
    while pending:
        members, depth, parent, side = pending.pop()
        index = len(nodes)
        if parent >= 0:
            nodes[parent][2 + side] = index
        split = _best_split(boxes[members], shrink) if len(members) > leaf_size and depth < max_depth else None
        if split is None:
            nodes.append([-1, 0.0, -1, -1, count, count + len(members)])
            regions.append(members)
            count += len(members)
            continue
        dim, value = split
        nodes.append([dim, value, -1, -1, 0, 0])
        lower = members[boxes[members, dim, 0] <= value]
        upper = members[boxes[members, dim, 1] > value]
        pending += [(upper, depth + 1, index, 1), (lower, depth + 1, index, 0)]
    table = np.array(nodes, dtype=object)
    return RegionTree(dim=table[:, 0].astype(np.intp), split=table[:, 1].astype(float),
                      left=table[:, 2].astype(np.intp), right=table[:, 3].astype(np.intp),
                      first=table[:, 4].astype(np.intp), last=table[:, 5].astype(np.intp),
                      regions=np.concatenate(regions).astype(np.intp) if regions else np.zeros(0, np.intp))


def _best_split(boxes: np.ndarray, shrink: float) -> tuple[int, float] | None:
    """The (dimension, value) at a median of box centres whose larger side holds the fewest regions (at most
    `shrink` times the node's), or None."""
    n = len(boxes)
    centres = boxes.mean(axis=2)
    best, best_cost = None, shrink * n + 1e-9
    for dim in range(boxes.shape[1]):
        value = float(np.median(centres[:, dim]))
        lower = int(np.count_nonzero(boxes[:, dim, 0] <= value))
        upper = int(np.count_nonzero(boxes[:, dim, 1] > value))
        cost = max(lower, upper)
        if cost < best_cost:
            best, best_cost = (dim, value), cost
    return best


def voronoi_partition(n_cells: int, dimension: int, seed: int = 0):
    """(E, f, starts, box, seeds): the Voronoi cells of `n_cells` random seeds in the unit box.

    A polyhedral partition whose answer is known independently (a point's region is its
    nearest seed), for testing and benchmarking point location.  Each cell's facets are its
    Delaunay neighbours' bisectors (SciPy), plus the box.
    """
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(seed)
    seeds = rng.random((n_cells, dimension))
    neighbours = [set() for _ in range(n_cells)]
    for simplex in Delaunay(seeds).simplices:
        for i in simplex:
            neighbours[i].update(int(j) for j in simplex if j != i)
    box = np.column_stack([np.zeros(dimension), np.ones(dimension)])
    rows, rhs, starts = [], [], []
    for i, near in enumerate(neighbours):
        starts.append(sum(len(r) for r in rows))
        others = seeds[sorted(near)]
        E = np.vstack([2 * (others - seeds[i]), np.eye(dimension), -np.eye(dimension)])
        f = np.concatenate([np.sum(others**2, axis=1) - np.sum(seeds[i] ** 2), box[:, 1], -box[:, 0]])
        rows.append(E)
        rhs.append(f)
    return (np.ascontiguousarray(np.vstack(rows)), np.concatenate(rhs), np.array(starts, dtype=np.intp), box, seeds)


def _violation(E, f, start, end, theta, bound):
    """Largest violation of region rows start..end at theta, stopped once it exceeds `bound`."""
    worst = -np.inf
    for row in range(start, end):
        value = -f[row]
        for j in range(len(theta)):
            value += E[row, j] * theta[j]
        if value > worst:
            worst = value
            if worst > bound:
                break
    return worst


def _locate_region_python(E, f, starts, theta, hint, tolerance, dim, split, left, right, first, last, regions):
    """Region of theta and its violation: the hint, then the tree's leaf (if any), then a full scan.

    Returns (region, violation); violation <= tolerance means theta lies in the region.
    """
    n_regions = len(starts)
    n_rows = len(f)
    if 0 <= hint < n_regions:
        end = starts[hint + 1] if hint + 1 < n_regions else n_rows
        worst = _violation(E, f, starts[hint], end, theta, tolerance)
        if worst <= tolerance:
            return hint, worst
    if len(dim) > 0:
        node = 0
        while dim[node] >= 0:
            node = left[node] if theta[dim[node]] <= split[node] else right[node]
        for k in range(first[node], last[node]):
            r = regions[k]
            end = starts[r + 1] if r + 1 < n_regions else n_rows
            worst = _violation(E, f, starts[r], end, theta, tolerance)
            if worst <= tolerance:
                return r, worst
    best, best_violation = 0, np.inf
    for r in range(n_regions):
        end = starts[r + 1] if r + 1 < n_regions else n_rows
        worst = _violation(E, f, starts[r], end, theta, best_violation)
        if worst < best_violation:
            best, best_violation = r, worst
            if worst <= tolerance:
                break
    return best, best_violation


def _coverage_python(E, f, starts, points, tolerance):
    """Fraction of `points` (rows) that lie in a region (to `tolerance`), by a scan."""
    n_regions, n_rows = len(starts), len(f)
    inside = 0
    for p in range(points.shape[0]):
        for r in range(n_regions):
            end = starts[r + 1] if r + 1 < n_regions else n_rows
            if _violation(E, f, starts[r], end, points[p], tolerance) <= tolerance:
                inside += 1
                break
    return inside / max(points.shape[0], 1)


try:
    import numba

    _violation = numba.njit(cache=True, inline="always")(_violation)
    locate_region = numba.njit(cache=True)(_locate_region_python)
    coverage = numba.njit(cache=True)(_coverage_python)
except ImportError:  # numba comes with PPOPT; without it the same loops run in Python
    locate_region, coverage = _locate_region_python, _coverage_python
