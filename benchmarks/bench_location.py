"""Point location in explicit laws: the scan, the bounding-box tree and PPOPT's ``PointLocation``, same run.

Two families of polyhedral partitions:

- **Voronoi partitions** of a 4-D box with about 10, 100, 1,000 and 10,000 cells (from SciPy's
  Delaunay triangulation of random seeds; each cell's facets are its Delaunay neighbours,
  plus the box).  The region of a point is known independently: its nearest seed.
- **The paper cases' explicit laws** at the run's settings (SISO and MIMO, one law per PWA
  piece, from the law cache; solved if missing).

For each partition, the same random points are located by each method (called from Python,
as the controller does), and every answer is checked: the nearest seed for Voronoi cells, the
scan's region for the laws.  The tree's offline cost (bounding-box LPs, construction) is
reported beside its online gain.
"""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np

from solvers.mpc.point_location import RegionTree, bounding_boxes, build_tree, locate_region, voronoi_partition

DIMENSION = 4
SIZES = (10, 100, 1000, 10000)
POINTS = 2000


def _time(locate, points) -> tuple[float, list[int]]:
    locate(points[0])
    started = time.perf_counter()
    found = [locate(p) for p in points]
    return (time.perf_counter() - started) / len(points) * 1e6, found


def compare(E, f, starts, box, points) -> dict:
    """Mean microseconds per point of each method, the tree's size and cost, and their answers."""
    from ppopt.upop.point_location import PointLocation

    started = time.perf_counter()
    boxes = bounding_boxes(E, f, starts, box, pad=1e-9)
    boxes_s = time.perf_counter() - started
    tree = build_tree(boxes, box)
    tree_s = time.perf_counter() - started - boxes_s
    scan = RegionTree.empty()
    ends = np.r_[starts[1:], len(f)]
    regions = [SimpleNamespace(E=E[a:b], f=f[a:b, None]) for a, b in zip(starts, ends)]
    ppopt = PointLocation(SimpleNamespace(critical_regions=regions, is_overlapping=False))

    def with_structure(structure):
        arrays = (structure.dim, structure.split, structure.left, structure.right, structure.first, structure.last,
                  structure.regions)
        return lambda p: int(locate_region(E, f, starts, p, -1, 1e-7, *arrays)[0])

    scan_us, scan_found = _time(with_structure(scan), points)
    tree_us, tree_found = _time(with_structure(tree), points)
    ppopt_us, ppopt_found = _time(lambda p: int(ppopt.locate(p[:, None])), points)
    return {"regions": len(starts), "scan_us": scan_us, "tree_us": tree_us, "ppopt_point_location_us": ppopt_us,
            "scan_over_tree": scan_us / tree_us, "ppopt_over_tree": ppopt_us / tree_us,
            "tree_nodes": len(tree.dim), "tree_depth": tree.depth, "tree_mean_leaf": tree.mean_leaf_size,
            "bounding_box_lps_s": boxes_s, "tree_build_s": tree_s,
            "_found": (scan_found, tree_found, ppopt_found)}


def voronoi_study() -> list[dict]:
    rows = []
    rng = np.random.default_rng(1)
    for size in SIZES:
        E, f, starts, box, seeds = voronoi_partition(size, DIMENSION)
        points = rng.random((POINTS, DIMENSION))
        row = compare(E, f, starts, box, points)
        truth = np.argmin(((points[:, None, :] - seeds[None]) ** 2).sum(axis=2), axis=1)
        row["all_correct"] = all(np.array_equal(found, truth) for found in row.pop("_found"))
        rows.append({"partition": f"Voronoi {DIMENSION}-D", **row})
    return rows


def law_study() -> list[dict]:
    """The largest law of each paper case at the run's settings, on random points of its parameter box."""
    from orchestrator.pipeline.identification import default_cache_dir
    from orchestrator.pipeline.controllers import EXPLICIT_SETTINGS
    from studies.transition_study import discrete_setup
    from solvers.mpc import ExplicitMPC

    rows = []
    rng = np.random.default_rng(2)
    for case in ("siso_paper", "mimo_paper"):
        _, discrete, bounds = discrete_setup(case)
        explicit = ExplicitMPC(discrete, *bounds, EXPLICIT_SETTINGS)
        explicit.prepare(cache_dir=default_cache_dir() / "explicit", workers=2)
        law = max(explicit.laws.values(), key=lambda law: law.n_regions)
        points = law.box[:, 0] + rng.random((POINTS, len(law.box))) * (law.box[:, 1] - law.box[:, 0])
        row = compare(law.E, law.f, law.starts, law.box, points)
        scan_found, tree_found, ppopt_found = row.pop("_found")
        row["all_correct"] = scan_found == tree_found == ppopt_found
        rows.append({"partition": f"{case} law of piece {law.piece} (n_theta = {len(law.box)})", **row})
    return rows


def run() -> dict:
    return {"voronoi": voronoi_study(), "laws": law_study(),
            "note": "microseconds per point, each method called from Python on the same points; "
                    "PPOPT's PointLocation returns -1 outside every region (the scan then picks the least violated)"}
