"""Cubic-spline smoothing and time-parameterisation of expert joint paths (M-piNets/atob style).

An expert path (a few joint waypoints) becomes a clamped cubic spline over chord length,
resampled at exactly `n_waypoints` (50) uniformly spaced times. The duration is the shortest
one for which the Franka velocity and acceleration limits both hold on a dense sampling of
the spline; endpoints are kept exactly and start/end at rest. A trajectory is rejected
(`ok=False`, with a reason) when a step would exceed `max_step` rad or, given a checker, when
the smoothed path collides or leaves the joint limits.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.interpolate import CubicSpline

#: Franka joint velocity limits (rad/s) and acceleration limits (rad/s^2), joints 1..7.
VEL_LIMITS = np.array([2.175] * 4 + [2.61] * 3)
ACC_LIMITS = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])


@dataclasses.dataclass(frozen=True)
class SmoothedPath:
    """waypoints float64 [n, 7] (rad) at times [n] (s, uniform from 0 to duration)."""

    waypoints: np.ndarray
    times: np.ndarray
    duration: float
    ok: bool
    reason: str


def smooth_path(
    path,
    checker=None,
    n_waypoints: int = 50,
    max_step: float = 0.1,
    vel_limits=VEL_LIMITS,
    acc_limits=ACC_LIMITS,
    dense: int = 2000,
) -> SmoothedPath:
    """Smooths a joint path [T, 7] (rad, T >= 2) to `n_waypoints` time-parameterised waypoints.

    `checker`: optional `CollisionChecker`; the result is then rejected when the
    piecewise-linear smoothed path is not free at the checker's resolution.
    """
    path = np.asarray(path, np.float64).reshape(-1, 7)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-9])
    path = path[keep]
    if len(path) == 1:  # start == goal: stay put
        wps = np.repeat(path, n_waypoints, 0)
        return SmoothedPath(wps, np.zeros(n_waypoints), 0.0, True, "")
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    s = s / s[-1]
    spline = CubicSpline(s, path, bc_type="clamped", axis=0)
    u = np.linspace(0.0, 1.0, dense)
    d1 = np.abs(spline(u, 1)).max(0)  # dq/du per joint
    d2 = np.abs(spline(u, 2)).max(0)  # d2q/du2
    # q(t) = spline(t / T): velocity d1 / T, acceleration d2 / T^2.
    duration = float(max(np.max(d1 / vel_limits), np.sqrt(np.max(d2 / acc_limits)), 1e-6))
    # Dense maxima can miss the true peak slightly: a 1% pad keeps both limits.
    duration *= 1.01
    tu = np.linspace(0.0, 1.0, n_waypoints)
    wps = spline(tu)
    wps[0], wps[-1] = path[0], path[-1]
    times = tu * duration
    step = np.abs(np.diff(wps, axis=0)).max()
    reason = ""
    if step > max_step:
        reason = f"step {step:.3f} rad > max_step {max_step}"
    elif checker is not None and not checker.check_path(wps):
        reason = "smoothed path collides or leaves the joint limits"
    return SmoothedPath(wps, times, duration, reason == "", reason)
