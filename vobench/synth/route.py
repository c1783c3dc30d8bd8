"""Vehicle motion of the synthetic world: smooth, varied routes on a Manhattan street layout.

A route is planned as a sequence of *pieces*: straights along an axis-aligned street (optionally
with a lane change, a stop-and-go, a speed change) and 90-degree turns of either sign at
intersections (quintic Bezier curves, tangent- and curvature-continuous with the straights, so
the yaw rate has no jumps). The geometry is tabulated densely (2 cm) as ``(s, x, y, yaw)``; the
speed is a chain of cosine ramps in time, so ``s(t)``, ``v(t)`` and ``a(t)`` are analytic and
the acceleration is continuous. Pitch and roll come from the suspension: the body pitches with
longitudinal acceleration (nose down when braking), rolls with lateral acceleration (outwards in
a turn), and both carry small road undulations that are functions of the arc length.

Frames: world ``x, y`` horizontal, ``z`` up; ego (nuScenes vehicle frame) ``x`` forward, ``y``
left, ``z`` up, origin on the ground below the rear axle. Poses are ``T_world_ego`` (4, 4),
float64, with ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (:func:`vobench.geometry.euler_rpy_to_matrix`).
Traffic drives on the right; each street has two lanes per direction (3.5 m).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vobench import geometry
from vobench.errors import ConfigError

__all__ = [
    "LANE_WIDTH",
    "ROAD_HALF_WIDTH",
    "MAX_SPEED",
    "Street",
    "Route",
    "plan_route",
]

#: Lane width (m).
LANE_WIDTH = 3.5
#: Half width of every street's carriageway (two lanes each way), m.
ROAD_HALF_WIDTH = 2 * LANE_WIDTH
#: Highest cruise speed a route uses (m/s, ~61 km/h, the top of nuScenes' urban speeds).
MAX_SPEED = 16.7

# lateral positions of the two lanes of the travel direction, left of the centre line (m)
_LANE_INNER = -0.5 * LANE_WIDTH
_LANE_OUTER = -1.5 * LANE_WIDTH
_TABLE_STEP = 0.02  # m, resolution of the geometry table
_STREET_EXTENSION = 70.0  # m a street continues beyond the route's first/last use of it


@dataclass(frozen=True)
class Street:
    """An axis-aligned street: centre line ``axis = c`` running from ``a_min`` to ``a_max``.

    ``axis`` is 0 for a street along world x (centre line ``y = c``), 1 for one along world y
    (centre line ``x = c``). ``crossings`` are along-coordinates of intersections with other streets.
    """

    axis: int
    c: float
    a_min: float
    a_max: float
    crossings: tuple = ()


@dataclass(frozen=True)
class _Phase:
    duration: float  # s
    v0: float  # m/s
    v1: float


@dataclass(frozen=True, eq=False)
class Route:
    """A planned route: geometry table, speed phases, suspension parameters, streets used.

    Attributes:
        s_table: ``(M,)`` arc length (m) of the geometry samples, strictly increasing from 0.
        xy_table: ``(M, 2)`` world position of the ego origin (m).
        yaw_table: ``(M,)`` heading (rad), unwrapped.
        phase_t: ``(P + 1,)`` start times (s) of the speed phases (``phase_t[0] = 0``).
        phase_s: ``(P + 1,)`` arc length at those times.
        phase_v0, phase_v1: ``(P,)`` speeds (m/s) at the start / end of each cosine ramp.
        streets: the streets the route drives on or crosses.
        maneuvers: ``(start time s, name)`` pairs (``"turn left"``, ``"stop"``, ...) in driving order.
        bumps: ``(3, K, 3)`` undulation terms ``(amplitude, wavenumber rad/m, phase)`` for
            pitch, roll (rad) and heave (m).
    """

    s_table: np.ndarray
    xy_table: np.ndarray
    yaw_table: np.ndarray
    phase_t: np.ndarray
    phase_s: np.ndarray
    phase_v0: np.ndarray
    phase_v1: np.ndarray
    streets: tuple
    maneuvers: tuple
    bumps: np.ndarray
    pitch_per_accel: float = 0.006  # rad per m/s^2 (braking at 3 m/s^2 -> ~1 deg nose down)
    roll_per_accel: float = 0.008  # rad per m/s^2 of lateral acceleration
    turn_signs: tuple = field(default=())

    @property
    def duration(self) -> float:
        """Total planned time (s)."""
        return float(self.phase_t[-1])

    @property
    def length(self) -> float:
        return float(self.s_table[-1])

    # ------------------------------------------------------------------ motion in time
    def _phase_index(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)
        return np.clip(np.searchsorted(self.phase_t, t, side="right") - 1, 0, len(self.phase_v0) - 1)

    def kinematics(self, t):
        """Arc length (m), speed (m/s) and longitudinal acceleration (m/s^2) at times ``t`` (s).

        Each phase is a cosine ramp ``v = v0 + (v1 - v0) (1 - cos(pi tau / T)) / 2``, so speed
        and acceleration are continuous across phases. Times outside the plan are clamped.
        """
        t = np.clip(np.asarray(t, dtype=np.float64), 0.0, self.duration)
        k = self._phase_index(t)
        big_t = np.maximum(self.phase_t[k + 1] - self.phase_t[k], 1e-12)
        tau = t - self.phase_t[k]
        v0, dv = self.phase_v0[k], self.phase_v1[k] - self.phase_v0[k]
        w = np.pi / big_t
        s = self.phase_s[k] + v0 * tau + 0.5 * dv * (tau - np.sin(w * tau) / w)
        v = v0 + 0.5 * dv * (1.0 - np.cos(w * tau))
        a = 0.5 * dv * w * np.sin(w * tau)
        return np.minimum(s, self.s_table[-1]), v, a

    def curvature_at(self, s) -> np.ndarray:
        """Path curvature (1/m, positive turning left) at arc lengths ``s``."""
        kappa = np.gradient(self.yaw_table, self.s_table)
        return np.interp(s, self.s_table, kappa)

    def poses_at(self, t) -> np.ndarray:
        """Ego poses ``T_world_ego`` ``(N, 4, 4)`` at times ``t`` (s, relative to the route start).

        Position and yaw come from the geometry table at ``s(t)``; pitch, roll and heave from
        the suspension model. These are exactly the poses the renderer uses and the writer
        stores, so ground truth and images agree by construction.
        """
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        s, v, a_long = self.kinematics(t)
        x = np.interp(s, self.s_table, self.xy_table[:, 0])
        y = np.interp(s, self.s_table, self.xy_table[:, 1])
        yaw = np.interp(s, self.s_table, self.yaw_table)
        a_lat = v * v * self.curvature_at(s)
        undulation = (self.bumps[..., 0] * np.sin(self.bumps[..., 1] * s[:, None, None] + self.bumps[..., 2])).sum(-1)
        pitch = -self.pitch_per_accel * a_long + undulation[:, 0]
        roll = self.roll_per_accel * a_lat + undulation[:, 1]
        z = undulation[:, 2]
        rpy = np.column_stack([roll, pitch, yaw])
        return geometry.poses_from_translation_euler_rpy(np.column_stack([x, y, z]), rpy)


# ---------------------------------------------------------------------------------- planning
def _ramp_length(v0: float, v1: float, accel: float) -> float:
    """Length (m) of a cosine speed ramp ``v0 -> v1`` whose peak acceleration is ``accel``."""
    return np.pi * abs(v1 - v0) * (v0 + v1) / (4.0 * accel)


def _phases_for_length(length: float, v_in: float, v_out: float, v_cruise: float, accel: float) -> list:
    """Speed phases covering ``length`` m: ramp ``v_in -> v_c``, cruise, ramp ``v_c -> v_out``.

    ``v_c`` starts at ``v_cruise`` and is lowered until the ramps fit; if even
    ``v_c = max(v_in, v_out)`` does not fit, a single ramp takes the whole length.
    """
    for v_c in np.linspace(v_cruise, max(v_in, v_out, 0.5), 40):
        l1, l3 = _ramp_length(v_in, v_c, accel), _ramp_length(v_c, v_out, accel)
        if l1 + l3 <= length:
            out = []
            if l1 > 0:
                out.append(_Phase(2 * l1 / (v_in + v_c), v_in, v_c))
            if length - l1 - l3 > 1e-9:
                out.append(_Phase((length - l1 - l3) / v_c, v_c, v_c))
            if l3 > 0:
                out.append(_Phase(2 * l3 / (v_c + v_out), v_c, v_out))
            return out
    return [_Phase(2 * length / max(v_in + v_out, 1e-3), v_in, v_out)]


def _quintic_turn(p0, d0, p5, d5, n: int) -> tuple:
    """Points, tangent angles of a quintic Bezier from ``p0`` (direction ``d0``) to ``p5`` (``d5``).

    Control points 1, 2 lie on the entry line and 3, 4 on the exit line, so the curve leaves and
    joins the straights with matching tangent and zero curvature.
    """
    corner_dist = float(np.dot(p5 - p0, d0))  # distance from p0 to the corner along d0
    k1, k2 = 0.35 * corner_dist, 0.7 * corner_dist
    ctrl = np.array([p0, p0 + k1 * d0, p0 + k2 * d0, p5 - k2 * d5, p5 - k1 * d5, p5])
    u = np.linspace(0.0, 1.0, n)[:, None]
    binom = np.array([1, 5, 10, 10, 5, 1], dtype=np.float64)
    j = np.arange(6)
    basis = binom * u ** j * (1 - u) ** (5 - j)
    pts = basis @ ctrl
    # derivative: 5 * sum_j B_{j,4}(u) (P_{j+1} - P_j)
    b4 = np.array([1, 4, 6, 4, 1], dtype=np.float64) * u ** np.arange(5) * (1 - u) ** (4 - np.arange(5))
    deriv = 5.0 * b4 @ np.diff(ctrl, axis=0)
    return pts, np.arctan2(deriv[:, 1], deriv[:, 0])


def _lane_change_offset(a, a0: float, length: float, l_from: float, l_to: float):
    """Lateral position (m) and its derivative along a straight, with a lane change shaped by
    the quintic smoothstep ``10 r^3 - 15 r^4 + 6 r^5`` (zero slope and curvature at both ends,
    so the yaw rate is continuous)."""
    r = np.clip((a - a0) / length, 0.0, 1.0)
    lat = l_from + (l_to - l_from) * r**3 * (10 - 15 * r + 6 * r**2)
    dlat = (l_to - l_from) * 30 * r**2 * (1 - r) ** 2 / length
    return lat, dlat


def plan_route(rng: np.random.Generator, duration: float, start_stopped: bool | None = None) -> Route:
    """Plan a random route lasting at least ``duration`` seconds.

    Maneuvers are drawn per intersection (straight through, turn left, turn right; never three
    turns of the same sign in a row, so the route does not run back over itself), with lane
    changes, speed changes and stops on the straights. Cruise speeds are 6..16.7 m/s, turn
    speeds follow a lateral acceleration limit of ~2.5 m/s^2, peak longitudinal acceleration
    1.2..2.4 m/s^2.

    Args:
        rng: the scene's generator (all randomness comes from it).
        duration: required length in seconds (> 0).
        start_stopped: start from standstill (random, 25 %, when None).
    """
    if not duration > 0:
        raise ConfigError(f"route duration must be > 0 s, got {duration}")
    if start_stopped is None:
        start_stopped = bool(rng.random() < 0.25)
    accel = float(rng.uniform(1.2, 2.4))
    a_lat = float(rng.uniform(2.0, 2.8))

    pts, yaws = [np.zeros((1, 2))], [np.zeros(1)]
    phases: list[_Phase] = []
    maneuvers: list[str] = []
    turn_signs: list[int] = []
    streets: list[dict] = []

    pos = np.zeros(2)
    heading = 0  # multiples of 90 degrees
    lateral = _LANE_OUTER if rng.random() < 0.5 else _LANE_INNER
    # the street's centre line passes `-lateral` to the left of the start position
    v = 0.0 if start_stopped else float(rng.uniform(6.0, MAX_SPEED))
    if start_stopped:
        maneuvers.append((0.0, "start from standstill"))
    time_used = 0.0

    def direction(h):
        return np.array([np.cos(h * np.pi / 2), np.sin(h * np.pi / 2)]).round(12)

    def open_street(p, h, lat):
        d = direction(h)
        left = np.array([-d[1], d[0]])
        centre = p - lat * left
        axis = int(h % 2)
        streets.append({"axis": axis, "c": float(centre[1] if axis == 0 else centre[0]),
                        "a": [float(p[axis])], "crossings": []})

    open_street(pos, heading, lateral)
    recent_turns: list[int] = []
    while time_used < duration + 3.0:
        d = direction(heading)
        left = np.array([-d[1], d[0]])
        street = streets[-1]
        # ---- decide what happens at the end of this block
        turn = 0
        if rng.random() < 0.62:
            turn = 1 if rng.random() < 0.5 else -1
            if len(recent_turns) >= 2 and recent_turns[-1] == recent_turns[-2] == turn:
                turn = -turn
        want_lane = _LANE_INNER if turn == 1 else _LANE_OUTER if turn == -1 else lateral
        lane_change = want_lane != lateral or (turn == 0 and rng.random() < 0.35)
        if lane_change and want_lane == lateral:
            want_lane = _LANE_INNER if lateral == _LANE_OUTER else _LANE_OUTER
        stop = rng.random() < 0.3
        v_cruise = float(rng.uniform(6.0, MAX_SPEED))
        # ---- turn shape in a local frame (entry at the origin heading +x), for its speed limit
        if turn:
            entry = float(rng.uniform(8.0, 10.0) if turn == -1 else rng.uniform(12.0, 15.0))
            d_out_local = np.array([0.0, float(turn)])
            local_pts, local_yaw = _quintic_turn(np.zeros(2), np.array([1.0, 0.0]), np.array([entry, turn * entry]),
                                                 d_out_local, max(int(np.ceil(3 * entry / _TABLE_STEP)), 50))
            local_s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(local_pts, axis=0), axis=1))])
            kappa = np.abs(np.gradient(np.unwrap(local_yaw), local_s))
            v_turn = float(min(v_cruise, np.sqrt(a_lat / max(kappa.max(), 1e-6))))
            v_end = v_turn
        else:
            entry, v_end = 0.0, v_cruise
        # ---- straight length: a random block, lengthened until the speed ramps fit
        need = _ramp_length(v, 0.0, accel) + _ramp_length(0.0, v_end, accel) if stop else _ramp_length(v, v_end, accel)
        if lane_change:
            need = max(need, 1.25 * max(2.2 * max(v, v_cruise), 20.0))
        block = float(rng.uniform(10.0, 50.0) if not streets[-1]["a"][1:] and not phases else rng.uniform(30.0, 85.0))
        straight_len = max(block - entry, 1.1 * need + 5.0)
        n = max(int(np.ceil(straight_len / _TABLE_STEP)), 2)
        a = np.linspace(0.0, straight_len, n)
        if lane_change:
            # a lane change takes ~2.2 s; it ends before the last 15 % of the straight (turn approach)
            lc_len = float(np.clip(2.2 * max(v, v_cruise), 20.0, 0.8 * straight_len))
            lc_start = float(rng.uniform(0.0, 0.85 * straight_len - lc_len)) if 0.85 * straight_len > lc_len else 0.0
            lat, dlat = _lane_change_offset(a, lc_start, lc_len, lateral, want_lane)
            maneuvers.append((time_used + lc_start / max(v, v_cruise, 1.0), "lane change"))
        else:
            lat, dlat = np.full(n, lateral), np.zeros(n)
        seg = pos + a[:, None] * d + (lat - lateral)[:, None] * left
        pts.append(seg[1:])
        yaws.append(heading * np.pi / 2 + np.arctan(dlat[1:]))
        seg_len = float(np.sum(np.linalg.norm(np.diff(seg, axis=0), axis=1)))
        lateral = want_lane
        pos = seg[-1].copy()
        # ---- speed phases on the straight
        if stop:
            l_down, l_up = _ramp_length(v, 0.0, accel), _ramp_length(0.0, v_end, accel)
            s_stop = l_down + float(rng.uniform(0.1, 0.9)) * (seg_len - l_down - l_up)
            dwell = float(rng.uniform(0.8, 3.0))
            to_stop = _phases_for_length(s_stop, v, 0.0, v_cruise, accel)
            new = (to_stop + [_Phase(dwell, 0.0, 0.0)]
                   + _phases_for_length(seg_len - s_stop, 0.0, v_end, v_cruise, accel))
            maneuvers.append((time_used + sum(p.duration for p in to_stop), "stop"))
        else:
            new = _phases_for_length(seg_len, v, v_end, v_cruise, accel)
            if abs(v_end - v) > 3.0 and not turn:
                maneuvers.append((time_used, "accelerate" if v_end > v else "slow down"))
        phases += new
        time_used += sum(p.duration for p in new)
        v = v_end
        street["a"].append(float(pos[street["axis"]]))
        if turn:
            d_out = direction(heading + turn)
            left_out = np.array([-d_out[1], d_out[0]])
            exit_lat = _LANE_INNER if turn == 1 else _LANE_OUTER
            centre_in = pos - lateral * left  # a point on the centre line of the street we leave
            corner = pos + entry * d  # where the entry and exit lane lines meet
            cross_centre = corner - exit_lat * left_out  # a point on the new street's centre line
            # the local turn shape, rotated into place (exact: rotations by multiples of 90 deg)
            rot = np.column_stack([d, left])
            turn_pts = pos + local_pts @ rot.T
            turn_yaw = np.unwrap(np.concatenate([[yaws[-1][-1]], heading * np.pi / 2 + np.unwrap(local_yaw)]))[1:]
            seg_len_turn = float(np.sum(np.linalg.norm(np.diff(turn_pts, axis=0), axis=1)))
            pts.append(turn_pts[1:])
            yaws.append(turn_yaw[1:])
            phases.append(_Phase(seg_len_turn / v_turn, v_turn, v_turn))
            time_used += seg_len_turn / v_turn
            maneuvers.append((time_used, "turn left" if turn == 1 else "turn right"))
            turn_signs.append(turn)
            recent_turns.append(turn)
            street["a"].append(float(corner[street["axis"]]))
            street["crossings"].append(float(cross_centre[street["axis"]]))
            heading += turn
            pos = turn_pts[-1].copy()
            lateral = exit_lat
            open_street(pos, heading, lateral)
            streets[-1]["a"].append(float(cross_centre[streets[-1]["axis"]]))
            streets[-1]["crossings"].append(float(centre_in[streets[-1]["axis"]]))
        else:
            # straight through an intersection whose cross street is centred 8 m ahead
            street["crossings"].append(float(pos[street["axis"]] + d[street["axis"]] * 8.0))
            recent_turns.clear()
            pts.append(pos + d * np.linspace(0.0, 16.0, 801)[1:, None])
            yaws.append(np.full(800, heading * np.pi / 2))
            phases.append(_Phase(16.0 / v, v, v))
            time_used += 16.0 / v
            pos = pos + 16.0 * d
            street["a"].append(float(pos[street["axis"]]))
            maneuvers.append((time_used, "intersection"))

    xy = np.concatenate(pts)
    yaw = np.unwrap(np.concatenate(yaws))
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    keep = np.concatenate([[True], np.diff(s) > 1e-9])
    xy, yaw, s = xy[keep], yaw[keep], s[keep]
    phase_t = np.concatenate([[0.0], np.cumsum([p.duration for p in phases])])
    phase_len = np.array([p.duration * (p.v0 + p.v1) / 2 for p in phases])
    phase_s = np.concatenate([[0.0], np.cumsum(phase_len)])
    # speed phases and geometry were planned on the same lengths; rescale the tiny drift
    # (polyline vs analytic length, < 1e-4 relative) so s(t_end) lands on the table's end
    phase_s *= s[-1] / phase_s[-1]
    scale = s[-1] / np.cumsum(phase_len)[-1]
    v0 = np.array([p.v0 for p in phases]) * scale
    v1 = np.array([p.v1 for p in phases]) * scale

    out_streets = []
    for st in streets:
        a_vals = st["a"] + st["crossings"]
        out_streets.append(Street(axis=st["axis"], c=st["c"],
                                  a_min=min(a_vals) - _STREET_EXTENSION, a_max=max(a_vals) + _STREET_EXTENSION,
                                  crossings=tuple(sorted(st["crossings"]))))
    k = 4
    bumps = np.stack([
        np.column_stack([rng.uniform(0.0004, 0.0015, k), 2 * np.pi / rng.uniform(3.0, 25.0, k),
                         rng.uniform(0, 2 * np.pi, k)]),
        np.column_stack([rng.uniform(0.0003, 0.0010, k), 2 * np.pi / rng.uniform(2.0, 20.0, k),
                         rng.uniform(0, 2 * np.pi, k)]),
        np.column_stack([rng.uniform(0.0005, 0.003, k), 2 * np.pi / rng.uniform(2.0, 15.0, k),
                         rng.uniform(0, 2 * np.pi, k)]),
    ])
    return Route(s_table=s, xy_table=xy, yaw_table=yaw, phase_t=phase_t, phase_s=phase_s,
                 phase_v0=v0, phase_v1=v1, streets=tuple(out_streets), maneuvers=tuple(maneuvers),
                 bumps=bumps, turn_signs=tuple(turn_signs))
