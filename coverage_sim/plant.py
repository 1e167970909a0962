"""The simulated robots: differential-drive dynamics (8) integrated with RK4.

State per robot: (x, y, theta, v, w) with the pose in the world frame and (v, w) the body
velocities; input: wheel torques (tau_R, tau_L) held constant over a control tick
(zero-order hold) and integrated in ``substeps`` RK4 steps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from coverage_agents.control import wrap_angle
from coverage_agents.dynamics import DriveModel


def derivative(state: NDArray[np.float64], force: NDArray[np.float64],
               torque: NDArray[np.float64], models: Sequence[DriveModel]
               ) -> NDArray[np.float64]:
    """d/dt of the (n, 5) state array under per-robot body force [N] and yaw torque [N m]."""
    mass = np.array([m.mass for m in models])
    inertia = np.array([m.inertia for m in models])
    cv = np.array([m.friction_v for m in models])
    cw = np.array([m.friction_w for m in models])
    theta, v, w = state[:, 2], state[:, 3], state[:, 4]
    out = np.empty_like(state)
    out[:, 0] = v * np.cos(theta)
    out[:, 1] = v * np.sin(theta)
    out[:, 2] = w
    out[:, 3] = (force - cv * v) / mass
    out[:, 4] = (torque - cw * w) / inertia
    return out


class Plant:
    """N differential-drive robots; :meth:`step` advances them by one control tick."""

    def __init__(self, models: Sequence[DriveModel], initial: NDArray[np.float64],
                 substeps: int = 10) -> None:
        if substeps < 1:
            raise ValueError(f'substeps must be >= 1, got {substeps}')
        state = np.asarray(initial, dtype=float).reshape(-1, 5).copy()
        if len(state) != len(models):
            raise ValueError(f'{len(models)} models but {len(state)} initial states')
        if not np.all(np.isfinite(state)):
            raise ValueError('initial states must be finite')
        self.models = list(models)
        self.state = state
        self.substeps = substeps

    def step(self, torques: NDArray[np.float64], dt: float,
             active: NDArray[np.bool_] | None = None) -> None:
        """Integrate over ``dt`` [s] with the (n, 2) wheel torques [N m] held constant.

        Robots not ``active`` (dropped, stopped) keep their state unchanged.
        """
        tau = np.asarray(torques, dtype=float).reshape(-1, 2)
        wrench = np.array([m.wrench(float(right), float(left))
                           for m, (right, left) in zip(self.models, tau)])
        force, torque = wrench[:, 0], wrench[:, 1]
        h = dt / self.substeps
        s = self.state
        for _ in range(self.substeps):
            k1 = derivative(s, force, torque, self.models)
            k2 = derivative(s + 0.5 * h * k1, force, torque, self.models)
            k3 = derivative(s + 0.5 * h * k2, force, torque, self.models)
            k4 = derivative(s + h * k3, force, torque, self.models)
            s = s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        s[:, 2] = [wrap_angle(float(a)) for a in s[:, 2]]
        if active is not None:
            s = np.where(np.asarray(active)[:, None], s, self.state)
        self.state = s


def pairwise_min_distance(xy: NDArray[np.float64]) -> float:
    """Smallest distance between two of the points [m]; inf for fewer than two."""
    if len(xy) < 2:
        return math.inf
    d = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    d[np.diag_indices(len(xy))] = np.inf
    return float(d.min())


def overlapping_pairs(xy: NDArray[np.float64], radii: NDArray[np.float64]) -> set[tuple[int, int]]:
    """Pairs (i < j) whose disks overlap: centre distance < r_i + r_j."""
    d = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    limit = radii[:, None] + radii[None, :]
    i, j = np.nonzero(np.triu(d < limit, k=1))
    return {(int(a), int(b)) for a, b in zip(i, j)}
