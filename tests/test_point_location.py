"""Point location: the scan and the bounding-box tree against an independent answer (the nearest Voronoi seed)."""

import numpy as np
import pytest

from solvers.mpc.point_location import (RegionTree, bounding_boxes, build_tree, coverage, locate_region,
                                        voronoi_partition)


def _locate(E, f, starts, theta, tree, hint=-1):
    arrays = tuple(tree.arrays().values())
    return locate_region(E, f, starts, theta, hint, 1e-9, *arrays)


@pytest.fixture(scope="module", params=[(30, 2), (400, 3), (800, 4)])
def partition(request):
    cells, dimension = request.param
    E, f, starts, box, seeds = voronoi_partition(cells, dimension)
    tree = build_tree(bounding_boxes(E, f, starts, box, pad=1e-9), box)
    return E, f, starts, box, seeds, tree


def test_tree_scan_and_hint_find_the_nearest_seed(partition):
    E, f, starts, box, seeds, tree = partition
    points = np.random.default_rng(1).random((500, box.shape[0]))
    truth = np.argmin(((points[:, None, :] - seeds[None]) ** 2).sum(axis=2), axis=1)
    for point, expected in zip(points, truth):
        for structure, hint in ((RegionTree.empty(), -1), (tree, -1), (tree, int(expected)), (tree, 0)):
            region, violation = _locate(E, f, starts, point, structure, hint)
            assert region == expected and violation <= 1e-9


def test_the_tree_is_shallow_and_its_leaves_small(partition):
    E, f, starts, box, seeds, tree = partition
    n = len(starts)
    if n < 100:
        return
    assert tree.depth <= 4 * np.log2(n) and tree.mean_leaf_size <= 0.1 * n
    assert len(tree.dim) <= 4 * n  # straddling regions are duplicated, not without end


def test_bounding_boxes_hold_their_regions(partition):
    E, f, starts, box, seeds, _ = partition
    boxes = bounding_boxes(E, f, starts, box, pad=0.0)
    assert np.all(boxes[:, :, 0] <= seeds + 1e-12) and np.all(seeds <= boxes[:, :, 1] + 1e-12)
    points = np.random.default_rng(2).random((300, box.shape[0]))
    for point in points:
        region, _ = _locate(E, f, starts, point, RegionTree.empty())
        assert np.all(boxes[region, :, 0] - 1e-9 <= point) and np.all(point <= boxes[region, :, 1] + 1e-9)


def test_a_point_in_no_region_gets_the_least_violated_one():
    """Outside the box: flagged by its violation, and the region is the scan's least violated one."""
    E, f, starts, box, seeds = voronoi_partition(50, 2)
    tree = build_tree(bounding_boxes(E, f, starts, box, pad=1e-9), box)
    outside = np.array([1.5, 0.5])  # beyond the box's x = 1 face
    ends = np.r_[starts[1:], len(f)]
    worst = [np.max(E[a:b] @ outside - f[a:b]) for a, b in zip(starts, ends)]
    for structure in (RegionTree.empty(), tree):
        region, violation = _locate(E, f, starts, outside, structure)
        assert violation == pytest.approx(min(worst)) and violation > 0.1 and worst[region] == min(worst)


def test_coverage_counts_points_in_some_region():
    E, f, starts, box, _ = voronoi_partition(40, 2)
    points = np.random.default_rng(3).random((400, 2))
    assert coverage(E, f, starts, points, 1e-9) == 1.0
    keep = starts[20]  # the first 20 cells alone
    assert 0.2 < coverage(E[:keep], f[:keep], starts[:20], points, 1e-9) < 0.8
