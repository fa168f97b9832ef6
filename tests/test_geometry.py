import numpy as np

from uniuncer_mini.geometry import (box_to_vertices, polygons_overlap, trajectory_collisions, yaw_from_trajectory,
                                    box_corners, points_in_any_polygon, clip_polyline, resample_polyline)


def test_box_to_vertices_axis_aligned():
    v = box_to_vertices(np.array([1.0, 2.0, 2.0, 4.0, 0.0]))  # w=2 across, l=4 along +x
    expected = [[3, 3], [3, 1], [-1, 1], [-1, 3], [1, 2]]  # FL, FR, RR, RL, centre
    np.testing.assert_allclose(v, expected, atol=1e-12)


def test_box_to_vertices_rotated_quarter_turn():
    v = box_to_vertices(np.array([0.0, 0.0, 2.0, 4.0, np.pi / 2]))  # heading +y
    np.testing.assert_allclose(v, [[-1, 2], [1, 2], [1, -2], [-1, -2], [0, 0]], atol=1e-12)


def test_box_to_vertices_batched_shape_and_centre():
    boxes = np.random.default_rng(0).normal(size=(3, 7, 5))
    v = box_to_vertices(boxes)
    assert v.shape == (3, 7, 5, 2)
    np.testing.assert_allclose(v[..., :4, :].mean(-2), boxes[..., :2], atol=1e-12)


def test_polygons_overlap_known_cases():
    a = box_corners(0, 0, 2, 2, 0)
    assert polygons_overlap(a, box_corners(1.5, 0, 2, 2, 0))         # overlapping
    assert not polygons_overlap(a, box_corners(2.5, 0, 2, 2, 0))     # separated along x
    # a diamond whose bounding box overlaps the square's, but which does not touch it
    assert not polygons_overlap(a, box_corners(2.3, 2.3, 2, 2, np.pi / 4))
    assert polygons_overlap(a, box_corners(1.6, 1.6, 2, 2, np.pi / 4))


def test_yaw_from_trajectory_matches_sparsedrive_rule():
    traj = np.array([[1, 0], [2, 1], [3, 2], [4, 2], [5, 2], [6, 2]], float)
    yaw = yaw_from_trajectory(traj)
    full = np.vstack([[0, 0], traj])
    expected = [np.arctan2(full[i + 1, 1] - full[i - 1, 1], full[i + 1, 0] - full[i - 1, 0]) for i in range(1, 6)]
    expected.append(np.arctan2(full[6, 1] - full[5, 1], full[6, 0] - full[5, 0]))
    np.testing.assert_allclose(yaw, expected)
    assert np.all(yaw_from_trajectory(np.full((6, 2), 0.1)) == 0)  # standing still: forward


def test_trajectory_collision_with_box_ahead():
    traj = np.stack([np.arange(1, 7) * 2.0, np.zeros(6)], 1)          # 2 m per step along x
    agent = np.zeros((1, 6, 3))
    agent[0, :, 0] = 9.0                                             # parked car centred at x = 9
    hit = trajectory_collisions(traj, agent, np.array([[1.8, 4.0]]), np.ones((1, 6), bool))
    # ego box spans x in [c + 0.5 - 2.042, c + 0.5 + 2.042]; the car spans [7, 11]
    assert hit.tolist() == [False, False, True, True, True, True]


def test_points_in_polygon_and_polyline_helpers():
    square = np.array([[0, 0], [2, 0], [2, 2], [0, 2]], float)
    assert points_in_any_polygon(np.array([[1, 1], [3, 1], [2, 1]]), [square]).tolist() == [True, False, True]
    line = np.array([[-10, 0], [10, 0]], float)
    parts = clip_polyline(line, (-5, 5), (-1, 1))
    assert len(parts) == 1 and np.isclose(parts[0][0, 0], -5) and np.isclose(parts[0][-1, 0], 5)
    pts = resample_polyline(np.array([[0, 0], [1, 0], [1, 1]], float), 5)
    np.testing.assert_allclose(np.linalg.norm(np.diff(pts, axis=0), axis=1), 0.5)
