"""Simulation of a plan as NAVSIM scores it (REFERENCE.md section 5, after nuPlan's LQR tracker
and kinematic bicycle model): the plan's poses are interpolated to 0.1 s and tracked by a
decoupled LQR driving a rear-axle kinematic bicycle with lagged actuators; what a scorer reads is
the tracked states, not the raw plan.

A state is one row [x, y, heading, speed, steering angle, acceleration] of the rear axle, in
metres, radians, m/s and m/s^2. The tracker looks HORIZON steps (1 s) ahead:
- longitudinal: one acceleration, held over the horizon, to reach the reference speed at its end
  (Q_LONGITUDINAL on the speed error, R_LONGITUDINAL on the acceleration);
- lateral: one steering rate, held over the horizon, on the linear time-varying error dynamics
  [lateral error, heading error, steering angle] along the reference's curvature (Q_LATERAL,
  R_LATERAL); near a stop a proportional speed controller takes over.
The reference's speed and curvature come from the interpolated poses by regularised least squares
(a jerk penalty on the speeds, a curvature-rate penalty on the curvatures).
"""
from __future__ import annotations

import numpy as np

DT = 0.1                                    # s, simulation and tracking step
WHEEL_BASE = 3.089                          # m, nuPlan's vehicle (a Chrysler Pacifica)
MAX_STEERING = np.pi / 3                    # rad
ACCEL_LAG, STEERING_LAG = 0.2, 0.05         # s, first-order time constants of the actuators
HORIZON = 10                                # tracking look-ahead, in steps
Q_LONGITUDINAL, R_LONGITUDINAL = 10.0, 1.0
Q_LATERAL, R_LATERAL = np.diag([1.0, 10.0, 0.0]), np.array([[1.0]])
JERK_PENALTY, CURVATURE_RATE_PENALTY = 1e-4, 1e-2
STOPPING_SPEED, STOPPING_GAIN = 0.2, 0.5    # m/s, 1/s: below this speed a P controller stops the car
X, Y, HEADING, SPEED, STEERING, ACCEL = range(6)


def wrap_angle(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def interpolate_poses(times: np.ndarray, poses: np.ndarray, dt: float = DT) -> np.ndarray:
    """Poses (N, 3) [x, y, heading] at increasing times (N,) -> poses every dt from times[0] to
    times[-1]; heading interpolated along its unwrapped path."""
    out_times = times[0] + dt * np.arange(round((times[-1] - times[0]) / dt) + 1)
    heading = np.unwrap(poses[:, 2])
    return np.stack([np.interp(out_times, times, poses[:, 0]), np.interp(out_times, times, poses[:, 1]),
                     wrap_angle(np.interp(out_times, times, heading))], 1)


def _ridge(design: np.ndarray, target: np.ndarray, penalty: np.ndarray) -> np.ndarray:
    """argmin_z ||design z - target||^2 + ||penalty z||^2."""
    a = np.concatenate([design, penalty])
    return np.linalg.lstsq(a, np.concatenate([target, np.zeros(len(penalty))]), rcond=None)[0]


def _integrator(n: int, dt: float) -> np.ndarray:
    """(n, n) map of [initial value, n - 1 rates] to the n values of a profile integrated with dt."""
    m = np.tril(np.full((n, n), dt), -1)[:, :-1]
    return np.concatenate([np.ones((n, 1)), m], 1)


def speed_curvature_profiles(poses: np.ndarray, dt: float = DT) -> tuple[np.ndarray, np.ndarray]:
    """Poses every dt (N, 3) -> (speeds, curvatures), each (N - 1,), one per displacement: the
    speeds fit the displacements along the headings with a penalty on jerk, the curvatures fit the
    heading changes at those speeds with a penalty on the curvature rate."""
    n = len(poses) - 1
    steps = _integrator(n, dt)
    cos, sin = np.cos(poses[:-1, 2]), np.sin(poses[:-1, 2])
    design = np.concatenate([dt * cos[:, None] * steps, dt * sin[:, None] * steps])
    displacement = np.diff(poses[:, :2], axis=0)
    # unknowns [initial value, n - 1 rates]: jerk penalises differences of the accelerations,
    # the curvature fit the curvature rates (and, barely, the initial curvature)
    jerk = np.sqrt(JERK_PENALTY) / dt * (np.eye(n, k=2) - np.eye(n, k=1))[:max(n - 2, 0)]
    speeds = steps @ _ridge(design, np.concatenate([displacement[:, 0], displacement[:, 1]]), jerk)
    rate = np.diag([1e-5] + [np.sqrt(CURVATURE_RATE_PENALTY)] * (n - 1))
    heading_change = wrap_angle(np.diff(poses[:, 2]))
    curvatures = steps @ _ridge(dt * speeds[:, None] * steps, heading_change, rate)
    return speeds, curvatures


def one_step_lqr(state, reference, q, r, a, b, g, angle_indices=()) -> np.ndarray:
    """The input u minimising |a state + b u + g - reference|_q^2 + |u|_r^2 (angles wrapped)."""
    error = a @ state + g - reference
    error[list(angle_indices)] = wrap_angle(error[list(angle_indices)])
    return -np.linalg.solve(b.T @ q @ b + r, b.T @ q @ error)


def lateral_dynamics(speeds: np.ndarray, curvatures: np.ndarray, dt: float = DT):
    """(A, B, g) of the lateral error state after len(speeds) Euler steps holding one steering
    rate: x_N = A x_0 + B u + g, x = [lateral error, heading error, steering angle]."""
    a, b, g = np.eye(3), np.zeros((3, 1)), np.zeros(3)
    step_input = np.array([[0.0], [0.0], [dt]])
    for v, k in zip(speeds, curvatures):
        step = np.eye(3)
        step[0, 1], step[1, 2] = v * dt, v * dt / WHEEL_BASE
        a, b, g = step @ a, step @ b + step_input, step @ g + np.array([0.0, -v * k * dt, 0.0])
    return a, b, g


def track(state: np.ndarray, reference: np.ndarray, speeds: np.ndarray, curvatures: np.ndarray, step: int,
          dt: float = DT) -> tuple[float, float]:
    """(acceleration, steering rate) commands at simulation step `step` for the state, tracking the
    reference poses every dt (with their fitted speeds and curvatures)."""
    last = len(speeds) - 1
    ahead = min(step + HORIZON, last)
    target_speed = speeds[ahead]
    if target_speed <= STOPPING_SPEED and state[SPEED] <= STOPPING_SPEED:
        return -STOPPING_GAIN * (state[SPEED] - target_speed), 0.0
    accel = one_step_lqr(state[[SPEED]], np.array([target_speed]), np.array([[Q_LONGITUDINAL]]),
                         np.array([[R_LONGITUDINAL]]), np.eye(1), np.array([[HORIZON * dt]]), np.zeros(1))[0]
    dx, dy = state[X] - reference[step, 0], state[Y] - reference[step, 1]
    h = reference[step, 2]
    lateral = np.array([-dx * np.sin(h) + dy * np.cos(h), wrap_angle(state[HEADING] - h), state[STEERING]])
    window = np.minimum(step + np.arange(HORIZON), last)
    profile = state[SPEED] + accel * dt * np.arange(HORIZON)
    a, b, g = lateral_dynamics(profile, curvatures[window], dt)
    steering_rate = one_step_lqr(lateral, np.zeros(3), Q_LATERAL, R_LATERAL, a, b, g, (1, 2))[0]
    return float(accel), float(steering_rate)


def propagate(state: np.ndarray, accel_command: float, steering_rate_command: float, dt: float = DT) -> np.ndarray:
    """One explicit Euler step of the rear-axle kinematic bicycle, its actuators lagging the
    commands by first-order filters, the steering angle within +-MAX_STEERING."""
    accel = state[ACCEL] + dt / (dt + ACCEL_LAG) * (accel_command - state[ACCEL])
    steering_command = state[STEERING] + steering_rate_command * dt
    steering = state[STEERING] + dt / (dt + STEERING_LAG) * (steering_command - state[STEERING])
    x, y, heading, speed = state[X], state[Y], state[HEADING], state[SPEED]
    return np.array([x + speed * np.cos(heading) * dt, y + speed * np.sin(heading) * dt,
                     wrap_angle(heading + speed * np.tan(state[STEERING]) / WHEEL_BASE * dt),
                     speed + accel * dt, np.clip(steering, -MAX_STEERING, MAX_STEERING), accel])


def simulate(times: np.ndarray, poses: np.ndarray, initial: np.ndarray | None = None, dt: float = DT) -> np.ndarray:
    """Track the plan (poses (N, 3) at times (N,), the first the ego's pose now) from `initial`
    (default: on the plan, at its fitted speed and curvature, not accelerating) -> the states
    (steps + 1, 6) every dt until the plan's last time."""
    reference = interpolate_poses(times, poses, dt)
    speeds, curvatures = speed_curvature_profiles(reference, dt)
    if initial is None:
        initial = np.array([*reference[0], speeds[0], np.arctan(curvatures[0] * WHEEL_BASE), 0.0])
    states = [np.asarray(initial, float)]
    for step in range(len(reference) - 1):
        states.append(propagate(states[-1], *track(states[-1], reference, speeds, curvatures, step, dt), dt))
    return np.stack(states)
