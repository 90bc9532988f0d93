"""The shared block geometry and keypoints."""

import math

import numpy as np
from shapely.geometry import Polygon
from shapely.ops import unary_union

from transforms import blocks


def test_areas_and_cog_match_spec():
    assert blocks.BLOCKS["L0"].area == 6300.0
    assert blocks.BLOCKS["L1"].area == 4500.0
    assert np.allclose(blocks.BLOCKS["L0"].cog, [7.5, 30])
    assert np.allclose(blocks.BLOCKS["L1"].cog, [22.5, 30])


def test_outline_is_union_of_pieces():
    for spec in blocks.BLOCKS.values():
        union = unary_union([Polygon(p) for p in spec.pieces])
        assert math.isclose(union.symmetric_difference(Polygon(spec.outline)).area, 0.0, abs_tol=1e-9)
        assert blocks.polygon_area(spec.outline) > 0  # counter-clockwise


def test_goals_tile_a_120_by_90_rectangle():
    polys = [Polygon(blocks.outline_at(n, blocks.BLOCKS[n].goal)) for n in blocks.BLOCK_NAMES]
    assert polys[0].intersection(polys[1]).area < 1e-6
    union = unary_union(polys)
    assert math.isclose(union.area, 10800.0, rel_tol=1e-9)
    # the seed's goals are rounded to whole units: the pair is off a perfect tiling by
    # 0.36 units (offset (-64, 64) vs (-63.64, 63.64)), so the bounding rectangle is 0.6% larger
    rect = union.minimum_rotated_rectangle
    assert 10800.0 < rect.area < 10800.0 * 1.01
    xs, ys = rect.exterior.coords.xy
    edges = sorted(math.dist((xs[i], ys[i]), (xs[i + 1], ys[i + 1])) for i in range(2))
    assert abs(edges[0] - 90) < 1.0 and abs(edges[1] - 120) < 1.0


def test_keypoints_follow_the_pose():
    kp = blocks.keypoints_at("L0", [100, 50, math.pi / 2])
    assert kp.shape == (blocks.NUM_KEYPOINTS, 2)
    # first keypoint (-60, 0) rotated by 90 deg -> (0, -60), then shifted
    assert np.allclose(kp[0], [100, -10])
    assert np.allclose(kp[-1], [100 - 30, 50 + 7.5])  # the cog (7.5, 30)
    assert np.allclose(blocks.keypoints_m("L1")[:, :2], blocks.KEYPOINTS["L1"] * 0.001)


def test_turning_by_pi_about_the_goal_centre_swaps_the_goal_areas():
    c = blocks.goal_rectangle_centre()
    nominal = unary_union([Polygon(blocks.outline_at(n, blocks.BLOCKS[n].goal)) for n in blocks.BLOCK_NAMES])
    turned = []
    for n in blocks.BLOCK_NAMES:
        u, v, th = blocks.BLOCKS[n].goal
        turned.append(Polygon(blocks.outline_at(n, (2 * c[0] - u, 2 * c[1] - v, th + math.pi))))
    # the turned goals tile the same rectangle, each block now on the other one's goal area
    # (up to the seed's rounded goals, which miss a perfect tiling by 0.36 units)
    assert unary_union(turned).symmetric_difference(nominal).area < 0.01 * nominal.area
    l1_goal = Polygon(blocks.outline_at("L1", blocks.BLOCKS["L1"].goal))
    assert turned[0].intersection(l1_goal).area > 0.9 * blocks.BLOCKS["L1"].area
    np.testing.assert_allclose(c, nominal.minimum_rotated_rectangle.centroid.coords[0], atol=1e-9)
