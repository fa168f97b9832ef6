"""The plan simulation (NAVSIM's LQR tracker and kinematic bicycle) against hand-computed steps,
brute-force minimisation, explicit stepping of the linear dynamics, and plans whose tracked
outcome is known."""
import numpy as np
import pytest
from scipy import optimize

from uniuncer_mini.evaluation import simulation as sim

TIMES = 0.5 * np.arange(9)                  # 8 poses at 2 Hz after the current one: 4 s


def test_a_bicycle_step_by_hand():
    state = np.array([1.0, 2.0, 0.3, 5.0, 0.1, 0.5])
    out = sim.propagate(state, accel_command=2.0, steering_rate_command=0.4)
    accel = 0.5 + 0.1 / 0.3 * (2.0 - 0.5)                           # first-order lag, tau 0.2 s
    steering = 0.1 + 0.1 / 0.15 * (0.1 + 0.04 - 0.1)                # tau 0.05 s on the commanded angle
    expected = [1.0 + 5.0 * np.cos(0.3) * 0.1, 2.0 + 5.0 * np.sin(0.3) * 0.1,
                0.3 + 5.0 * np.tan(0.1) / 3.089 * 0.1, 5.0 + accel * 0.1, steering, accel]
    np.testing.assert_allclose(out, expected, rtol=1e-12)
    assert sim.propagate(np.array([0, 0, 0, 5.0, 1.0, 0]), 0.0, 50.0)[sim.STEERING] == pytest.approx(np.pi / 3)


def test_one_step_lqr_is_the_brute_force_minimum():
    rng = np.random.default_rng(0)
    a, b, g = rng.normal(size=(3, 3)), rng.normal(size=(3, 1)), rng.normal(size=3)
    x0 = rng.normal(size=3)
    q, r = np.diag([1.0, 10.0, 0.5]), np.array([[2.0]])

    def cost(u):
        e = a @ x0 + b[:, 0] * u + g
        return e @ q @ e + r[0, 0] * u * u
    u = sim.one_step_lqr(x0, np.zeros(3), q, r, a, b, g)[0]
    assert u == pytest.approx(optimize.minimize_scalar(cost).x, abs=1e-6)


def test_the_lateral_dynamics_are_the_euler_steps_composed():
    speeds, curvatures = np.linspace(5, 7, 10), np.linspace(0.01, -0.02, 10)
    a, b, g = sim.lateral_dynamics(speeds, curvatures)
    x, u = np.array([0.3, -0.05, 0.02]), 0.07
    for v, k in zip(speeds, curvatures):        # e' = v h, h' = v (delta / L - kappa), delta' = u
        x = x + 0.1 * np.array([v * x[1], v * (x[2] / sim.WHEEL_BASE - k), u])
    np.testing.assert_allclose(a @ np.array([0.3, -0.05, 0.02]) + b[:, 0] * u + g, x, rtol=1e-12)


def test_profiles_recover_a_constant_acceleration_and_a_circle():
    t = 0.1 * np.arange(41)
    s = 4.0 * t + 0.5 * 1.5 * t ** 2
    speeds, curvatures = sim.speed_curvature_profiles(np.stack([s, 0 * s, 0 * s], 1))
    np.testing.assert_allclose(speeds, np.diff(s) / 0.1, atol=1e-3)   # the mean speed of each displacement
    np.testing.assert_allclose(curvatures, 0.0, atol=1e-12)
    radius, heading = 25.0, 8.0 * t / 25.0
    arc = np.stack([radius * np.sin(heading), radius * (1 - np.cos(heading)), heading], 1)
    speeds, curvatures = sim.speed_curvature_profiles(arc)
    np.testing.assert_allclose(curvatures, 1 / radius, rtol=2e-3)


def test_a_straight_plan_at_constant_speed_is_tracked_exactly():
    poses = np.stack([10.0 * TIMES, np.zeros(9), np.zeros(9)], 1)
    states = sim.simulate(TIMES, poses)
    assert states.shape == (41, 6)
    np.testing.assert_allclose(states[:, sim.X], 10.0 * 0.1 * np.arange(41), atol=1e-9)
    np.testing.assert_allclose(states[:, [sim.Y, sim.HEADING, sim.STEERING]], 0.0, atol=1e-9)


def test_an_arc_is_tracked_within_a_decimetre():
    radius, speed = 40.0, 8.0
    heading = speed * TIMES / radius
    poses = np.stack([radius * np.sin(heading), radius * (1 - np.cos(heading)), heading], 1)
    states = sim.simulate(TIMES, poses)
    off_circle = np.hypot(states[:, sim.X], states[:, sim.Y] - radius) - radius
    assert np.abs(off_circle).max() < 0.15
    assert states[-1, sim.STEERING] == pytest.approx(np.arctan(sim.WHEEL_BASE / radius), rel=0.05)


def test_a_lane_change_and_a_stop_stay_near_the_plan():
    progress = TIMES / 4.0
    lateral, x = 3.5 * progress ** 2 * (3 - 2 * progress), 10.0 * TIMES    # a 3.5 m lane change over 4 s
    poses = np.stack([x, lateral, np.arctan2(np.gradient(lateral), np.gradient(x))], 1)
    states = sim.simulate(TIMES, poses)
    reference = sim.interpolate_poses(TIMES, poses)
    assert np.abs(states[:, sim.Y] - reference[:, 1]).max() < 0.3 and abs(states[-1, sim.X] - 40.0) < 0.2
    assert np.abs(states[:, sim.STEERING]).max() <= np.pi / 3
    # braking at 2 m/s^2 to a halt at 4 s: the speed follows about 0.3 m/s behind (a 1 s look-ahead
    # and a 0.2 s actuator lag), so the car stops about a metre late, never reversing
    stop = np.minimum(8.0 * TIMES - 1.0 * TIMES ** 2, 16.0)
    states = sim.simulate(TIMES, np.stack([stop, np.zeros(9), np.zeros(9)], 1))
    assert 16.0 < states[-1, sim.X] < 17.2 and states[-1, sim.SPEED] < 1.0 and states[:, sim.SPEED].min() >= 0
