"""Plans an arm can carry out: places that land on no other object, and the order the moves go in.

The pairing says where each object goes; an arm executing the pairs as they come can still wreck the
table. Two places in one footprint (the goal merged two objects, or left one out) stack one object on
another; a place on an object that has not moved yet puts the first on top of it, and the next plan
takes it off again (two objects swapping places deadlock so); fruit carried on a plate meets the
plate's pick first. With the metric top view of every real object (its footprint on the table), this
phase runs after the pairing:

1. **Places.** A move whose footprint at its place comes within a few millimetres of another object
   where that object will be (its place if it moves, where it stands if not) is shifted off it by the
   least that clears every object, within the tolerance (so the next look finds it in place); two moves
   that meet are pushed apart. With no such shift, a move more than a sliver on the other is reported
   `place_taken` instead. A flat support larger than the mover that it lies within (fruit on a plate, a
   pen on a book) is the goal putting it there, no overlap. Of two moves contesting a place, the better
   fit keeps it. An arm puts down what it carries where the plan says: a plate set a tenth onto a banana
   rests tilted on it.
2. **Order.** A move whose place lies on an object still to move goes after that object's move, and so
   does one going onto a support that moves; an object standing on another that moves goes first (if it
   has no move itself, the support's move says it `carries` it). A cycle (two objects swapping places)
   sends one of its moves to the nearest free spot of the table instead (`staged`): the next look takes
   it on to its goal. With no free spot, both are reported.
3. **Steps.** Moves are numbered 1, 2, ... in that order (`ObjectMatch.step`), and `objects` holds
   them so, the entries already in place last (step 0).

It also reads what went wrong with the table since the task's first look: an object whose top now
stands much higher or lower than when first seen has tipped over or rests on another object
(`disturbed`, unless the rise is a flat support it lies on), and is not in place whatever its pose.

Footprints are compared as sets of 3 mm cells on the table plane. Without metric footprints (pixel
plans) only the steps are numbered.
"""

from __future__ import annotations

import graphlib
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from paca.matching import reasons, spatial
from paca.matching.instances import Footprint
from paca.matching.poses import table_delta
from paca.matching.spatial import TablePlane
from paca.matching.tolerance import Tolerance, within_tolerance
from paca.matching.types import Intrinsics, MatchResult, ObjectMatch, Pose, Unmatched

QUANTUM_M = 0.003  # footprints are compared as sets of cells this big
_SCALE = 1 << 20  # cell keys: ix * _SCALE + iy (ix, iy well within +-2^19 cells: 1.5 km)
NOT_OBJECTS = (reasons.SHARED_PICK, reasons.SPLIT_INSTANCE)  # real entries that are no object of their own


@dataclass(frozen=True)
class OrderConfig:
    clash_share: float = 0.15  # of the smaller footprint: two objects this much in one place are stacked
    place_gap_m: float = 0.006  # a place nearer another object than this is shifted off it, if the shift is small
    nudge_of_tolerance: float = 1.0  # by at most this share of the translation tolerance
    max_shift_searches: int = 6  # clashes per plan that look for a shift; later ones are judged as they are
    block_share: float = 0.05  # a place this much on an object still to move waits for it
    support_share: float = 0.8  # of the upper footprint within the lower one: it lies on it
    support_height_m: float = 0.03  # a support is flat: its top at most this high
    support_area: float = 1.5  # and at least this many times the area of what lies on it
    free_clearance_m: float = 0.01  # a free spot keeps this far from every object
    free_radii_m: tuple[float, ...] = tuple(0.03 + 0.02 * k for k in range(14))  # 3 to 29 cm from where it is
    free_directions: int = 16
    table_drop_m: float = 0.03  # a free spot's cells must show the table (or an object) no lower than this
    unread_share: float = 0.05  # and at most this share of them no depth (dead spots; past the table, many)
    height_change_m: float = 0.008  # a top this much higher or lower (and 20% of the height) than first seen
    height_change_share: float = 0.2
    rest_slack_m: float = 0.006  # a rise within this of a support's height is the support


class _Geo:
    """The table plane and the real view, for turning footprints into cells and checking free spots."""

    def __init__(self, plane: TablePlane, k: Intrinsics, depth: np.ndarray) -> None:
        self.plane, self.k, self.depth = plane, k, depth
        self.e1, self.e2 = plane.basis()

    def lift(self, cells: np.ndarray) -> np.ndarray:
        """(e1, e2) points on the table plane as camera-frame points."""
        n = self.plane.normal
        return cells[:, :1] * self.e1 + cells[:, 1:2] * self.e2 - self.plane.offset * n

    def flat(self, pts: np.ndarray) -> np.ndarray:
        return np.stack([pts @ self.e1, pts @ self.e2], axis=1)

    def moved(self, cells: np.ndarray, t: np.ndarray) -> np.ndarray:
        pts = self.lift(cells)
        return self.flat(pts @ t[:3, :3].T + t[:3, 3])

    def table_view(self, cells: np.ndarray, drop: float) -> tuple[float, float]:
        """Of the cells: the share out of the real view or seen below the table (past its edge), and the
        share without a depth reading (a sensor's dead spots and edges, or the void past the table)."""
        inside, read, held = spatial.grounded(self.lift(cells), self.depth, self.k, self.plane, drop)
        n = max(len(cells), 1)
        return float(np.count_nonzero(~inside | (read & ~held)) / n), float(np.count_nonzero(inside & ~read) / n)

    def on_table(self, cells: np.ndarray, drop: float, unread: float) -> bool:
        """Every cell lies where the real view shows the table (or an object on it), or at most `unread` of
        them where it has no reading."""
        off, blind = self.table_view(cells, drop)
        return off == 0.0 and blind <= unread


def _keys(cells: np.ndarray) -> np.ndarray:
    q = np.floor(np.asarray(cells) / QUANTUM_M).astype(np.int64)
    return np.unique(q[:, 0] * _SCALE + q[:, 1])


@dataclass
class _Object:
    """One real object: its footprint now, and (if it moves) at its place."""

    key: tuple[str, int]
    footprint: Footprint
    cells: np.ndarray  # (e1, e2) metres, now
    now: np.ndarray  # cell keys, now
    entry: ObjectMatch | None = None
    place: np.ndarray | None = None  # cell keys at its place, if it moves
    place_cells: np.ndarray | None = None

    @property
    def moves(self) -> bool:
        return self.place is not None

    def final(self) -> np.ndarray:
        return self.place if self.place is not None else self.now


def _overlap(a: np.ndarray, b: np.ndarray) -> float:
    """Shared cells as a share of the smaller set."""
    if len(a) == 0 or len(b) == 0:
        return 0.0
    return len(np.intersect1d(a, b, assume_unique=True)) / min(len(a), len(b))


def _within(upper: np.ndarray, lower: np.ndarray) -> float:
    return len(np.intersect1d(upper, lower, assume_unique=True)) / max(len(upper), 1)


def _supports(lower: _Object, upper: _Object, upper_keys: np.ndarray, lower_keys: np.ndarray,
              cfg: OrderConfig) -> bool:
    """`lower` is a flat object larger than `upper`, and `upper` (at `upper_keys`) lies within it."""
    return (lower.footprint.height <= cfg.support_height_m
            and len(lower_keys) >= cfg.support_area * len(upper_keys)
            and _within(upper_keys, lower_keys) >= cfg.support_share)


def arrange(result: MatchResult, stands: Mapping[tuple[str, int], Footprint | None], plane: TablePlane | None,
            k: Intrinsics | None, depth: np.ndarray | None, tolerance: Tolerance,
            cfg: OrderConfig | None = None) -> None:
    """Check places, order the moves and number them (in place: `result.objects` and `unmatched`)."""
    cfg = cfg or OrderConfig()
    moving = [m for m in result.objects if not within_tolerance(m.delta, m.units, tolerance, m.symmetry)]
    if plane is None or k is None or depth is None or any(m.units != "m" for m in result.objects):
        _number(result, moving)
        return
    geo = _Geo(plane, k, depth)
    entries = {(m.word, m.instance): m for m in result.objects}
    not_objects = {(u.word, u.instance) for u in result.unmatched if u.side == "real" and u.reason in NOT_OBJECTS}
    objects: dict[tuple[str, int], _Object] = {}
    for key, fp in stands.items():
        if fp is None or key in not_objects:
            continue
        cells = spatial.footprint_cells(fp)
        objects[key] = _Object(key, fp, cells, _keys(cells), entries.get(key))
    _disturbed(result, objects, cfg)
    for m in moving:
        obj = objects.get((m.word, m.instance))
        if obj is not None:
            obj.place_cells = geo.moved(obj.cells, m.transform)
            obj.place = _keys(obj.place_cells)
    while True:  # a swap with no free spot is reported, and what would have gone where it stands is checked again
        _places(result, objects, geo, cfg, cfg.nudge_of_tolerance * tolerance.translation_m)
        reported = len(result.unmatched)
        order = _order(result, objects, geo, cfg)
        if len(result.unmatched) == reported:
            break
    moving = [o.entry for o in objects.values() if o.moves and o.entry is not None] + \
        [m for m in moving if (m.word, m.instance) not in objects and m in result.objects]
    _number(result, sorted(moving, key=lambda m: order.get((m.word, m.instance), len(order))))


def _number(result: MatchResult, moving: list[ObjectMatch]) -> None:
    ids = {id(m) for m in moving}
    for step, m in enumerate(moving, start=1):
        m.step = step
    rest = [m for m in result.objects if id(m) not in ids]
    for m in rest:
        m.step = 0
    result.objects = moving + rest


def _places(result: MatchResult, objects: dict[tuple[str, int], _Object], geo: _Geo, cfg: OrderConfig,
            nudge_m: float) -> None:
    """Shift or report moves whose place lands on another object; the better fit keeps a contested place."""
    kept: set[tuple[tuple[str, int], tuple[str, int]]] = set()  # overlaps too small to report, with no shift
    searches = cfg.max_shift_searches  # a table of blobs (an untrained model's) clashes everywhere: bounded work
    while True:
        taken = None
        movers = sorted((o for o in objects.values() if o.moves), key=lambda o: (-o.entry.fitness, o.entry.cost))
        for i, a in enumerate(movers):
            for b in objects.values():
                if b is a or (a.key, b.key) in kept:
                    continue
                if b.moves and movers.index(b) > i:
                    continue  # the worse fit of the two is the one reported
                if _clashes(a, a.place, b, cfg):
                    taken = (a, b)
                    break
            if taken:
                break
        if taken is None:
            return
        a, b = taken
        if searches > 0:
            searches -= 1
            if _nudge([a], objects, geo, cfg, nudge_m) or (b.moves and (_nudge([b], objects, geo, cfg, nudge_m) or
                                                                     _nudge([a, b], objects, geo, cfg, nudge_m))):
                continue
        share = _overlap(a.place, b.final())
        if share <= cfg.clash_share:
            kept.add((a.key, b.key))
            continue
        where = "will stand" if b.moves else "stands"
        result.unmatched.append(Unmatched(a.key[0], "real", a.key[1], reasons.PLACE_TAKEN, (
            f"its place is on {b.key[0]}#{b.key[1]}, where that {where} ({share:.0%} of "
            "the smaller footprint): the goal puts two objects in one place")))
        result.objects = [m for m in result.objects if m is not a.entry]
        a.place = a.place_cells = None
        a.entry = None


def _grown(keys: np.ndarray, by_m: float) -> np.ndarray:
    """Cell keys within `by_m` of any of `keys`."""
    r = math.ceil(by_m / QUANTUM_M - 1e-9)
    steps = [dx * _SCALE + dy for dx in range(-r, r + 1) for dy in range(-r, r + 1) if dx * dx + dy * dy <= r * r]
    return np.unique((keys[:, None] + np.asarray(steps, dtype=np.int64)[None, :]).ravel())


def _clashes(a: _Object, place: np.ndarray, b: _Object, cfg: OrderConfig, there: np.ndarray | None = None) -> bool:
    """`a` at `place` comes within the gap of `b` where `b` will be (`there`, else its final spot), and
    neither is the other's flat support."""
    there = b.final() if there is None else there
    small, large = (place, there) if len(place) <= len(there) else (there, place)
    if not np.intersect1d(_grown(small, cfg.place_gap_m), large, assume_unique=True).size:
        return False
    return not (_supports(b, a, place, there, cfg) or (b.moves and _supports(a, b, there, place, cfg)))


def _nudge(movers: list[_Object], objects: dict[tuple[str, int], _Object], geo: _Geo, cfg: OrderConfig,
           limit_m: float) -> bool:
    """Shift the places of `movers` (one, or two pushed apart, each its share of the push) by the least,
    within `limit_m` each, that clears every other object; False if no such shift."""
    # no nearer the table's edge than the places themselves
    limits = [np.maximum(geo.table_view(o.place_cells, cfg.table_drop_m), (0.0, cfg.unread_share)) + 0.02
              for o in movers]
    splits = (1.0,) if len(movers) == 1 else (0.5, 0.25, 0.75)
    others = [b for b in objects.values() if all(b is not o for o in movers)]
    # every other object's cells and the gap around them, sorted: most candidates clear them all at once
    near = _grown(np.unique(np.concatenate([b.final() for b in others])), cfg.place_gap_m) if others else \
        np.empty(0, np.int64)

    def clear(o: _Object, k: np.ndarray) -> bool:
        if len(near):
            at = np.searchsorted(near, k)
            if not (near[np.minimum(at, len(near) - 1)] == k).any():
                return True
        return not any(_clashes(o, k, b, cfg) for b in others)

    for r in np.arange(QUANTUM_M, len(movers) * limit_m + 1e-9, QUANTUM_M):
        for a in np.linspace(0, 2 * np.pi, cfg.free_directions, endpoint=False):
            d = r * np.array([math.cos(a), math.sin(a)])
            for share in splits:
                shifts = [share * d, (share - 1.0) * d][:len(movers)]
                if any(np.linalg.norm(x) > limit_m + 1e-9 for x in shifts):
                    continue
                cells = [o.place_cells + x for o, x in zip(movers, shifts, strict=True)]
                keys = {o.key: _keys(c) for o, c in zip(movers, cells, strict=True)}
                if not all(clear(o, keys[o.key]) for o in movers) or (
                        len(movers) == 2 and _clashes(movers[0], keys[movers[0].key], movers[1], cfg,
                                                      keys[movers[1].key])):
                    continue
                if any((np.asarray(geo.table_view(c, cfg.table_drop_m)) > lim).any()
                       for c, lim in zip(cells, limits, strict=True)):
                    continue
                for o, x, c in zip(movers, shifts, cells, strict=True):
                    _shift_place(o, x, c, keys[o.key], geo)
                return True
    return False


def _shift_place(obj: _Object, d: np.ndarray, cells: np.ndarray, keys: np.ndarray, geo: _Geo) -> None:
    m = obj.entry
    shift = d[0] * geo.e1 + d[1] * geo.e2
    m.transform = m.transform.copy()
    m.transform[:3, 3] += shift
    place = np.asarray(m.place.position, dtype=np.float64) + shift
    m.place = Pose(place, np.asarray(m.place.orientation, dtype=np.float64))
    rot_table = np.stack([geo.e1, geo.e2, geo.plane.normal])
    turn = m.delta.get("theta", 0.0)  # the turn stays the one judged (a track's is its average)
    m.delta = table_delta(m.transform, np.asarray(m.pick.position, dtype=np.float64), place, geo.plane.normal,
                          rot_table)
    m.delta["theta"] = turn
    obj.place_cells, obj.place = cells, keys


def _order(result: MatchResult, objects: dict[tuple[str, int], _Object], geo: _Geo,
           cfg: OrderConfig) -> dict[tuple[str, int], int]:
    """Moves in an order the arm can carry out; a swap goes through a free spot. Returns each move's rank."""
    while True:
        graph: dict[tuple[str, int], set[tuple[str, int]]] = {o.key: set() for o in objects.values() if o.moves}
        for a in objects.values():
            for b in objects.values():
                if a is b:
                    continue
                if a.moves and b.moves:
                    onto = _supports(b, a, a.place, b.place, cfg)
                    if onto or _overlap(a.place, b.now) > cfg.block_share:
                        graph[a.key].add(b.key)  # a waits until b has left its spot (or stands at its goal)
                if b.moves and _supports(b, a, a.now, b.now, cfg) and a.footprint.height > b.footprint.height:
                    if a.moves:
                        graph[b.key].add(a.key)  # a stands on b: a first
                    elif a.key not in b.entry.carries:
                        b.entry.carries.append(a.key)  # a stays where it is, and rides along
        try:
            ranked = list(graphlib.TopologicalSorter(graph).static_order())
        except graphlib.CycleError as exc:
            cycle = exc.args[1]
            if not _stage(result, objects[cycle[0]], objects, geo, cfg):
                return {}
            continue
        first = {m.word: i for i, m in enumerate(result.objects)}  # ties keep the matcher's order
        ranked.sort(key=lambda key: (_depth(key, graph), first.get(key[0], 0), key[1]))
        return {key: i for i, key in enumerate(ranked)}


def _depth(key: tuple[str, int], graph: Mapping[tuple[str, int], set[tuple[str, int]]]) -> int:
    """How many moves must come before this one, at least (a chain's length)."""
    seen: dict[tuple[str, int], int] = {}

    def walk(k: tuple[str, int]) -> int:
        if k not in seen:
            seen[k] = 0
            seen[k] = 1 + max((walk(d) for d in graph.get(k, ())), default=-1)
        return seen[k]

    return walk(key)


def _stage(result: MatchResult, obj: _Object, objects: dict[tuple[str, int], _Object], geo: _Geo,
           cfg: OrderConfig) -> bool:
    """Send `obj`'s move to the nearest free spot instead (its goal next look); False if there is none."""
    m = obj.entry
    others = [o for o in objects.values() if o is not obj]
    taken = [spatial.footprint_cells(o.footprint) for o in others] + \
        [o.place_cells for o in others if o.place_cells is not None]
    tree = cKDTree(np.concatenate(taken)) if taken else None
    for r in cfg.free_radii_m:
        for a in np.linspace(0, 2 * np.pi, cfg.free_directions, endpoint=False):
            d = r * np.array([math.cos(a), math.sin(a)])
            cells = obj.cells + d
            if tree is not None and np.isfinite(tree.query(cells, distance_upper_bound=cfg.free_clearance_m)[0]).any():
                continue
            if not geo.on_table(cells, cfg.table_drop_m, cfg.unread_share):
                continue
            t = np.eye(4)
            t[:3, 3] = d[0] * geo.e1 + d[1] * geo.e2
            pick = np.asarray(m.pick.position, dtype=np.float64)
            place = pick + t[:3, 3]
            rot_table = np.stack([geo.e1, geo.e2, geo.plane.normal])
            m.transform, m.staged = t, True
            m.place = Pose(place, np.asarray(m.pick.orientation, dtype=np.float64))
            m.delta = table_delta(t, pick, place, geo.plane.normal, rot_table)  # place_pixel stays the goal's
            obj.place_cells, obj.place = cells, _keys(cells)
            return True
    result.unmatched.append(Unmatched(obj.key[0], "real", obj.key[1], reasons.PLACE_TAKEN, (
        "its place is taken by an object whose own place is this one's, and no free spot of the table within "
        f"{max(cfg.free_radii_m, default=0.0) * 100:.0f} cm can take it meanwhile")))
    result.objects = [e for e in result.objects if e is not m]
    obj.place = obj.place_cells = None
    obj.entry = None
    return True


def _disturbed(result: MatchResult, objects: dict[tuple[str, int], _Object], cfg: OrderConfig) -> None:
    """Objects whose top has risen or fallen since the task's first look, with no support to explain it."""
    first = {(t.word, t.id): t.height for t in (result.track.objects if result.track else []) if t.height}
    for key, obj in objects.items():
        m = obj.entry
        h0 = first.get(key)
        if m is None or h0 is None:
            continue
        h = obj.footprint.height
        change = h - h0
        if abs(change) <= max(cfg.height_change_m, cfg.height_change_share * h0):
            continue
        under = [o for o in objects.values() if o is not obj and _supports(o, obj, obj.now, o.now, cfg)]
        if change > 0 and any(abs(change - o.footprint.height) <= cfg.rest_slack_m for o in under):
            continue  # it lies on a plate (or a book): the goal may want it there
        m.disturbed = (f"its top stands {h * 100:.1f} cm above the table, {h0 * 100:.1f} cm when first seen: "
                       "it has tipped over or rests on another object")

