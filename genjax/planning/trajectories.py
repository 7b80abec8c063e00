"""Trajectory records for Neural MP data: hindsight relabelling and reversal.

Every expert trajectory is stored twice, forward and reversed (start and goal swapped,
waypoints reversed), which doubles the data (thesis ch.5). Relabelling makes the goal the
state the trajectory actually reached, so approximate plans are still correct demonstrations.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """start [7], goal [7], waypoints [T, 7] (rad); `relabelled` marks a hindsight goal."""

    start: np.ndarray
    goal: np.ndarray
    waypoints: np.ndarray
    relabelled: bool = False
    reversed: bool = False


def relabel(traj: Trajectory) -> Trajectory:
    """The goal becomes the reached (last) waypoint; `relabelled` is set when it changed."""
    reached = np.array(traj.waypoints[-1], copy=True)
    changed = not np.array_equal(reached, traj.goal)
    return dataclasses.replace(traj, goal=reached, relabelled=traj.relabelled or changed)


def reverse(traj: Trajectory) -> Trajectory:
    """Start and goal swapped, waypoints reversed (the reversed motion is equally free)."""
    wps = np.array(traj.waypoints[::-1], copy=True)
    return dataclasses.replace(
        traj, start=wps[0].copy(), goal=wps[-1].copy(), waypoints=wps, reversed=not traj.reversed
    )


def with_reversed(trajs: list[Trajectory]) -> list[Trajectory]:
    """Each trajectory followed by its reversal (relabelled first, so endpoints match)."""
    out = []
    for t in trajs:
        t = relabel(t)
        out += [t, reverse(t)]
    return out
