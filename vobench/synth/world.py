"""The procedural city around a route: streets, buildings, parked cars, poles and street lamps, and
the oncoming traffic that drives through it (:class:`Traffic`, :meth:`World.at`).

Every solid is an axis-aligned box (the route runs on a Manhattan layout, see
:mod:`vobench.synth.route`), which keeps ray casting cheap and exact. Street cross-section,
from the centre line outwards (m): carriageway 0..7 (two 3.5 m lanes per direction), parking
strip 7..9.2, kerb at 9.2, pavement 9.2..12.5, building frontage from 12.5 (plus a random setback).

Frames: world ``x, y`` horizontal, ``z`` up, metres, float64.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numba import njit

from vobench.synth.route import Route

__all__ = [
    "BUILDING",
    "CAR",
    "POLE",
    "LAMP_HEAD",
    "PARKING_EDGE",
    "PAVEMENT_EDGE",
    "World",
    "Traffic",
    "build_world",
    "plan_traffic",
]

BUILDING, CAR, POLE, LAMP_HEAD = 0, 1, 2, 3
#: Outer edge of the parking strip = kerb line (m from the centre line).
PARKING_EDGE = 9.2
#: Outer edge of the pavement = nominal building line (m from the centre line).
PAVEMENT_EDGE = 12.5

# facade palettes (linear RGB albedo): plaster, concrete, brick, white, dark glass-and-steel, sandstone
_FACADES = np.array([
    [0.42, 0.36, 0.28], [0.30, 0.30, 0.30], [0.30, 0.13, 0.08], [0.60, 0.58, 0.54],
    [0.12, 0.13, 0.15], [0.45, 0.33, 0.20], [0.22, 0.25, 0.30], [0.50, 0.45, 0.40],
], dtype=np.float32)
_CAR_PAINT = np.array([
    [0.70, 0.70, 0.70], [0.03, 0.03, 0.03], [0.30, 0.02, 0.02], [0.05, 0.08, 0.20],
    [0.35, 0.35, 0.37], [0.50, 0.50, 0.48], [0.10, 0.18, 0.10], [0.60, 0.45, 0.05],
], dtype=np.float32)


@dataclass(frozen=True, eq=False)
class World:
    """Static scene content.

    Attributes:
        boxes: ``(K, 6)`` float64 ``[x0, y0, z0, x1, y1, z1]`` (m).
        kind: ``(K,)`` int: :data:`BUILDING`, :data:`CAR`, :data:`POLE`, :data:`LAMP_HEAD`.
        albedo: ``(K, 3)`` float32 base colour (linear RGB).
        facade: ``(K, 4)`` float32 ``[floor height m, window pitch m, window width fraction,
            window height fraction]``; a window pitch of 0 marks a blank wall.
        box_seed: ``(K,)`` uint32 per-box texture seed.
        streets: ``(S, 4)`` float64 ``[axis, c, a_min, a_max]`` (see :class:`~vobench.synth.route.Street`).
        crossings: ``(C, 2)`` float64 intersection centres.
        lamps: ``(L, 3)`` float64 positions of the street lamps' light sources.
        seed: the world's texture seed.
        velocity: ``(K, 2)`` float64 horizontal velocity (m/s) of every box: zero for the static
            city, the car's velocity for the traffic boxes :meth:`at` appends (None: all static).
        traffic: the oncoming traffic of the route (None: none).
    """

    boxes: np.ndarray
    kind: np.ndarray
    albedo: np.ndarray
    facade: np.ndarray
    box_seed: np.ndarray
    streets: np.ndarray
    crossings: np.ndarray
    lamps: np.ndarray
    seed: int
    velocity: np.ndarray | None = None
    traffic: Traffic | None = None

    @property
    def n_static(self) -> int:
        """Number of static boxes (the first ``n_static`` rows of :attr:`boxes`)."""
        return len(self.boxes) if self.velocity is None else int(np.sum(~self.moving))

    @property
    def moving(self) -> np.ndarray:
        """``(K,)`` bool: boxes that move (traffic)."""
        if self.velocity is None:
            return np.zeros(len(self.boxes), bool)
        return np.any(self.velocity != 0.0, axis=1)

    def at(self, t: float, ego_xy=None) -> World:
        """The world at route time ``t`` (s): the static city plus the traffic cars where they are
        then (their boxes appended, kind :data:`CAR`, with their velocity). A car is left out
        while its footprint would overlap a static box, another car or the ego (within 5 m of
        ``ego_xy``, the rear axle), so the boxes stay disjoint, as ray casting needs."""
        if self.traffic is None or len(self.traffic.lane_c) == 0:
            return self
        fps, vel = self.traffic.footprints(t)
        static = np.ascontiguousarray(self.boxes[:, [0, 1, 3, 4]], dtype=np.float64)
        ego = np.zeros((0, 4)) if ego_xy is None else \
            np.array([[ego_xy[0] - 5.0, ego_xy[1] - 5.0, ego_xy[0] + 5.0, ego_xy[1] + 5.0]], dtype=np.float64)
        keep = np.empty(len(fps), bool)
        _kept_cars_kernel(np.ascontiguousarray(fps, dtype=np.float64), static, ego, 0.3, keep)
        tr = self.traffic
        idx = np.flatnonzero(keep)
        new = np.column_stack([fps[idx, 0], fps[idx, 1], np.zeros(len(idx)), fps[idx, 2], fps[idx, 3], tr.height[idx]])
        n = len(self.boxes)
        return dataclasses.replace(
            self, boxes=np.concatenate([self.boxes, new]), kind=np.concatenate([self.kind, np.full(len(idx), CAR)]),
            albedo=np.concatenate([self.albedo, tr.paint[idx]]),
            facade=np.concatenate([self.facade, np.zeros((len(idx), 4), np.float32)]),
            box_seed=np.concatenate([self.box_seed, tr.seed[idx]]),
            velocity=np.concatenate([np.zeros((n, 2)), vel[idx]]), traffic=None)


@dataclass(frozen=True, eq=False)
class Traffic:
    """Oncoming cars: each drives at constant speed along the far lane of a street the route uses
    (the side opposite the ego's direction of travel there), wrapping round at the street's ends.

    Attributes (per car, ``(M,)``): ``axis`` street axis (0: along x), ``lane_c`` lateral
    coordinate of its lane centre (m, world), ``a0`` along-position at t = 0 (m), ``speed``
    (m/s, signed along the axis), ``a_min``/``a_max`` the street's extent, ``length``, ``width``,
    ``height`` (m), ``paint`` ``(M, 3)`` linear albedo, ``seed`` texture seeds.
    """

    axis: np.ndarray
    lane_c: np.ndarray
    a0: np.ndarray
    speed: np.ndarray
    a_min: np.ndarray
    a_max: np.ndarray
    length: np.ndarray
    width: np.ndarray
    height: np.ndarray
    paint: np.ndarray
    seed: np.ndarray

    def footprints(self, t: float) -> tuple:
        """``(footprints (M, 4) [x0, y0, x1, y1], velocity (M, 2) m/s)`` at time ``t`` (s)."""
        span = self.a_max - self.a_min
        centre = self.a_min + np.mod(self.a0 + self.speed * t - self.a_min, span)
        lo_a, hi_a = centre - self.length / 2, centre + self.length / 2
        lo_l, hi_l = self.lane_c - self.width / 2, self.lane_c + self.width / 2
        along_x = self.axis == 0
        fps = np.where(along_x[:, None], np.column_stack([lo_a, lo_l, hi_a, hi_l]),
                       np.column_stack([lo_l, lo_a, hi_l, hi_a]))
        vel = np.where(along_x[:, None], np.column_stack([self.speed, 0 * self.speed]),
                       np.column_stack([0 * self.speed, self.speed]))
        return fps, vel


def plan_traffic(route: Route, rng: np.random.Generator) -> Traffic:
    """Oncoming traffic on every street of ``route``: on each of the two far-side lanes a queue
    of cars 25..90 m apart (a random headway per street), 7..13 m/s (a speed per lane), with
    nuScenes-like car sizes and paints. The ego's direction of travel on a street is read from
    the route's own geometry; streets it only crosses get none (such cars would drive through the
    ego at the crossing: there are no traffic signals to stop them)."""
    from vobench.synth.route import LANE_WIDTH

    xy, yaw = route.xy_table, route.yaw_table
    cols = {k: [] for k in ("axis", "lane_c", "a0", "speed", "a_min", "a_max", "length", "width", "height",
                            "paint", "seed")}
    for st in route.streets:
        along = xy[:, 0] if st.axis == 0 else xy[:, 1]
        lat = (xy[:, 1] if st.axis == 0 else xy[:, 0]) - st.c
        on = (np.abs(lat) < 7.0) & (along > st.a_min) & (along < st.a_max)
        dir_along = np.cos(yaw) if st.axis == 0 else np.sin(yaw)
        on &= np.abs(dir_along) > 0.9
        if not on.any():
            continue  # a street the route only crosses: its traffic would cross the ego's path
        ego_dir = float(np.sign(np.mean(dir_along[on])))
        ego_side = float(np.sign(np.mean(lat[on]))) or 1.0
        headway = float(rng.uniform(25.0, 90.0))
        span = st.a_max - st.a_min
        for lane in (0.5, 1.5):
            speed = -ego_dir * float(rng.uniform(7.0, 13.0))
            n = max(int(span / headway), 1)
            starts = st.a_min + (np.arange(n) + rng.uniform(0.2, 0.8, n)) * (span / n)
            for a0 in starts:
                cols["axis"].append(st.axis)
                cols["lane_c"].append(st.c - ego_side * lane * LANE_WIDTH)
                cols["a0"].append(a0)
                cols["speed"].append(speed)
                cols["a_min"].append(st.a_min)
                cols["a_max"].append(st.a_max)
                cols["length"].append(float(rng.uniform(3.9, 5.0)))
                cols["width"].append(float(rng.uniform(1.75, 1.95)))
                cols["height"].append(float(rng.uniform(1.4, 1.8)))
                cols["paint"].append(_CAR_PAINT[rng.integers(len(_CAR_PAINT))])
                cols["seed"].append(int(rng.integers(1, 2**31 - 1)))
    f64 = {k: np.asarray(v, dtype=np.float64) for k, v in cols.items() if k not in ("axis", "paint", "seed")}
    return Traffic(axis=np.asarray(cols["axis"], dtype=np.int64),
                   paint=np.asarray(cols["paint"], np.float32).reshape(-1, 3),
                   seed=np.asarray(cols["seed"], dtype=np.uint32), **f64)


@njit(cache=True, error_model="numpy")
def _overlaps_row(box, o, j, margin) -> bool:
    """Whether footprint ``box`` overlaps row ``j`` of ``o`` grown by ``margin`` (as :func:`_overlaps`)."""
    return (box[0] < o[j, 2] + margin and box[2] > o[j, 0] - margin and box[1] < o[j, 3] + margin
            and box[3] > o[j, 1] - margin)


@njit(cache=True, error_model="numpy")
def _kept_cars_kernel(fps, static, ego, margin, keep):
    """``keep[i]``: car footprint ``fps[i]`` clear (by ``margin``) of every ``static`` footprint and of
    the cars kept before it, and of the ``ego`` footprint (by 0; no rows: no ego)."""
    for i in range(fps.shape[0]):
        box = fps[i]
        clear = True
        for j in range(static.shape[0]):
            if _overlaps_row(box, static, j, margin):
                clear = False
                break
        for j in range(ego.shape[0]):
            if clear and _overlaps_row(box, ego, j, 0.0):
                clear = False
        for j in range(i):
            if clear and keep[j] and _overlaps_row(box, fps, j, margin):
                clear = False
        keep[i] = clear


def _overlaps(box, others, margin=0.0) -> bool:
    """Whether footprint ``box`` ``[x0, y0, x1, y1]`` overlaps any row of ``others`` ``(N, 4)``."""
    if len(others) == 0:
        return False
    o = np.asarray(others)
    return bool(np.any((box[0] < o[:, 2] + margin) & (box[2] > o[:, 0] - margin)
                       & (box[1] < o[:, 3] + margin) & (box[3] > o[:, 1] - margin)))


def _street_band(st, half) -> list:
    """Footprint ``[x0, y0, x1, y1]`` of a street's band ``|lateral| < half``."""
    if st.axis == 0:
        return [st.a_min, st.c - half, st.a_max, st.c + half]
    return [st.c - half, st.a_min, st.c + half, st.a_max]


def _to_world(st, a0, a1, l0, l1) -> list:
    """Footprint of the along/lateral rectangle ``[a0, a1] x [l0, l1]`` of street ``st``."""
    l0, l1 = min(l0, l1), max(l0, l1)
    if st.axis == 0:
        return [a0, st.c + l0, a1, st.c + l1]
    return [st.c + l0, a0, st.c + l1, a1]


def build_world(route: Route, rng: np.random.Generator) -> World:
    """Populate the streets of ``route`` with buildings, parked cars, poles and lamps.

    Buildings line both sides of every street with random frontage (8..30 m), depth, height
    (lognormal, 5..60 m), facade colour and window grid; ~15 % are blank walls (no windows), a
    physical source of low-texture views. Nothing is placed on any street's carriageway, parking
    strip or pavement, and footprints never overlap.
    """
    streets = route.streets
    keep_clear = np.array([_street_band(st, PAVEMENT_EDGE) for st in streets])
    crossings = []
    for st in streets:
        for a in st.crossings:
            crossings.append([a, st.c] if st.axis == 0 else [st.c, a])
    crossings = np.array(crossings, dtype=np.float64).reshape(-1, 2)

    boxes, kinds, albedo, facade = [], [], [], []
    footprints: list = []

    def add(fp, z0, z1, kind, colour, fac=(0.0, 0.0, 0.0, 0.0)):
        boxes.append([fp[0], fp[1], z0, fp[2], fp[3], z1])
        kinds.append(kind)
        albedo.append(colour)
        facade.append(fac)

    for st in streets:
        for side in (-1.0, 1.0):
            # ---- buildings
            a = st.a_min
            while a < st.a_max:
                frontage = float(rng.uniform(8.0, 30.0))
                gap = float(rng.uniform(0.5, 6.0)) if rng.random() < 0.35 else 0.0
                setback = float(rng.uniform(0.0, 2.5)) if rng.random() < 0.5 else 0.0
                depth = float(rng.uniform(10.0, 25.0))
                height = float(np.clip(rng.lognormal(np.log(14.0), 0.55), 5.0, 60.0))
                l0 = side * (PAVEMENT_EDGE + setback)
                fp = _to_world(st, a, a + frontage, l0, l0 + side * depth)
                a += frontage + gap
                if _overlaps(fp, keep_clear) or _overlaps(fp, footprints):
                    continue
                footprints.append(fp)
                colour = _FACADES[rng.integers(len(_FACADES))] * np.float32(rng.uniform(0.8, 1.2))
                if rng.random() < 0.15:
                    fac = (3.2, 0.0, 0.0, 0.0)  # blank wall
                else:
                    fac = (float(rng.uniform(2.9, 3.8)), float(rng.uniform(2.2, 4.5)),
                           float(rng.uniform(0.35, 0.7)), float(rng.uniform(0.4, 0.65)))
                add(fp, 0.0, height, BUILDING, colour, fac)
            # ---- parked cars in the parking strip (not near intersections)
            density = float(rng.uniform(0.0, 0.7))
            a = st.a_min + float(rng.uniform(0.0, 8.0))
            while a < st.a_max:
                length = float(rng.uniform(3.8, 5.2))
                if rng.random() < density and np.all(np.abs(np.asarray(st.crossings) - (a + length / 2)) > 16.0):
                    width, height = float(rng.uniform(1.7, 1.95)), float(rng.uniform(1.4, 1.9))
                    lc = side * (PARKING_EDGE - 1.1)
                    fp = _to_world(st, a, a + length, lc - width / 2, lc + width / 2)
                    if not _overlaps(fp, footprints, margin=0.2):
                        footprints.append(fp)
                        add(fp, 0.0, height, CAR, _CAR_PAINT[rng.integers(len(_CAR_PAINT))])
                a += length + float(rng.uniform(0.8, 6.0))
    lamps = []
    for st in streets:
        spacing = float(rng.uniform(24.0, 36.0))
        a = st.a_min + float(rng.uniform(0.0, spacing))
        k = 0
        while a < st.a_max:
            side = 1.0 if k % 2 else -1.0
            k += 1
            if np.all(np.abs(np.asarray(st.crossings) - a) > 12.0):
                lp = side * (PARKING_EDGE + 0.6)
                pole = _to_world(st, a - 0.1, a + 0.1, lp - 0.1, lp + 0.1)
                if not _overlaps(pole, footprints, margin=0.1):
                    add(pole, 0.0, 7.6, POLE, np.array([0.25, 0.25, 0.26], np.float32))
                    head = _to_world(st, a - 0.25, a + 0.25, lp - side * 1.6, lp + side * 0.1)
                    add(head, 7.35, 7.6, LAMP_HEAD, np.array([0.3, 0.3, 0.3], np.float32))
                    hx, hy = (head[0] + head[2]) / 2, (head[1] + head[3]) / 2
                    lamps.append([hx, hy, 7.3])
            a += spacing
        # sign posts / bollards on the pavement: small, strong vertical features
        for _ in range(int((st.a_max - st.a_min) / 30.0)):
            a = float(rng.uniform(st.a_min, st.a_max))
            lp = float(rng.choice([-1.0, 1.0])) * float(rng.uniform(PARKING_EDGE + 0.4, PAVEMENT_EDGE - 0.5))
            fp = _to_world(st, a - 0.06, a + 0.06, lp - 0.06, lp + 0.06)
            if not _overlaps(fp, footprints, margin=0.3) and np.all(np.abs(np.asarray(st.crossings) - a) > 10.0):
                add(fp, 0.0, float(rng.uniform(2.2, 3.2)), POLE, np.array([0.35, 0.33, 0.3], np.float32))

    k = len(boxes)
    box_seed = rng.integers(1, 2**31 - 1, size=k).astype(np.uint32)
    return World(
        boxes=np.asarray(boxes, dtype=np.float64).reshape(k, 6),
        kind=np.asarray(kinds, dtype=np.int64),
        albedo=np.asarray(albedo, dtype=np.float32).reshape(k, 3),
        facade=np.asarray(facade, dtype=np.float32).reshape(k, 4),
        box_seed=box_seed,
        streets=np.array([[st.axis, st.c, st.a_min, st.a_max] for st in streets], dtype=np.float64),
        crossings=crossings,
        lamps=np.asarray(lamps, dtype=np.float64).reshape(-1, 3),
        seed=int(rng.integers(1, 2**31 - 1)),
    )

