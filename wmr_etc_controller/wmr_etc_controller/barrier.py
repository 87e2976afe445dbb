"""Lane keeping by a control barrier: the safe set (15), the barrier (16) and B_bound of (26).

The lane is the strip of half-width ``r_hw`` around the path the controller tracks, zeta'_d
(the planner's obstacle-avoidant path, not the original reference, which may cross the
obstacle; docs/paper_readings.md). ``eta = [-sin theta'_d, cos theta'_d]`` is the unit normal
of zeta'_d at the current reference point, so ``d_proj = |eta^T (p - p'_d)| = |eps_lat|``, the
cross-track part of the tracking error in the reference frame (see ``tracking.py``)::

    h_cbf = r_hw - d_proj                              (15)  safe set: h_cbf >= 0
    s     = 1/2 + 1/2 cos(pi h_cbf / r_hw)             (16)  0 on the centre line, 1 on the edge
    B     = k_p s / h_cbf                              (16)  -> inf at the lane edge
    B_bound = s / (h_cbf + c)                          (26)  regularised, finite at the edge

``s`` has zero slope on the centre line (h_cbf = r_hw), so B and B_bound are smooth there
although ``d_proj = |.|`` is not.

Outside the lane (which Theorem 2 excludes, but a robot can be put there) B is infinite; the
running cost uses :meth:`LaneBarrier.barrier_cost`, which floors h_cbf, and B_bound continues
linearly below ``h_cbf = -c/2`` with its slope there, so the value function stays finite and
its gradient keeps pointing back into the lane instead of blowing up at ``h_cbf = -c``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True)
class LaneBarrier:
    """The lane barrier of eq. (15), (16) and (26).

    Attributes
    ----------
    r_hw : float
        Lane half-width r_hw [m], positive. Keep it no larger than the planner margin epsilon
        so that staying in the lane keeps the robot clear of the obstacle (docs/paper_readings.md).
    k_p : float
        Gain k_p of the barrier penalty B in the running cost (16), positive.
    c : float
        Regulariser c of B_bound (26) [m], positive.
    h_floor_ratio : float
        The running cost evaluates B at ``max(h_cbf, h_floor_ratio r_hw)`` (finite outside
        the lane); in (0, 1).
    """

    r_hw: float = 0.4
    k_p: float = 0.1
    c: float = 0.1
    h_floor_ratio: float = 1e-3

    def __post_init__(self) -> None:
        for name in ('r_hw', 'k_p', 'c'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'LaneBarrier.{name} must be positive and finite, got {value!r}')
        if not 0.0 < self.h_floor_ratio < 1.0:
            raise ValueError(
                f'LaneBarrier.h_floor_ratio must lie in (0, 1), got {self.h_floor_ratio!r}')

    # -- scalar functions of the lateral error (the per-tick path) --------------------------

    def h_cbf(self, eps_lat: float) -> float:
        """Barrier value of eq. (15), ``h_cbf = r_hw - |eps_lat|`` [m]; >= 0 inside the lane."""
        return self.r_hw - abs(eps_lat)

    def schedule(self, h: float) -> float:
        """Scheduling function of eq. (16), ``s = 1/2 + 1/2 cos(pi h / r_hw)``."""
        return 0.5 + 0.5 * math.cos(math.pi * h / self.r_hw)

    def schedule_slope(self, h: float) -> float:
        """``ds/dh_cbf`` of the scheduling function of eq. (16) [1/m]."""
        return -0.5 * math.pi / self.r_hw * math.sin(math.pi * h / self.r_hw)

    def barrier(self, h: float) -> float:
        """Reciprocal barrier of eq. (16), ``B = k_p s / h_cbf``; ``inf`` for ``h_cbf <= 0``."""
        if h <= 0.0:
            return math.inf
        return self.k_p * self.schedule(h) / h

    def barrier_cost(self, h: float) -> float:
        """B of eq. (16) for the running cost (17), with h_cbf floored at h_floor_ratio r_hw."""
        return self.barrier(max(h, self.h_floor_ratio * self.r_hw))

    def bound(self, h: float) -> float:
        """Regularised barrier ``B_bound = s / (h_cbf + c)`` of eq. (26).

        Continued linearly below ``h_cbf = -c/2`` (outside the lane) with its slope there.
        """
        h_lo = -0.5 * self.c
        if h < h_lo:
            return self.bound(h_lo) + self.bound_slope(h_lo) * (h - h_lo)
        return self.schedule(h) / (h + self.c)

    def bound_slope(self, h: float) -> float:
        """``dB_bound/dh_cbf`` of eq. (26) [1/m^2] (constant below ``h_cbf = -c/2``)."""
        h = max(h, -0.5 * self.c)
        hc = h + self.c
        return (self.schedule_slope(h) * hc - self.schedule(h)) / (hc * hc)

    def lateral_slope(self, eps_lat: float) -> float:
        """``dB_bound/d eps_lat`` of eq. (26) (the per-tick policy needs only this) [1/m^2].

        ``d h_cbf / d eps_lat = -sign(eps_lat)``; 0 on the centre line, where s is flat.
        """
        if eps_lat == 0.0:
            return 0.0
        h = self.r_hw - abs(eps_lat)
        if h < -0.5 * self.c:
            h = -0.5 * self.c
        hc = h + self.c
        arg = math.pi * h / self.r_hw
        slope = (-0.5 * math.pi / self.r_hw * math.sin(arg) * hc
                 - 0.5 - 0.5 * math.cos(arg)) / (hc * hc)
        return -slope if eps_lat > 0.0 else slope

    def bound_and_lateral_slope(self, eps_lat: float) -> tuple[float, float]:
        """``(B_bound, dB_bound/d eps_lat)`` of eq. (26) at lateral error ``eps_lat`` [m].

        ``d h_cbf / d eps_lat = -sign(eps_lat)``; the slope is 0 on the centre line, where s
        is flat.
        """
        h = self.r_hw - abs(eps_lat)
        slope = self.bound_slope(h)
        return self.bound(h), (-slope if eps_lat > 0.0 else slope if eps_lat < 0.0 else 0.0)

    # -- functions of the augmented state z = [e; zeta_d] of eq. (5) ------------------------

    @staticmethod
    def lateral_error(z: npt.ArrayLike) -> float:
        """Signed cross-track error ``eta^T (p - p'_d)`` from ``z = [e; zeta'_d]``, eq. (15).

        ``eta = [-sin theta'_d, cos theta'_d]`` is the unit normal of zeta'_d at the current
        reference point; ``d_proj`` is the absolute value.
        """
        z = np.asarray(z, dtype=float)
        th_d = float(z[5])
        return -math.sin(th_d) * float(z[0]) + math.cos(th_d) * float(z[1])

    def h_cbf_z(self, z: npt.ArrayLike) -> float:
        """``h_cbf(z)`` of eq. (15) for the augmented state ``z`` (shape (6,)) [m]."""
        return self.h_cbf(self.lateral_error(z))

    def bound_z(self, z: npt.ArrayLike) -> float:
        """``B_bound(z)`` of eq. (26) for the augmented state ``z`` (shape (6,))."""
        return self.bound(self.h_cbf_z(z))

    def bound_gradient_z(self, z: npt.ArrayLike) -> FloatArray:
        """Gradient of ``B_bound(z)`` (eq. 26) with respect to ``z = [e; zeta'_d]``, shape (6,).

        ``eps_lat = -sin(theta_d) e_x + cos(theta_d) e_y`` depends on e_x, e_y and theta_d.
        """
        z = np.asarray(z, dtype=float)
        th_d = float(z[5])
        c, s = math.cos(th_d), math.sin(th_d)
        eps_lat = -s * float(z[0]) + c * float(z[1])
        eps_along = c * float(z[0]) + s * float(z[1])
        _, d_lat = self.bound_and_lateral_slope(eps_lat)
        grad = np.zeros(6)
        grad[0] = -s * d_lat
        grad[1] = c * d_lat
        grad[5] = -eps_along * d_lat
        return grad
