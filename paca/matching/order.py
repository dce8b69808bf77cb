"""Plans an arm can carry out: places that land on no other object, and the order the moves go in.

The pairing says where each object goes; an arm executing the pairs as they come can still wreck the
table. Two places in one footprint (the goal merged two objects, or left one out) stack one object on
another; a place on an object that has not moved yet puts the first on top of it, and the next plan
takes it off again (two objects swapping places deadlock so); fruit carried on a plate meets the
plate's pick first. With the metric top view of every real object (its footprint on the table), this
phase runs after the pairing:

1. **Places.** A move whose footprint at its place overlaps another object where that object will be
   (its place if it moves, where it stands if not) is reported `place_taken` instead, unless the other
   is a flat support larger than it that it lies within (fruit on a plate, a pen on a book): that is the
   goal putting it there. Of two moves contesting a place, the better fit keeps it.
2. **Order.** A move whose place lies on an object still to move goes after that object's move, and so
   does one going onto a support that moves; an object standing on another that moves goes first (if it
   has no move itself, the support's move says it `carries` it). A cycle (two objects swapping places)
   sends one of its moves to the nearest free spot of the table instead (`staged`): the next look takes
   it on to its goal.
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
    block_share: float = 0.05  # a place this much on an object still to move waits for it
    support_share: float = 0.8  # of the upper footprint within the lower one: it lies on it
    support_height_m: float = 0.03  # a support is flat: its top at most this high
    support_area: float = 1.5  # and at least this many times the area of what lies on it
    free_clearance_m: float = 0.01  # a free spot keeps this far from every object
    free_radii_m: tuple[float, ...] = tuple(0.03 + 0.02 * k for k in range(14))  # 3 to 29 cm from where it is
    free_directions: int = 16
    table_drop_m: float = 0.03  # a free spot's cells must show the table (or an object) no lower than this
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

    def on_table(self, cells: np.ndarray, drop: float) -> bool:
        """Every cell lies where the real view shows the table or an object on it (not past its edge)."""
        pts = self.lift(cells)
        u, v = spatial.project(pts, self.k)
        h, w = self.depth.shape
        ui, vi = np.rint(u).astype(int), np.rint(v).astype(int)
        if not ((ui >= 0) & (ui < w) & (vi >= 0) & (vi < h) & (pts[:, 2] > 0)).all():
            return False
        z = self.depth[vi, ui]
        if not (z > 0).all():
            return False
        seen = spatial.backproject(ui.astype(np.float64), vi.astype(np.float64), z, self.k)
        return bool((seen @ self.plane.normal + self.plane.offset >= -drop).all())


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
    _places(result, objects, cfg)
    moving = [o.entry for o in objects.values() if o.moves and o.entry is not None] + \
        [m for m in moving if (m.word, m.instance) not in objects and m in result.objects]
    order = _order(result, objects, geo, cfg)
    _number(result, sorted(moving, key=lambda m: order.get((m.word, m.instance), len(order))))


def _number(result: MatchResult, moving: list[ObjectMatch]) -> None:
    ids = {id(m) for m in moving}
    for step, m in enumerate(moving, start=1):
        m.step = step
    rest = [m for m in result.objects if id(m) not in ids]
    for m in rest:
        m.step = 0
    result.objects = moving + rest


def _places(result: MatchResult, objects: dict[tuple[str, int], _Object], cfg: OrderConfig) -> None:
    """Report moves whose place lands on another object; the better fit keeps a contested place."""
    while True:
        taken = None
        movers = sorted((o for o in objects.values() if o.moves), key=lambda o: (-o.entry.fitness, o.entry.cost))
        for i, a in enumerate(movers):
            for b in objects.values():
                if b is a:
                    continue
                if b.moves and movers.index(b) > i:
                    continue  # the worse fit of the two is the one reported
                there = b.final()
                if _overlap(a.place, there) <= cfg.clash_share:
                    continue
                if _supports(b, a, a.place, there, cfg) or (b.moves and _supports(a, b, there, a.place, cfg)):
                    continue
                taken = (a, b)
                break
            if taken:
                break
        if taken is None:
            return
        a, b = taken
        where = "will stand" if b.moves else "stands"
        result.unmatched.append(Unmatched(a.key[0], "real", a.key[1], reasons.PLACE_TAKEN, (
            f"its place is on {b.key[0]}#{b.key[1]}, where that {where} ({_overlap(a.place, b.final()):.0%} of "
            "the smaller footprint): the goal puts two objects in one place")))
        result.objects = [m for m in result.objects if m is not a.entry]
        a.place = a.place_cells = None
        a.entry = None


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
            if not geo.on_table(cells, cfg.table_drop_m):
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
        f"{cfg.free_radii_m[-1] * 100:.0f} cm can take it meanwhile")))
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

