"""Road layouts of the synthetic world, in a world frame (metres).

Each builder returns a RoadMap: lane centre lines with direction and successors (the lane graph),
the three map element classes (lane divider, road boundary, pedestrian crossing), drivable-area
polygons, stop lines with traffic-light groups, and where pedestrians may walk. Right-hand traffic.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ..geometry import densify, polyline_lengths, vector_lengths

LANE_WIDTH = 3.5
REACH = 120.0  # roads run this far (m) from the layout's origin; the ego starts near it
# map element classes; observe.py adds "stop_line": the stop lines whose light is red or yellow at t
MAP_CLASSES = ("lane_divider", "road_boundary", "ped_crossing", "stop_line")


@dataclass
class Lane:
    centre: np.ndarray            # (P, 2) dense centre line in the direction of travel
    successors: list = field(default_factory=list)  # indices of lanes that continue this one
    turn: str = ""               # connectors through a junction: left / straight / right; "" for a lane
    stop_s: float | None = None  # arc length of this lane's stop line, if any
    light_group: int = -1        # traffic-light group controlling the stop line (-1: none; yield)
    neighbours: tuple = (-1, -1)  # (left, right) parallel lanes of the same direction, for lane changes

    @cached_property
    def arc_length(self) -> np.ndarray:
        """(P,) cumulative length (m) along the centre line, 0 at its start."""
        return polyline_lengths(self.centre)

    @cached_property
    def stop_segment(self) -> np.ndarray:
        """(2, 2) the stop line across the lane at stop_s (world frame), 3.5 m long."""
        i = int(np.searchsorted(self.arc_length, self.stop_s))
        p, t = self.centre[i], self.centre[i + 1] - self.centre[i]
        nrm = np.array([-t[1], t[0]]) / np.linalg.norm(t) * 1.75
        return np.stack([p - nrm, p + nrm])


@dataclass
class RoadMap:
    layout: str
    lanes: list = field(default_factory=list)
    dividers: list = field(default_factory=list)
    boundaries: list = field(default_factory=list)
    crossings: list = field(default_factory=list)   # closed polygons (P, 2), first point repeated last
    drivable: list = field(default_factory=list)    # polygons (P, 2)
    sidewalks: list = field(default_factory=list)   # polylines along which pedestrians walk
    n_light_groups: int = 0
    ego_starts: list = field(default_factory=list)  # (lane id, s_min, s_max): where the ego may be at t = 0
    speed_limit: float = 12.0                       # m/s

    def add_lane(self, centre, **kw) -> int:
        self.lanes.append(Lane(densify(np.asarray(centre, float), 1.0), **kw))
        return len(self.lanes) - 1

    def elements(self):
        """(class index, polyline) for every map element."""
        for k, group in enumerate((self.dividers, self.boundaries, self.crossings)):
            for pts in group:
                yield k, pts


def left_normals(ref: np.ndarray) -> np.ndarray:
    """Unit normals (P, 2) to the left of a polyline's direction at each of its points."""
    t = np.empty_like(ref)  # np.gradient(ref, axis=0), without its Python overhead
    t[1:-1] = (ref[2:] - ref[:-2]) / 2.0
    t[0], t[-1] = ref[1] - ref[0], ref[-1] - ref[-2]
    t /= vector_lengths(t)[:, None]
    out = np.empty_like(t)
    out[:, 0], out[:, 1] = -t[:, 1], t[:, 0]
    return out


def offset(ref: np.ndarray, d: float, normals: np.ndarray | None = None) -> np.ndarray:
    """Polyline offset by d metres to the left of its direction (normals: its left_normals, if known)."""
    return ref + d * (left_normals(ref) if normals is None else normals)


def add_road(m: RoadMap, ref: np.ndarray, n_fwd: int, n_bwd: int, boundary_left=True, boundary_right=True):
    """A two-way road along the dense reference line: n_fwd lanes to its right in its direction,
    n_bwd to its left against it. Returns (forward lane ids right->left... from the centre outwards, backward ids)."""
    w = LANE_WIDTH
    normals = left_normals(ref)  # every line of the road is offset from ref
    fwd = [m.add_lane(offset(ref, -(k + 0.5) * w, normals)) for k in range(n_fwd)]          # k=0 next to the centre
    bwd = [m.add_lane(offset(ref, (k + 0.5) * w, normals)[::-1]) for k in range(n_bwd)]
    for group in (fwd, bwd):  # neighbours: the lane nearer the centre is the left one
        for k, lane in enumerate(group):
            left = group[k - 1] if k > 0 else -1
            right = group[k + 1] if k + 1 < len(group) else -1
            m.lanes[lane].neighbours = (left, right)
    for k in range(-n_fwd + 1, n_bwd):  # dividers between adjacent lanes, the centre line included
        if not (k == 0 and (n_fwd == 0 or n_bwd == 0)):
            m.dividers.append(offset(ref, k * w, normals))
    left_edge, right_edge = offset(ref, n_bwd * w, normals), offset(ref, -n_fwd * w, normals)
    if boundary_left:
        m.boundaries.append(left_edge)
    if boundary_right:
        m.boundaries.append(right_edge)
    m.drivable.append(np.concatenate([right_edge, left_edge[::-1]]))
    m.sidewalks += [offset(ref, n_bwd * w + 1.5, normals), offset(ref, -n_fwd * w - 1.5, normals)]
    return fwd, bwd


def line(p0, p1, step=1.0) -> np.ndarray:
    return densify(np.array([p0, p1], float), step)


def bezier(p0, p1, p2, n=30) -> np.ndarray:
    t = np.linspace(0, 1, n)[:, None]
    p0, p1, p2 = (np.asarray(p, float) for p in (p0, p1, p2))
    return (1 - t) ** 2 * p0 + 2 * (1 - t) * t * p1 + t ** 2 * p2


def crossing(centre, direction, length, width=3.0) -> np.ndarray:
    """Rectangle of a pedestrian crossing: `length` across the road (along `direction`), `width` along it."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    n = np.array([-d[1], d[0]])
    c = np.asarray(centre, float)
    corners = [c - d * length / 2 - n * width / 2, c + d * length / 2 - n * width / 2,
               c + d * length / 2 + n * width / 2, c - d * length / 2 + n * width / 2]
    return np.array(corners + corners[:1])


def straight(rng) -> RoadMap:
    m = RoadMap("straight")
    n_fwd, n_bwd = int(rng.integers(1, 4)), int(rng.integers(1, 3))
    fwd, _ = add_road(m, line((-REACH, 0), (REACH, 0)), n_fwd, n_bwd)
    m.ego_starts = [(lane, REACH - 10, REACH + 10) for lane in fwd]
    m.speed_limit = float(rng.uniform(9, 15))
    if rng.random() < 0.5:  # a mid-block crossing ahead of the ego
        x = float(rng.uniform(12, 35))
        m.crossings.append(crossing((x, (n_bwd - n_fwd) * LANE_WIDTH / 2), (0, 1), (n_fwd + n_bwd) * LANE_WIDTH))
    return m


def curve(rng) -> RoadMap:
    m = RoadMap("curve")
    radius = float(rng.uniform(30, 90))
    sign = 1.0 if rng.random() < 0.5 else -1.0  # left or right bend
    angle = np.linspace(0, np.pi / 2, max(20, int(radius * np.pi / 2)))
    arc = np.stack([radius * np.sin(angle), sign * radius * (1 - np.cos(angle))], axis=1)
    lead_in = line((-REACH, 0), (0, 0))
    exit_dir = np.array([0.0, sign])
    lead_out = line(arc[-1], arc[-1] + REACH * exit_dir)
    ref = densify(np.concatenate([lead_in[:-1], arc[:-1], lead_out]), 1.0)
    fwd, _ = add_road(m, ref, int(rng.integers(1, 3)), int(rng.integers(1, 3)))
    m.ego_starts = [(lane, REACH - 30, REACH + 5) for lane in fwd]
    m.speed_limit = float(rng.uniform(9, 14))
    return m


_JUNCTIONS: dict[tuple, tuple] = {}  # _junction's arguments -> (the RoadMap it built, incoming, outgoing)


def _junction(m: RoadMap, arms: list, n_lanes: int, lights: bool, with_crossings: bool):
    """The junction's lanes and map elements put on the empty road map m: a junction is a function
    of these arguments alone (it draws nothing), so each is built once per process and its lanes
    and elements are shared by every scene that has it (nothing changes them once built).
    Returns (incoming, outgoing) lane ids per arm."""
    key = (tuple(map(tuple, arms)), n_lanes, lights, with_crossings)
    if key not in _JUNCTIONS:
        built = RoadMap(m.layout)
        _JUNCTIONS[key] = (built, *_build_junction(built, arms, n_lanes, lights, with_crossings))
    built, incoming, outgoing = _JUNCTIONS[key]
    for name in ("lanes", "dividers", "boundaries", "crossings", "drivable", "sidewalks"):
        setattr(m, name, list(getattr(built, name)))
    m.n_light_groups = built.n_light_groups
    return incoming, outgoing


def _build_junction(m: RoadMap, arms: list, n_lanes: int, lights: bool, with_crossings: bool):
    """Arms meeting at the origin; each arm is a unit vector pointing away from the centre.
    Incoming lanes end at the box edge, outgoing ones start there; connectors join them."""
    w = LANE_WIDTH
    half = n_lanes * w + 2.0
    stop_back = 5.0 if with_crossings else 1.0
    incoming, outgoing = {}, {}
    for a, u in enumerate(arms):
        u = np.asarray(u, float)
        # reference line of the arm runs towards the centre: lanes to its right come in
        ref = line(u * REACH, u * half)
        fwd, bwd = add_road(m, ref, n_lanes, n_lanes)
        incoming[a], outgoing[a] = fwd, bwd
        for lane in fwd:
            length = m.lanes[lane].arc_length[-1]
            m.lanes[lane].stop_s = length - stop_back
            m.lanes[lane].light_group = (a % 2) if lights else -1
        if with_crossings:
            m.crossings.append(crossing(u * (half + 2.5), (-u[1], u[0]), 2 * n_lanes * w))
    m.drivable.append(np.array([[-half, -half], [half, -half], [half, half], [-half, half]], float))
    m.n_light_groups = 2 if lights else 0
    heading = {a: -np.asarray(u, float) for a, u in enumerate(arms)}  # direction of travel into the box
    for a in incoming:
        for b in outgoing:
            if a == b:
                continue
            cross_z = heading[a][0] * arms[b][1] - heading[a][1] * arms[b][0]
            turn = "straight" if abs(cross_z) < 0.5 else ("left" if cross_z > 0 else "right")
            k_in = {"left": [0], "right": [n_lanes - 1], "straight": list(range(n_lanes))}[turn]
            for k in k_in:  # left turns keep to the leftmost lanes, right turns to the rightmost
                out_lane = outgoing[b][k]
                p0, p2 = m.lanes[incoming[a][k]].centre[-1], m.lanes[out_lane].centre[0]
                if turn == "straight":
                    conn = line(p0, p2)
                else:  # quadratic Bezier through the meeting point of the two lanes' tangents
                    d0, d2 = heading[a], np.asarray(arms[b], float)
                    t = np.linalg.solve(np.stack([d0, -d2], axis=1), p2 - p0)[0]
                    conn = bezier(p0, p0 + t * d0, p2)
                c = m.add_lane(conn, turn=turn, successors=[out_lane])
                m.lanes[incoming[a][k]].successors.append(c)
    return incoming, outgoing


def intersection(rng) -> RoadMap:
    m = RoadMap("intersection")
    incoming, _ = _junction(m, [(-1, 0), (0, -1), (1, 0), (0, 1)], int(rng.integers(1, 3)),
                            lights=True, with_crossings=True)
    m.ego_starts = [(lane, m.lanes[lane].stop_s - 18, m.lanes[lane].stop_s + 12) for lane in incoming[0]]
    m.speed_limit = float(rng.uniform(8, 13))
    return m


def t_junction(rng) -> RoadMap:
    m = RoadMap("t_junction")
    incoming, _ = _junction(m, [(-1, 0), (0, -1), (0, 1)], 1, lights=False,
                            with_crossings=rng.random() < 0.5)
    side = incoming[0][0]  # the ego comes up the side road and turns onto the main road
    m.ego_starts = [(side, m.lanes[side].stop_s - 12, m.lanes[side].stop_s + 10)]
    m.speed_limit = float(rng.uniform(7, 12))
    return m


def merge(rng) -> RoadMap:
    """Main road along x; an on-ramp from the right runs parallel as an acceleration lane, then
    tapers into the rightmost lane, where it ends."""
    m = RoadMap("merge")
    w = LANE_WIDTH
    n_fwd = int(rng.integers(1, 3))
    fwd, _ = add_road(m, line((-REACH, 0), (REACH, 0)), n_fwd, int(rng.integers(1, 3)), boundary_right=False)
    y_main = -(n_fwd - 0.5) * w   # centre of the rightmost main lane
    y_acc = y_main - w            # centre of the acceleration lane
    x_par, x_end = float(rng.uniform(-25, 0)), float(rng.uniform(25, 45))
    ramp_in = bezier((x_par - 90, y_acc - 30), (x_par - 30, y_acc), (x_par, y_acc), 60)
    s = np.linspace(0, 1, 40)
    blend = 0.5 - 0.5 * np.cos(np.pi * s)
    taper = np.stack([x_end + 30 * s, y_acc + blend * w], axis=1)
    ramp = np.concatenate([ramp_in[:-1], line((x_par, y_acc), (x_end, y_acc))[:-1], taper])
    rightmost = fwd[-1]
    r = m.add_lane(ramp, successors=[rightmost])  # the ramp ends on the rightmost lane
    m.lanes[r].neighbours = (rightmost, -1)
    m.lanes[rightmost].neighbours = (m.lanes[rightmost].neighbours[0], -1)
    ramp_dense = densify(ramp, 1.0)
    ramp_normals = left_normals(ramp_dense)
    ramp_right = offset(ramp_dense, -w / 2, ramp_normals)
    ramp_left = offset(ramp_dense, w / 2, ramp_normals)
    m.drivable.append(np.concatenate([ramp_right, ramp_left[::-1]]))
    edge = -n_fwd * w
    m.boundaries += [ramp_right, line((-REACH, edge), (x_par - 10, edge)), line((x_end + 30, edge), (REACH, edge))]
    m.boundaries.append(offset(densify(ramp_in, 1.0), w / 2))
    m.dividers.append(line((x_par, edge), (x_end, edge)))
    m.sidewalks.append(offset(ramp_dense, -w / 2 - 1.5, ramp_normals))
    s_par = m.lanes[r].arc_length[np.argmin(np.abs(m.lanes[r].centre[:, 0] - x_par))]
    m.ego_starts = [(r, s_par - 5, s_par + 20), (rightmost, REACH - 5 + x_par, REACH + 15 + x_par)]
    m.speed_limit = float(rng.uniform(10, 15))
    return m


BUILDERS = {"straight": straight, "curve": curve, "intersection": intersection,
            "t_junction": t_junction, "merge": merge}
