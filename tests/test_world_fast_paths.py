"""The world generator's fast paths against the straightforward code they replace: the same
world to the bit (benchmarks/world_hashes.py checks the whole generator; these check each piece)."""
import numpy as np
import pytest

from uniuncer_mini.geometry import vector_lengths
from uniuncer_mini.world import roads, scenario, traffic
from uniuncer_mini.world.config import WorldConfig
from uniuncer_mini.world.dataset import generate, generate_scenes, stack
from uniuncer_mini.world.observe import _shifted
from uniuncer_mini.world.sensor import SAMPLE_SPACING, Raster
from uniuncer_mini.world.traffic import PATH_STEP


def all_pairs_corridor_gaps(lay, win_pts, box, win, s, obs_xy, obs_vel, obs_half_w, obs_half_l, half_width, half_length):
    """traffic._corridor_gaps measuring every (vehicle, obstacle) pair against every window point."""
    pv, po = lay.pair_vehicle, lay.pair_obstacle
    dx = win_pts[pv, :, 0] - obs_xy[po, 0, None]
    dy = win_pts[pv, :, 1] - obs_xy[po, 1, None]
    d2 = dx * dx + dy * dy
    k = d2.argmin(axis=1)
    along = win[pv, k] * PATH_STEP - s[pv]
    inside = (np.sqrt(d2.min(axis=1)) < half_width[pv] + obs_half_w[po]) & (along > 0) & ~lay.pair_self
    gaps = np.where(inside, along - half_length[pv] - obs_half_l[po], np.inf)
    return traffic._nearest_in_corridor(lay, gaps, k, win_pts, obs_vel)


def all_points_anticipated_gaps(lay, win_pts, box, win, s, xy, heading, v, obs_xy, obs_vel, obs_half_w, obs_half_l,
                                half_width, half_length, taus):
    """traffic._anticipated_gaps measuring every anticipated point against every window point."""
    ego = lay.veh_start
    watched = []
    for e, o0, no in zip(ego, lay.obs_start, lay.n_obs):
        others = o0 + 1 + np.arange(no - 1)
        watched.append(others[((obs_xy[others] - xy[e]) @ heading[e]) > 0])
    scene = np.repeat(np.arange(len(ego)), [len(w) * len(taus) for w in watched])
    watched = np.concatenate(watched).astype(int)
    pts = (obs_xy[watched, None] + taus[:, None] * obs_vel[watched, None]).reshape(-1, 2)
    reach = (np.maximum(v[ego], 4.0)[:, None] * (taus + 1.0) + 6.0)[scene, np.tile(np.arange(len(taus)), len(watched))]
    e = ego[scene]
    dx = win_pts[e, :, 0] - pts[:, 0, None]
    dy = win_pts[e, :, 1] - pts[:, 1, None]
    d2 = dx * dx + dy * dy
    along = win[e, d2.argmin(axis=1)] * PATH_STEP - s[e]
    inside = ((np.sqrt(d2.min(axis=1)) < half_width[scene] + obs_half_w[watched].repeat(len(taus)))
              & (along > 0) & (along < reach))
    gaps = np.where(inside, along - half_length[scene] - obs_half_l[watched].repeat(len(taus)), np.inf)
    nearest = np.full(len(ego), np.inf)
    np.minimum.at(nearest, scene, gaps)
    return np.maximum(nearest, 0.05)


def test_traffic_with_the_pairs_in_reach_is_the_traffic_with_all_pairs(monkeypatch):
    rngs = lambda: [np.random.default_rng([7, 0, i]) for i in range(24)]  # noqa: E731
    fast = scenario.build_scenes(WorldConfig(), rngs())
    monkeypatch.setattr(traffic, "_corridor_gaps", all_pairs_corridor_gaps)
    monkeypatch.setattr(traffic, "_anticipated_gaps", all_points_anticipated_gaps)
    reference = scenario.build_scenes(WorldConfig(), rngs())
    for a, b in zip(fast, reference):
        np.testing.assert_array_equal(a.ego, b.ego)
        np.testing.assert_array_equal(a.agents, b.agents)
        assert a.attempts == b.attempts


@pytest.mark.parametrize("shape, axis", [((7,), 0), ((9, 2), 0), ((5, 4), 1), ((0, 4), 1), ((1,), 0)])
def test_shifted_is_roll_by_one(shape, axis):
    x = np.random.default_rng(0).normal(size=shape)
    for by in (1, -1):
        np.testing.assert_array_equal(_shifted(x, by, axis), np.roll(x, by, axis))


def test_picks_are_generator_choice_on_the_same_stream():
    a, b = np.random.default_rng(3), np.random.default_rng(3)
    near = np.arange(5, 45)
    for _ in range(2000):
        assert scenario._vehicle_class(a) == b.choice(["car", "truck", "cyclist"], p=[0.75, 0.13, 0.12])
        assert scenario._pick(a, ("brake", "pedestrian", "cut_in")) == b.choice(["brake", "pedestrian", "cut_in"])
        assert scenario._pick(a, near) == b.choice(near)
    assert a.random() == b.random()


@pytest.mark.parametrize("builder", [roads.intersection, roads.t_junction])
def test_a_shared_junction_is_the_junction_built_anew(builder, monkeypatch):
    cached = [builder(np.random.default_rng(i)) for i in range(6)]
    monkeypatch.setattr(roads, "_JUNCTIONS", {})
    for i, road in enumerate(cached):
        fresh = builder(np.random.default_rng(i))
        roads._JUNCTIONS.clear()
        assert [ln.successors for ln in road.lanes] == [ln.successors for ln in fresh.lanes]
        assert (road.ego_starts, road.speed_limit, road.n_light_groups) == (fresh.ego_starts, fresh.speed_limit, fresh.n_light_groups)
        for name in ("dividers", "boundaries", "crossings", "drivable", "sidewalks"):
            for x, y in zip(getattr(road, name), getattr(fresh, name), strict=True):
                np.testing.assert_array_equal(x, y)
        for x, y in zip(road.lanes, fresh.lanes, strict=True):
            np.testing.assert_array_equal(x.centre, y.centre)
            assert (x.turn, x.stop_s, x.light_group) == (y.turn, y.stop_s, y.light_group)


@pytest.mark.parametrize("workers", [1, 2])
def test_scenes_written_in_place_are_the_stacked_chunks(workers):
    """generate's workers write each scene into the dataset's (shared) arrays; the oracle is what
    it did before: every chunk of 50 scenes generated, stacked (stack's casts) and concatenated."""
    cfg, n = WorldConfig(), 120
    chunks = [stack(generate_scenes(cfg, 9, "stage2", range(a, min(n, a + 50)))) for a in range(0, n, 50)]
    data = generate(cfg, n, 9, "stage2", workers=workers, progress=False)
    assert set(data) == set(chunks[0]) | {"scene_index"}
    for k in chunks[0]:
        expected = np.concatenate([c[k] for c in chunks])
        assert data[k].dtype == expected.dtype and data[k].shape == expected.shape, k
        np.testing.assert_array_equal(data[k], expected, err_msg=k)


def segment_samples(a, b, weight_a, weight_b=None):
    """The samples of sensor.Raster.segments as it made them call by call: (points, weights)."""
    d = b - a
    n = np.maximum(1, np.ceil(vector_lengths(d) / SAMPLE_SPACING).astype(int))
    seg = np.arange(len(a)).repeat(n)
    frac = (np.arange(len(seg)) - (n.cumsum() - n)[seg]) / n[seg]
    wa = np.broadcast_to(np.asarray(weight_a, float), len(a))[seg]
    wb = wa if weight_b is None else np.broadcast_to(np.asarray(weight_b, float), len(a))[seg]
    return a[seg] + d[seg] * frac[:, None], wa + (wb - wa) * frac


def test_raster_samples_all_calls_at_once_as_call_by_call():
    """Raster samples its recorded segments and points together; the oracle samples each call on its
    own, in its points' own dtype (float32 vertices among float64 ones), points taken as they are."""
    rng = np.random.default_rng(3)
    r, want = Raster(WorldConfig()), []
    for k in range(6):
        dtype = np.float32 if k % 2 else np.float64
        a, b = rng.uniform(-20, 30, (2, 7, 2)).astype(dtype)
        b[0] = a[0]  # a segment of no length
        wa, wb = rng.uniform(0.05, 1, (2, 7))
        r.segments(k, a, b, wa, wb if k % 3 else None)
        want.append((k, *segment_samples(a, b, wa, wb if k % 3 else None)))
        pts = rng.uniform(-20, 30, (3, 2))
        r.points(k + 1, pts, 0.5)
        want.append((k + 1, pts, np.full(3, 0.5)))
    channel, pts, wts = r._samples()
    assert channel.tolist() == [c for c, p, _ in want for _ in p]
    assert pts.tobytes() == np.concatenate([p.astype(float) for _, p, _ in want]).tobytes()
    assert wts.tobytes() == np.concatenate([w for _, _, w in want]).tobytes()
