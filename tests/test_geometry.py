import numpy as np

from uniuncer_mini.geometry import (box_to_vertices, polygons_overlap, trajectory_collisions, yaw_from_trajectory,
                                    box_corners, points_in_any_polygon, clip_polyline, resample_polyline, padded_lengths,
                                    padded_slices, resample_padded, to_frame)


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


def _lines(rng, count=40):
    """Random polylines with the awkward cases: one vertex, repeated vertices, zero length, long runs."""
    lines = [np.cumsum(rng.normal(0, rng.uniform(0.1, 5), (rng.integers(1, 60), 2)), 0) for _ in range(count)]
    lines[0] = np.zeros((3, 2))                       # no length
    lines[1] = np.repeat(lines[1][:4], 2, axis=0)     # every vertex twice
    return lines


def test_resample_padded_is_resample_polyline_bit_for_bit():
    rng = np.random.default_rng(0)
    lines = _lines(rng)
    n = np.array([len(p) for p in lines])
    padded = padded_slices(np.concatenate(lines), np.cumsum(n) - n, n)
    points = rng.integers(2, 80, len(lines))
    got = resample_padded(padded, n, padded_lengths(padded), points)
    want = np.concatenate([resample_polyline(p, k) for p, k in zip(lines, points)])
    assert got.tobytes() == want.tobytes()


def test_the_worlds_map_lines_are_clip_and_resample_line_by_line_bit_for_bit():
    """Oracle: observe._polylines as it was, one clip_polyline and resample_polyline per line; two
    groups of lines (as the map elements and the lanes are) taken in one call, each with its limit."""
    from uniuncer_mini.world.config import WorldConfig
    from uniuncer_mini.world.observe import N_POINTS, _in_bev, _polylines
    cfg, rng = WorldConfig(), np.random.default_rng(1)
    lines = [(k, 30 * rng.normal(size=2) + p) for k, p in enumerate(_lines(rng, 60))]
    lines.append((99, np.array([[0, 0], [10, 0], [10, 5], [0, 5], [0, 0]], float)))  # a closed crossing inside
    origin, yaw = np.array([3.0, -2.0]), 0.4

    def line_by_line(group, limit):
        want = []
        for key, pts in group:
            local = to_frame(pts, origin, yaw)
            near = np.flatnonzero(_in_bev(cfg, local, 3))
            if not len(near):
                continue
            if np.array_equal(pts[0], pts[-1]) and _in_bev(cfg, local).all():
                want.append((key, resample_polyline(local, N_POINTS)))
                continue
            for part in clip_polyline(local[max(0, near[0] - 1):near[-1] + 2], cfg.bev_x, cfg.bev_y, spacing=1.0):
                want.append((key, resample_polyline(part, N_POINTS)))
        nearest = np.array([np.linalg.norm(p, axis=1).min() for _, p in want])
        return [want[k] for k in np.argsort(nearest, kind="stable")[:limit]]

    groups, limits = [lines[:40], lines[40:]], [30, 6]
    for got, want in zip(_polylines(cfg, groups, origin, yaw, limits), [line_by_line(g, n) for g, n in zip(groups, limits)]):
        assert len(want) >= 6 and [k for k, _ in got] == [k for k, _ in want]
        assert all(g.tobytes() == w.tobytes() for (_, g), (_, w) in zip(got, want))
