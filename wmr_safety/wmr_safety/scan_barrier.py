"""Scan returns as point obstacles of the safety filter, reduced to the few that bind (issue 25).

Each return ``c_j`` of a LaserScan (in the planning frame, :func:`wmr_common.scan.scan_points`
and a transform) is a point obstacle: radius 0, so its barrier on the look-ahead point is
``h_j = |q - c_j| - rho`` with ``rho = r + eps_s + l`` (:mod:`wmr_safety.safety`), and its row
of the robust CBF condition (S) is, with ``n_j = (q - c_j) / |q - c_j|`` and ``a_j = M^T n_j``::

    a_j^T u >= -k_alpha h_j + |a_j|^T dbar + m                                      (S_j)

``m`` (one held period and the gradient's odometry error, curvature ``1/rho``) is the same for
every point. 360 returns would make 360 rows; the QP is exact but costs grow with the rows.

The reduction (exact, conservative). At every build, only the points within the filter's
``reach`` of q (beyond it no input of the box can violate (S_j)) are candidates; they are
binned by their direction from the sensor into ``sectors`` equal angular sectors, and each
sector keeps its *nearest* point ``k`` to q, its row tightened by

    tau = max_j max(0, |n_j - n_k| S - k_alpha (max(h_j, 0) - max(h_k, 0)))

over the sector's points ``j``, with ``S = s0 + dbar_v + l dbar_w`` (``s0`` the largest
undisturbed ``|q'| = |M u|`` of the box). Then (S_k) + tau implies (S_j) for every input of
the box: ``a_j^T u >= a_k^T u - |n_j - n_k| s0`` (``|(n_j - n_k)^T M u| <= |n_j - n_k| |M
u|``), ``|a_j|^T dbar <= |a_k|^T dbar + |n_j - n_k| (dbar_v + l dbar_w)`` (``|a_v| <= |n|``,
``|a_w| <= l |n|`` componentwise for the difference), and ``-k h_j <= -k h_k - k (h_j -
h_k)``; the clamped difference ``max(h_j, 0) - max(h_k, 0) <= h_j - h_k`` makes the same tau
valid for (S0), the escape's rows. The slow box gets its own tau (its ``s0``). A sector with
one point is exact (tau = 0); seen from near the sensor a sector's normals differ by at most
its width, so tau is then at most ``2 sin(pi / sectors) S``, and much less for returns
farther than the nearest (their credit). So the filter's guarantee holds for every return,
kept or not, with at most ``sectors`` rows.

The filter holds the newest scan in a :class:`HeldScan` (``SafetyFilter.set_scan``): the
reduction of its returns and the pose of the filter's last build, at which the reduced rows
are formed once, when a solve needs them, and the held-command check tests every return.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

# Padding of a sector's row: a point this far [m] is beyond every reach and never binds
# (finite, so that the tightening's arithmetic stays finite).
_FAR = 1e6


@dataclasses.dataclass(frozen=True)
class PointBarrier:
    """The constants of a point obstacle's row (S_j), the same for every return (SI units).

    Attributes
    ----------
    inflated : float
        ``rho = r + eps_s + l`` [m].
    e_h : float
        The odometry margin of a barrier [m].
    cbf_rate : float
        ``k_alpha`` [1/s].
    dbar_v, dbar_w : float
        The disturbance bounds [m/s, rad/s].
    look_ahead : float
        ``l`` [m].
    margin, margin_slow : float
        ``m`` of (S_j) for the full box and the slow box [m/s].
    reach : float
        Distance of q beyond which no input of the box violates (S_j) [m].
    spread, spread_slow : float
        ``S = s0 + dbar_v + l dbar_w`` of the full and the slow box [m/s].
    sectors : int
        Number of angular sectors, >= 1.
    box, slow_box : tuple of 4 floats
        ``(v_lo, v_hi, omega_lo, omega_hi)`` of the full and the slow box: a row that every
        input of both boxes satisfies is left out (it binds nowhere).
    """

    inflated: float
    e_h: float
    cbf_rate: float
    dbar_v: float
    dbar_w: float
    look_ahead: float
    margin: float
    margin_slow: float
    reach: float
    spread: float
    spread_slow: float
    sectors: int
    box: tuple[float, float, float, float]
    slow_box: tuple[float, float, float, float]


class ScanBarrier:
    """The returns of the newest scan and their reduced rows (see the module docstring).

    The returns are grouped once per scan, by the direction of ``c_j - o`` from the sensor's
    (or the robot's) position ``o`` into ``sectors`` equal angular sectors, and stored sorted
    by sector (one array, no padding), with one padded row of indices per sector, so that
    every build finds each sector's nearest return with one argmin and the tightening's
    largest term with one segmented max (``np.maximum.reduceat``) on the returns themselves
    (no per-build sort or arctan). The tightening tau uses the
    *actual* ``|n_j - n_k|`` at the build's q, so it is valid for any grouping: as the robot
    moves away from ``o``, the sectors only get less tight, never wrong.

    Parameters
    ----------
    barrier : PointBarrier
    """

    def __init__(self, barrier: PointBarrier) -> None:
        self.barrier = barrier
        self._reach = barrier.reach
        self._offset = barrier.inflated + barrier.e_h
        # S / k_alpha of the full and the slow box [m].
        self._spreads = (np.array([barrier.spread, barrier.spread_slow])[:, None]
                         / barrier.cbf_rate)
        self._dbar = complex(barrier.dbar_v, -barrier.look_ahead * barrier.dbar_w)
        self._names = [f'scan {k}' for k in range(barrier.sectors)]
        # The constants of rows()' loop, unpacked once per call.
        k = barrier.cbf_rate
        self._loop = (k, barrier.look_ahead, barrier.dbar_v, barrier.dbar_w, k * self._offset,
                      barrier.margin, barrier.margin_slow, *barrier.box, *barrier.slow_box[:2])
        self.time: float | None = None
        self.clear()

    @property
    def count(self) -> int:
        """Number of returns held."""
        return self._count

    def set_points(self, points: npt.ArrayLike, origin: tuple[float, float],
                   time: float | None = None) -> None:
        """Hold the returns ``points`` (k, 2) [m] of one scan, in the planning frame.

        ``origin``: the sensor's position [m] there (the centre of the sectors). Non-finite
        rows are dropped (a return is finite by :func:`wmr_common.scan.scan_points`; this
        keeps a bad transform from making a NaN row). ``time``: the scan's stamp [s].
        """
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        sectors = self.barrier.sectors
        angle = np.arctan2(pts[:, 1] - origin[1], pts[:, 0] - origin[0])
        sector = np.minimum(((angle + math.pi) * (sectors / (2.0 * math.pi))).astype(np.intp),
                            sectors - 1)
        used, counts = np.unique(sector, return_counts=True)
        width = int(counts.max()) if counts.size else 0
        n = int(pts.shape[0])
        # The returns grouped by sector (a stable sort: in the returns' order within one),
        # then the far point: the build's, the held check's and the rows' arrays (no
        # padding; a min or a max over them does not depend on their order).
        order = np.argsort(sector, kind='stable')
        pts = pts[order]
        self._flat_z = np.concatenate((pts[:, 0] + 1j * pts[:, 1], [complex(_FAR, _FAR)]))
        # Sector row of each return, the first return of each row, and one padded row per
        # non-empty sector (indices into the flat arrays, padded with the far point's, n),
        # where a build finds each sector's nearest return (one argmin, first of ties).
        row = np.repeat(np.arange(used.size), counts)
        starts = np.concatenate(([0], np.cumsum(counts)[:-1])).astype(np.intp)
        pad = np.full((used.size, width), n, dtype=np.intp)
        pad[row, np.arange(n) - starts[row]] = np.arange(n)
        self._pad = pad
        self._row_of = row
        self._starts = starts
        self._counts: list[int] = counts.tolist()
        self._members = [np.arange(start, start + count)
                         for start, count in zip(starts.tolist(), self._counts)]
        # Work arrays, filled anew by every slack() and rows() (a fork shares them: each
        # call's own temporaries).
        flat_z = self._flat_z
        self._work = self._slack_work(flat_z.shape)
        self._rows_work = (np.empty(n, dtype=complex), np.empty(n, dtype=complex),
                           np.empty(n), np.empty((2, n)))
        # The arrays _flat() fills and caches (a fork gets its own, fork()), and their
        # returns without the far point.
        self._flat_rel, self._flat_d = np.empty_like(flat_z), np.empty(flat_z.shape)
        self._returns = (self._flat_rel[:n], self._flat_d[:n])
        self._cache: tuple[float, float] | None = None
        # Offset of each sector's row in the flattened padded rows.
        self._rows_index = np.arange(used.size) * width
        self._row_names: list[str] = [self._names[g] for g in used.tolist()]
        self._count = n
        self.time = time

    def clear(self) -> None:
        """Hold no returns."""
        self._flat_z = np.empty(0, dtype=complex)
        self._pad = np.empty((0, 0), dtype=np.intp)
        self._row_of = self._starts = np.empty(0, dtype=np.intp)
        self._counts = []
        self._members = []
        self._flat_rel, self._flat_d = self._flat_z, np.empty(0)
        self._returns = (self._flat_rel, self._flat_d)
        self._work = self._slack_work((0,))
        self._rows_work = (self._flat_z, self._flat_z, np.empty(0), np.empty((2, 0)))
        self._cache = None
        self._nearest = math.inf
        self._rows_index = np.empty(0, dtype=np.intp)
        self._row_names = []
        self._count = 0
        self.time = None

    @staticmethod
    def _slack_work(shape: tuple[int, ...]) -> tuple[Any, ...]:
        """Return slack()'s work arrays of ``shape`` and their views, made once per scan."""
        turn, body = np.empty(shape, dtype=complex), np.empty(shape, dtype=complex)
        return (turn, body, np.empty(shape), np.empty(shape), turn.real, body.real,
                body.view(np.float64))

    def _flat(self, qx: float, qy: float) -> tuple[npt.NDArray[np.complex128], FloatArray]:
        """``c_j - q`` (complex) and ``d_j = |c_j - q|`` of every return (cached per q).

        In the returns' order, then the far point (never the nearest nor the held check's
        least, as a return is held). Also keeps the smallest ``d_j`` (``_nearest``;
        ``d.item(d.argmin())`` is ``d.min()`` in one call fewer).
        """
        if self._cache != (qx, qy):
            rel = np.subtract(self._flat_z, complex(qx, qy), out=self._flat_rel)
            d = np.abs(rel, out=self._flat_d)
            self._cache = (qx, qy)
            self._nearest = d.item(d.argmin())
        return self._flat_rel, self._flat_d

    def fork(self) -> ScanBarrier:
        """Return a copy holding the same returns, with its own distance arrays."""
        other = copy.copy(self)
        other._flat_rel, other._flat_d = self._flat_rel.copy(), self._flat_d.copy()
        other._returns = (other._flat_rel[:self._count], other._flat_d[:self._count])
        return other

    def min_h(self, qx: float, qy: float) -> float:
        """Smallest ``h_j - e_h`` over every return at the look-ahead point q [m] (inf: none)."""
        if self._count == 0:
            return math.inf
        self._flat(qx, qy)
        return self._nearest - self._offset

    def slack(self, qx: float, qy: float, co: float, si: float, v: float, omega: float
              ) -> tuple[float, float]:
        """Smallest ``a_j^T u - b_j`` of the exact rows (S_j) of every return [m/s].

        For the command ``u = (v, omega)`` at q with heading ``(co, si)``; returns the value
        with the full box's margin and with the slow box's (valid when ``|v| <=
        slow_speed``). In the body frame, ``c_j - q = (x_j, y_j)`` and ``M u = (v, l omega)``:
        ``a_j^T u - b_j = k d_j - (x_j v + y_j l omega + dbar_v |x_j| + l dbar_w |y_j|) / d_j
        - k (rho + e_h) - m`` with ``d_j = |c_j - q|``: the bracket as the real parts of two
        complex products (about ten numpy calls on the returns, not padded).
        """
        if self._count == 0:
            return math.inf, math.inf
        bar = self.barrier
        rel, d = self._flat(qx, qy)
        l_ = bar.look_ahead
        # Into the work arrays (no allocation; the same ufuncs, so the same floats).
        turn, body, num, scaled, turn_real, body_real, body_flat = self._work
        # x v + y l omega = (c - q) . M u, M u = e^{i theta} (v + i l omega) in the world frame.
        np.multiply(rel, (complex(co, si) * complex(v, l_ * omega)).conjugate(), out=turn)
        # dbar_v |x| + l dbar_w |y| = Re((|x| + i |y|) (dbar_v - i l dbar_w)).
        np.multiply(rel, complex(co, -si), out=body)
        np.abs(body_flat, out=body_flat)
        np.multiply(body, self._dbar, out=body)
        np.add(turn_real, body_real, out=num)
        # np.maximum(d, 1e-12) is d itself when the nearest return is that far (one call).
        num /= d if self._nearest >= 1e-12 else np.maximum(d, 1e-12)
        num -= np.multiply(d, bar.cbf_rate, out=scaled)
        value = -num.item(num.argmax()) - bar.cbf_rate * self._offset
        return value - bar.margin, value - bar.margin_slow

    def rows(self, qx: float, qy: float, co: float, si: float
             ) -> tuple[float, list[tuple[float, float, float, float, float, str]]]:
        """Return ``(min_h, rows)`` at the look-ahead point ``q`` with heading ``(co, si)``.

        ``min_h``: the smallest ``h_j - e_h`` over every return (inf: none) [m]; ``rows``:
        ``(a_v, a_w, b, b_slow, h - e_h, name)`` of each sector's nearest return within
        ``reach``, ``b`` and ``b_slow`` with their tightening tau (module docstring).
        :meth:`row_lists`' values, zipped.
        """
        min_h, rows, slow_b, hs = self.row_lists(qx, qy, co, si)
        return min_h, [(a_v, a_w, b, b_slow, h, name)
                       for (a_v, a_w, b, name), b_slow, h in zip(rows, slow_b, hs)]

    def row_lists(self, qx: float, qy: float, co: float, si: float
                  ) -> tuple[float, list[tuple[float, float, float, str]], list[float],
                             list[float]]:
        """Return :meth:`rows` as ``(min_h, rows, b_slow, h)``: the filter's own lists.

        ``rows``: ``(a_v, a_w, b, name)`` of each row, ``b_slow`` and ``h - e_h`` in lists
        of their own, in the same order (what :class:`~wmr_safety.safety.SafetyFilter`
        appends to its rows, without a pass to split them).

        Vectorised: the nearest per sector, then on the sectors within reach the units and
        the tightening of both boxes (about a dozen numpy calls), then one short Python loop
        over those sectors forms the rows.
        """
        if self._count == 0:
            return math.inf, [], [], []
        d_all = self._flat(qx, qy)[1]
        offset = self._offset
        reach = self._reach
        # Each sector's nearest return (its index into the flat arrays) and its distance.
        flat = d_all.take(self._pad).argmin(axis=1)
        flat += self._rows_index
        nearest = self._pad.take(flat)
        dists = d_all.take(nearest).tolist()
        min_h = min(dists) - offset
        # The sectors whose nearest return is within reach (the others have no row); the
        # rest of the work on those alone when that saves many returns (a corridor's wall
        # sectors hold most of them; a few numpy calls cost more than a few hundred).
        sel = [g for g, dist in enumerate(dists) if dist < reach]
        if not sel:
            return min_h, [], [], []
        rel, d = self._returns
        counts = self._counts
        kept = self._count if len(sel) == len(dists) else sum(map(counts.__getitem__, sel))
        if self._count - kept >= 256:
            members = self._members
            index = np.concatenate([members[g] for g in sel])
            rel, d = rel.take(index), d.take(index)
            sizes = [counts[g] for g in sel]
            row_of = np.repeat(np.arange(len(sel)), sizes)
            starts = np.concatenate(([0], np.cumsum(sizes)[:-1]))
            # The nearest's place among the selected returns.
            nearest = starts + (nearest[sel] - self._starts[sel])
            at = range(len(sel))                    # sel[i]'s row in the arrays
            work: tuple[Any, ...] = (None, None, None, None)
        else:
            row_of, starts = self._row_of, self._starts
            at = sel
            work = self._rows_work                  # no allocation; the same floats
        # Every d_j > 0 unless q is on a return (then min_h = -offset).
        unit = np.divide(rel, d if min_h > -offset else np.maximum(d, 1e-12), out=work[0])
        near_unit = unit.take(nearest)
        if min_h <= -offset:
            # q on a point: its row's normal n_k is the robot's heading (unit = -n_k).
            near_unit = np.where(d.take(nearest) > 0.0, near_unit, complex(-co, -si))
        # |n_j - n_k| = |u_j - u_k| with the units u = (c - q) / |c - q| = -n.
        dn = np.subtract(unit, near_unit.take(row_of), out=work[1])
        gap = np.abs(dn, out=work[2])
        # tau / k = max_j (|n_j - n_k| S / k - max(d_j, off)) + max(d_k, off), for the full
        # and the slow box at once (S / k: self._spreads); >= 0: the nearest's own term is
        # 0 (|n_k - n_k| = 0, the offsets cancel). The max over each sector's returns.
        need = np.multiply(gap, self._spreads, out=work[3])
        # max(d_j, off) = d_j for every return when min_h >= 0 (the state is in K).
        need -= d if min_h >= 0.0 else np.maximum(d, offset)
        tau_full, tau_slow = np.maximum.reduceat(need, starts, axis=1).tolist()
        units = near_unit.tolist()
        k, l_, dv, dw, k_off, margin, margin_slow, v_lo, v_hi, w_lo, w_hi, sv_lo, sv_hi = (
            self._loop)
        names = self._row_names
        out: list[tuple[float, float, float, str]] = []
        out_slow: list[float] = []
        out_h: list[float] = []
        for g, i in zip(sel, at):
            dist = dists[g]
            unit_k = units[i]
            # n = (q - c) / |q - c| = -unit in the body frame: (a_v, a_w / l).
            ux, uy = unit_k.real, unit_k.imag
            a_v = -(ux * co + uy * si)
            a_w = l_ * (ux * si - uy * co)
            base = k_off - k * dist + (a_v if a_v > 0.0 else -a_v) * dv
            base += (a_w if a_w > 0.0 else -a_w) * dw
            clamp = k * (dist if dist > offset else offset)
            b = base + (k * tau_full[i] + clamp + margin)
            b_slow = base + (k * tau_slow[i] + clamp + margin_slow)
            # Left out: rows every input of both boxes satisfies (min of a^T u over a box).
            least_w = a_w * (w_lo if a_w > 0.0 else w_hi)
            if (a_v * (v_lo if a_v > 0.0 else v_hi) + least_w < b
                    or a_v * (sv_lo if a_v > 0.0 else sv_hi) + least_w < b_slow):
                out.append((a_v, a_w, b, names[g]))
                out_slow.append(b_slow)
                out_h.append(dist - offset)
        return min_h, out, out_slow, out_h


class HeldScan:
    """The scan a filter holds: its returns' reduction and their rows at the last build.

    :meth:`build` takes the look-ahead point ``q`` and heading ``(co, si)`` of each of the
    filter's builds; the reduced rows at that pose are formed at most once per build
    (:meth:`take_rows`, when a solve or a caller needs them), and :meth:`slack` checks a
    held command against every return's exact row there (the reduced rows imply them).

    Parameters
    ----------
    barrier : PointBarrier
    """

    def __init__(self, barrier: PointBarrier) -> None:
        self.reduction = ScanBarrier(barrier)
        self._pose = (0.0, 0.0, 1.0, 0.0)   # q and (cos, sin) theta of the last build
        self._pending = False               # the rows of the last build are not formed yet
        self._min_h = math.inf              # the smallest h_j - e_h at the last build

    def set(self, points: npt.ArrayLike | None, origin: tuple[float, float],
            time: float | None = None) -> None:
        """Hold the returns of the newest scan (:meth:`ScanBarrier.set_points`); None: none."""
        if points is None:
            self.reduction.clear()
        else:
            self.reduction.set_points(points, origin, time)

    @property
    def count(self) -> int:
        """Number of returns held."""
        return self.reduction.count

    @property
    def reach(self) -> float:
        """Distance of q beyond which a return binds no input of the box [m]."""
        return self.reduction.barrier.reach

    @property
    def time(self) -> float | None:
        """The stamp of the scan held [s] (None: none, or none given)."""
        return self.reduction.time

    def fork(self) -> HeldScan:
        """Return an independent copy (the filter's :meth:`fork`)."""
        other = copy.copy(self)
        other.reduction = self.reduction.fork()
        return other

    def build(self, qx: float, qy: float, co: float, si: float) -> float:
        """Take the pose of a build; return the smallest ``h_j - e_h`` of every return [m].

        ``inf`` without returns. The build's rows are then due (:meth:`take_rows`).
        """
        self._pose = (qx, qy, co, si)
        min_h = self.reduction.min_h(qx, qy) if self.reduction.count else math.inf
        self._pending = min_h < math.inf
        self._min_h = min_h
        return min_h

    def take_rows(self) -> tuple[list[tuple[float, float, float, str]], list[float],
                                 list[float]] | None:
        """Return the reduced rows at the last build's pose, the first time; then None.

        As :meth:`ScanBarrier.row_lists` has them: ``(rows, b_slow, h - e_h)``.
        """
        if not self._pending:
            return None
        self._pending = False
        return self.reduction.row_lists(*self._pose)[1:]

    def least_slack(self, v: float, omega: float) -> float:
        """Return a lower bound of :meth:`slack`'s full-box value from the nearest return [m/s].

        ``k (h_min - e_h) - |(|v| + dbar_v, l (|omega| + dbar_w))| - m``: every return's
        ``(x_j v + y_j l omega + dbar_v |x_j| + l dbar_w |y_j|) / d_j`` is at most that norm
        (Cauchy-Schwarz with the unit ``(x_j, y_j) / d_j``) and its ``h_j >= h_min``. No numpy:
        a held check compares it with the other rows' least slack first (``inf``: no returns).
        """
        bar = self.reduction.barrier
        return (bar.cbf_rate * self._min_h - bar.margin
                - math.hypot(abs(v) + bar.dbar_v, bar.look_ahead * (abs(omega) + bar.dbar_w)))

    def slack(self, v: float, omega: float) -> tuple[float, float]:
        """Smallest slack of every return's exact row for ``(v, omega)`` at the last build.

        With the full box's margin and with the slow box's (:meth:`ScanBarrier.slack`);
        ``(inf, inf)`` without returns.
        """
        if not self.reduction.count:
            return math.inf, math.inf
        return self.reduction.slack(*self._pose, v, omega)
