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
   that meet are pushed apart (every shift is tested at once: `_Shifts`). With no such shift, a move
   more than `clash_share` of the smaller footprint on the other is reported `place_taken` instead;
   one more than `note_share` says it `overlaps` the other (a goal search prefers a goal without). A place
   whose centre lies near the table's edge is shifted in the same way, or reported `off_table`. A flat
   support larger than the mover that it lies within (fruit on a plate, a pen on a book) is the goal
   putting it there, no overlap. Of two moves contesting a place, the better
   fit keeps it. An arm puts down what it carries where the plan says: a plate set a tenth onto a banana
   rests tilted on it.
2. **Order.** A move whose place lies on (or against) an object still to move goes after that object's
   move, and so does one going onto a support that moves; an object standing on another that moves goes
   first (if it has no move itself, the support's move says it `carries` it). A cycle (two objects swapping places)
   sends one of its moves to the nearest free spot of the table first (`staged`), and a second move of
   the same object takes it on to its goal once the other has left, in the same plan, so that one pass
   can finish a swap; one staged in vain (another of its cycle broke it) gets its straight move back.
   Where the move on cannot be ordered, the next look takes it on. With no free spot, both are reported.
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
from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage, signal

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
    note_share: float = 0.02  # a place kept more than this on another object says so (`overlaps`)
    place_gap_m: float = 0.006  # a place nearer another object than this is shifted off it, if the shift is small
    nudge_of_tolerance: float = 1.0  # by at most this share of the translation tolerance
    max_shift_searches: int = 6  # clashes per plan that look for a shift; later ones are judged as they are
    # A place within this of an object still to move waits for it: a round object set down against another
    # (a share of its footprint too small to count as on it) rolls away when the other is picked.
    block_gap_m: float = 0.006
    support_share: float = 0.8  # of the upper footprint within the lower one: it lies on it
    support_height_m: float = 0.03  # a support is flat: its top at most this high
    support_area: float = 1.5  # and at least this many times the area of what lies on it
    free_clearance_m: float = 0.01  # a free spot keeps this far from every object
    free_reach_m: float = 0.29  # a free spot lies at most this far from where the object stands
    table_drop_m: float = 0.03  # a free spot's cells must show the table (or an object) no lower than this
    unread_share: float = 0.05  # and at most this share of them no depth (dead spots; past the table, many)
    # A place whose footprint's centre (about where its weight acts) has the table's edge within this (the
    # view shows the floor there, or no reading wider than a dead spot) is shifted in, or reported: on the
    # physics arm a mug set down with its centre 1.3 cm from the edge fell off, and a mouse 2.0 cm in (its
    # pick a centimetre off its own centre), where one 2.3 cm in stood. The footprint's own share over the
    # edge does not tell them apart (30% and 32%: regions reach past objects).
    edge_margin_m: float = 0.035
    edge_share: float = 0.05  # of the cells within the margin: a few past the edge are the edge's own pixels
    dead_spot_px: int = 3  # gaps in the readings up to about this wide are the sensor's, not the table's edge
    height_change_m: float = 0.008  # a top this much higher or lower (and 20% of the height) than first seen
    height_change_share: float = 0.2
    rest_slack_m: float = 0.006  # a rise within this of a support's height is the support


class _Geo:
    """The table plane and the real view, for turning footprints into cells and checking free spots."""

    def __init__(self, plane: TablePlane, k: Intrinsics, depth: np.ndarray) -> None:
        self.plane, self.k, self.depth = plane, k, depth
        self.e1, self.e2 = plane.basis()
        self.rot_table = np.stack([self.e1, self.e2, plane.normal])

    def delta(self, t: np.ndarray, pick: Pose, place: Pose) -> dict[str, float]:
        """`table_delta` of a move from `pick` to `place` by `t`."""
        return table_delta(t, np.asarray(pick.position, dtype=np.float64),
                           np.asarray(place.position, dtype=np.float64), self.plane.normal, self.rot_table)

    def lift(self, cells: np.ndarray) -> np.ndarray:
        """(e1, e2) points on the table plane as camera-frame points."""
        n = self.plane.normal
        return cells[:, :1] * self.e1 + cells[:, 1:2] * self.e2 - self.plane.offset * n

    def flat(self, pts: np.ndarray) -> np.ndarray:
        return np.stack([pts @ self.e1, pts @ self.e2], axis=1)

    def moved(self, cells: np.ndarray, t: np.ndarray) -> np.ndarray:
        pts = self.lift(cells)
        return self.flat(pts @ t[:3, :3].T + t[:3, 3])

    def _grounded(self, shifts: _Shifts, drop: float, gaps_px: int = 0) -> tuple[np.ndarray, ...]:
        """`spatial.grounded` of the window's cells, as images of the window: (inside, read, held)."""
        flags = spatial.grounded(self.lift(shifts.centres()), self.depth, self.k, self.plane, drop, gaps_px)
        return tuple(f.reshape(shifts.window_shape) for f in flags)

    def table_shares(self, shifts: _Shifts, drop: float) -> tuple[np.ndarray, np.ndarray]:
        """Per shift of `shifts`' cells: the share of them out of the real view or seen below the table (past
        its edge), and the share without a depth reading (a sensor's dead spots and edges, or the void past
        the table)."""
        inside, read, held = self._grounded(shifts, drop)
        return shifts.count(~inside | (read & ~held)) / shifts.n, shifts.count(inside & ~read) / shifts.n

    def past_edge(self, shifts: _Shifts, drop: float, dead_spot_px: int) -> np.ndarray:
        """Per shift of `shifts`' cells: the share of them the real view shows past the table's edge (below it,
        or in a gap of the readings wider than a dead spot). Cells out of view are not judged."""
        inside, _, held = self._grounded(shifts, drop, dead_spot_px)
        return shifts.count(inside & ~held) / shifts.n


def _keys(cells: np.ndarray) -> np.ndarray:
    q = np.floor(np.asarray(cells) / QUANTUM_M).astype(np.int64)
    return np.unique(q[:, 0] * _SCALE + q[:, 1])


def _ij(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    iy = (keys + _SCALE // 2) % _SCALE - _SCALE // 2
    return (keys - iy) // _SCALE, iy


def _disk(r: int) -> np.ndarray:
    d = np.arange(-r, r + 1)
    return d[:, None] ** 2 + d[None, :] ** 2 <= r * r


class _Shifts:
    """Every shift of one set of cells by up to `reach` cells in each axis, tested at once.

    The cells are an image in a window `reach` wider on each side; what else is in the window is counted
    under each shift by one FFT correlation (configuration-space obstacles, as Kavraki computed them in
    1995), so the cost is one window's, not one per candidate: an untrained model's blobs are a metre wide.
    """

    def __init__(self, keys: np.ndarray, reach: int) -> None:
        ix, iy = _ij(keys)
        self.reach, self.n = reach, max(len(keys), 1)
        self.x0, self.y0 = int(ix.min()) - reach, int(iy.min()) - reach
        self.mask = np.zeros((int(ix.max() - ix.min()) + 1, int(iy.max() - iy.min()) + 1))
        self.mask[ix - ix.min(), iy - iy.min()] = 1.0
        self.window_shape = (self.mask.shape[0] + 2 * reach, self.mask.shape[1] + 2 * reach)
        d = np.arange(-reach, reach + 1)
        self.dx, self.dy = np.meshgrid(d, d, indexing="ij")  # the shift of each entry of a count

    def image(self, keys: np.ndarray, grow: int = 0) -> np.ndarray:
        """`keys` (and the cells within `grow` of them) as an image of the window."""
        ix, iy = _ij(keys)
        h, w = self.window_shape
        x, y = ix - self.x0 + grow, iy - self.y0 + grow
        keep = (x >= 0) & (x < h + 2 * grow) & (y >= 0) & (y < w + 2 * grow)
        img = np.zeros((h + 2 * grow, w + 2 * grow), bool)
        img[x[keep], y[keep]] = True
        if grow:
            img = ndimage.binary_dilation(img, _disk(grow))[grow:-grow, grow:-grow]
        return img

    def count(self, image: np.ndarray) -> np.ndarray:
        """Per shift, how many of the shifted cells fall on `image`'s."""
        if not image.any():
            return np.zeros(self.dx.shape)
        return np.rint(signal.correlate(image.astype(np.float64), self.mask, mode="valid"))

    def centres(self) -> np.ndarray:
        """The window's cell centres, (e1, e2) metres, in the order of `window_shape`."""
        h, w = self.window_shape
        gx, gy = np.meshgrid(np.arange(h) + self.x0 + 0.5, np.arange(w) + self.y0 + 0.5, indexing="ij")
        return np.stack([gx.ravel(), gy.ravel()], axis=1) * QUANTUM_M

    def nearest(self, ok: np.ndarray, most: float) -> tuple[int, int] | None:
        """The shortest shift (in cells, none longer than `most`) where `ok`; the null shift never."""
        norm = np.hypot(self.dx, self.dy)
        ok = ok & (norm <= most + 1e-9) & (norm > 0)
        if not ok.any():
            return None
        at = np.flatnonzero(ok)
        best = at[np.lexsort((np.arctan2(self.dy.flat[at], self.dx.flat[at]), norm.flat[at]))[0]]
        return int(self.dx.flat[best]), int(self.dy.flat[best])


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
    then: _Object | None = None  # a staged object's second move: from its free spot on to its goal

    @property
    def moves(self) -> bool:
        return self.place is not None

    def final(self) -> np.ndarray:
        if self.then is not None:
            return self.then.final()
        return self.place if self.place is not None else self.now


def _overlap(a: np.ndarray, b: np.ndarray) -> float:
    """Shared cells as a share of the smaller set."""
    if len(a) == 0 or len(b) == 0:
        return 0.0
    return len(np.intersect1d(a, b, assume_unique=True)) / min(len(a), len(b))


def _touches(a: np.ndarray, b: np.ndarray, gap_m: float) -> bool:
    """Cells `a` come within `gap_m` of cells `b` (or overlap them)."""
    small, large = (a, b) if len(a) <= len(b) else (b, a)
    return bool(len(small)) and _meets(_grown(small, gap_m), large)


def _meets(grown: np.ndarray, cells: np.ndarray) -> bool:
    """Cells already grown by a gap (`_grown`) overlap `cells`: `_touches` for a set grown once."""
    return bool(np.intersect1d(grown, cells, assume_unique=True).size)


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
    nudge_m = cfg.nudge_of_tolerance * tolerance.translation_m
    _onto_table(result, objects, geo, cfg, nudge_m)
    while True:  # a swap with no free spot is reported, and what would have gone where it stands is checked again
        _places(result, objects, geo, cfg, nudge_m)
        reported = len(result.unmatched)
        order = _order(result, objects, geo, cfg)
        if len(result.unmatched) == reported:
            break
    _overlaps(objects, cfg)
    moving = [o.entry for o in _movers(objects) if o.entry is not None] + \
        [m for m in moving if (m.word, m.instance) not in objects and m in result.objects]
    _number(result, sorted(moving, key=lambda m: order.get(id(m), len(order))))


def _movers(objects: dict[tuple[str, int], _Object]) -> list[_Object]:
    """Every move: each moving object's, then the second moves of those staged on the way."""
    return [o for o in objects.values() if o.moves] + [o.then for o in objects.values() if o.then is not None]


def whole_moves(entries: list[ObjectMatch]) -> list[ObjectMatch]:
    """One entry per object: a swap's object, staged then on from its free spot, as the one move from
    where it stood to its goal (the first pick, the last place, the transforms composed; `delta` the last
    move's)."""
    out: dict[tuple[str, int], ObjectMatch] = {}
    for m in sorted(entries, key=lambda m: m.step):
        key = (m.word, m.instance)
        if key in out:
            first = out[key]
            m = replace(m, pick=first.pick, pick_pixel=first.pick_pixel, transform=m.transform @ first.transform)
        out[key] = m
    return list(out.values())


def _number(result: MatchResult, moving: list[ObjectMatch]) -> None:
    ids = {id(m) for m in moving}
    for step, m in enumerate(moving, start=1):
        m.step = step
    rest = [m for m in result.objects if id(m) not in ids]
    for m in rest:
        m.step = 0
    result.objects = moving + rest


def _onto_table(result: MatchResult, objects: dict[tuple[str, int], _Object], geo: _Geo, cfg: OrderConfig,
                nudge_m: float) -> None:
    """Shift each move whose place has its footprint's centre within `edge_margin_m` of the table's edge in
    by the least, within `nudge_m`, that keeps it clear of every other object; report one that no such shift
    brings in as `off_table`."""
    reach = int(nudge_m / QUANTUM_M + 1e-9)
    for a in [o for o in objects.values() if o.moves]:
        near = _grown(_keys(a.place_cells.mean(axis=0, keepdims=True)), cfg.edge_margin_m)
        shifts = _Shifts(near, reach)  # the same shifts as `_free`'s of the place, entry for entry
        past = geo.past_edge(shifts, cfg.table_drop_m, cfg.dead_spot_px)
        if past[reach, reach] <= cfg.edge_share:
            continue
        if reach >= 1:
            _, free = _free(a, [b for b in objects.values() if b is not a], geo, cfg, reach)
            shift = shifts.nearest(free & (past <= cfg.edge_share), reach)
            if shift is not None:
                _shift_place(a, np.asarray(shift), geo)
                continue
        _drop(result, a, (f"its place has its centre within {cfg.edge_margin_m * 100:.1f} cm of the table's "
                          f"edge ({past[reach, reach]:.0%} of that disc past it), and no shift within "
                          f"{nudge_m * 100:.0f} cm brings it in"), reasons.OFF_TABLE)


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
        _drop(result, a, (f"its place is on {b.key[0]}#{b.key[1]}, where that {where} ({share:.0%} of "
                          "the smaller footprint): the goal puts two objects in one place"))


def _overlaps(objects: dict[tuple[str, int], _Object], cfg: OrderConfig) -> None:
    """Note on each move whose place was kept on another object more than a sliver of it."""
    for a in _movers(objects):
        if a.entry is None:
            continue
        for b in objects.values():
            share = 0.0 if b is a or b.then is a else _overlap(a.place, b.final())
            if share > cfg.note_share and _clashes(a, a.place, b, cfg):
                a.entry.overlaps = (f"its place is {share:.0%} of the smaller footprint on {b.key[0]}#{b.key[1]}, "
                                    "and no shift within the tolerance clears it: it is set down partly on it")
                break


def _grown(keys: np.ndarray, by_m: float) -> np.ndarray:
    """Cell keys within `by_m` of any of `keys`."""
    r = math.ceil(by_m / QUANTUM_M - 1e-9)
    steps = [dx * _SCALE + dy for dx in range(-r, r + 1) for dy in range(-r, r + 1) if dx * dx + dy * dy <= r * r]
    return np.unique((keys[:, None] + np.asarray(steps, dtype=np.int64)[None, :]).ravel())


def _clashes(a: _Object, place: np.ndarray, b: _Object, cfg: OrderConfig, there: np.ndarray | None = None) -> bool:
    """`a` at `place` comes within the gap of `b` where `b` will be (`there`, else its final spot), and
    neither is the other's flat support."""
    there = b.final() if there is None else there
    if not _touches(place, there, cfg.place_gap_m):
        return False
    return not (_supports(b, a, place, there, cfg) or (b.moves and _supports(a, b, there, place, cfg)))


def _free(obj: _Object, others: list[_Object], geo: _Geo, cfg: OrderConfig, reach: int) -> tuple[_Shifts, np.ndarray]:
    """Per shift of `obj`'s place up to `reach` cells: clear of every other object (`_clashes`), and no
    nearer the table's edge or the view's dead spots than the place itself."""
    shifts = _Shifts(obj.place, reach)
    ok = np.ones(shifts.dx.shape, bool)
    gap = math.ceil(cfg.place_gap_m / QUANTUM_M - 1e-9)
    n = len(obj.place)
    for b in others:
        there = b.final()
        near = shifts.count(shifts.image(there, gap)) > 0
        if not near.any():
            continue
        shared = shifts.count(shifts.image(there))
        held = _supports_by(b, len(there), n, shared, cfg)  # b is the flat support under obj
        if b.moves:
            held |= _supports_by(obj, n, len(there), shared, cfg)
        ok &= ~near | held
    off, blind = geo.table_shares(shifts, cfg.table_drop_m)
    r = shifts.reach
    ok &= (off <= off[r, r] + 0.02) & (blind <= max(blind[r, r], cfg.unread_share) + 0.02)
    return shifts, ok


def _supports_by(lower: _Object, n_lower: int, n_upper: int, shared: np.ndarray, cfg: OrderConfig) -> np.ndarray:
    """`_supports` per shift, from the cells the two share under each."""
    if lower.footprint.height > cfg.support_height_m or n_lower < cfg.support_area * n_upper:
        return np.zeros(shared.shape, bool)
    return shared / max(n_upper, 1) >= cfg.support_share


def _nudge(movers: list[_Object], objects: dict[tuple[str, int], _Object], geo: _Geo, cfg: OrderConfig,
           limit_m: float) -> bool:
    """Shift the places of `movers` (one, or two pushed apart, each its share of the push) by the least,
    within `limit_m` each, that clears every other object; False if no such shift."""
    reach = int(limit_m / QUANTUM_M + 1e-9)
    if reach < 1:
        return False
    others = [b for b in objects.values() if all(b is not o for o in movers)]
    free = [_free(o, others, geo, cfg, reach) for o in movers]
    if len(movers) == 1:
        shift = free[0][0].nearest(free[0][1], reach)
        if shift is None:
            return False
        _shift_place(movers[0], np.asarray(shift), geo)
        return True
    a, b = movers
    # a against b for every push between them (a's shift less b's), up to both shifts' reach
    pair = _Shifts(a.place, 2 * reach)
    gap = math.ceil(cfg.place_gap_m / QUANTUM_M - 1e-9)
    shared = pair.count(pair.image(b.place))
    apart = (pair.count(pair.image(b.place, gap)) == 0) | _supports_by(b, len(b.place), len(a.place), shared, cfg) \
        | _supports_by(a, len(a.place), len(b.place), shared, cfg)
    best = None
    for rank, share in enumerate((0.5, 0.25, 0.75)):
        sa = np.rint(share * np.stack([pair.dx, pair.dy], axis=-1)).astype(int)
        sb = sa - np.stack([pair.dx, pair.dy], axis=-1)
        fits = (np.hypot(*np.moveaxis(sa, -1, 0)) <= reach + 1e-9) & (np.hypot(*np.moveaxis(sb, -1, 0)) <= reach + 1e-9)
        ia, ib = np.clip(sa + reach, 0, 2 * reach), np.clip(sb + reach, 0, 2 * reach)
        ok = apart & fits & free[0][1][ia[..., 0], ia[..., 1]] & free[1][1][ib[..., 0], ib[..., 1]]
        push = pair.nearest(ok, 2 * reach)
        if push is not None:
            key = (math.hypot(*push), rank)
            if best is None or key < best[0]:
                i, j = push[0] + 2 * reach, push[1] + 2 * reach
                best = (key, sa[i, j], sb[i, j])
    if best is None:
        return False
    _shift_place(a, best[1], geo)
    _shift_place(b, best[2], geo)
    return True


def _shift_place(obj: _Object, cells_by: np.ndarray, geo: _Geo) -> None:
    """Move `obj`'s place by whole cells, `cells_by` (e1, e2)."""
    m = obj.entry
    d = np.asarray(cells_by, dtype=np.float64) * QUANTUM_M
    shift = d[0] * geo.e1 + d[1] * geo.e2
    m.transform = m.transform.copy()
    m.transform[:3, 3] += shift
    m.place = Pose(np.asarray(m.place.position, dtype=np.float64) + shift,
                   np.asarray(m.place.orientation, dtype=np.float64))
    turn = m.delta.get("theta", 0.0)  # the turn stays the one judged (a track's is its average)
    m.delta = geo.delta(m.transform, m.pick, m.place)
    m.delta["theta"] = turn
    obj.place_cells = obj.place_cells + d
    obj.place = obj.place + int(cells_by[0]) * _SCALE + int(cells_by[1])


def _order(result: MatchResult, objects: dict[tuple[str, int], _Object], geo: _Geo,
           cfg: OrderConfig) -> dict[int, int]:
    """Moves in an order the arm can carry out; a swap goes through a free spot and on. Returns each move's
    rank, by `id` of its entry."""
    staged: list[tuple[str, int]] = []
    while True:
        nodes, graph = _graph(objects, cfg)
        try:
            ranked = list(graphlib.TopologicalSorter(graph).static_order())
        except graphlib.CycleError as exc:
            cycle = exc.args[1]
            legs = [key for key in cycle if len(key) == 3]
            fresh = [key for key in cycle if key not in staged and len(key) == 2]
            if fresh and _stage(objects[fresh[0]], objects, geo, cfg):
                staged.append(fresh[0])
            elif legs:
                objects[legs[0][:2]].then = None  # it waits at its free spot: the next look takes it on
            elif fresh:
                _drop(result, objects[fresh[0]], (
                    "its place is taken by an object whose own place is this one's, and no free spot of the "
                    f"table within {cfg.free_reach_m * 100:.0f} cm can take it meanwhile"))
            else:
                # A free spot cannot break a cycle that one object standing on another makes: staging them
                # again and again hung the matcher past every deadline.
                _drop(result, objects[cycle[0]], (
                    f"it and {', '.join(f'{w}#{i}' for w, i in cycle[1:-1])} each wait for another to move "
                    "first, also with every one of them sent to a free spot"))
            continue
        if any(_unstage(objects[key], objects, geo, cfg) for key in staged):
            staged = [key for key in staged if objects[key].entry is not None and objects[key].entry.staged]
            continue
        first = {m.word: i for i, m in enumerate(result.objects)}  # ties keep the matcher's order
        ranked.sort(key=lambda key: (_depth(key, graph), first.get(key[0], 0), key[1], len(key)))
        return {id(nodes[key].entry): i for i, key in enumerate(ranked)}


def _graph(objects: dict[tuple[str, int], _Object], cfg: OrderConfig) -> tuple[dict[tuple, _Object],
                                                                                  dict[tuple, set[tuple]]]:
    """Every move (a staged object's second move keyed `(word, instance, "on")`) and the moves it waits for."""
    nodes: dict[tuple, _Object] = {o.key: o for o in objects.values()}
    nodes |= {(*o.key, "on"): o.then for o in objects.values() if o.then is not None}
    graph: dict[tuple, set[tuple]] = {k: set() for k, o in nodes.items() if o.moves}
    near = {k: _grown(o.place, cfg.block_gap_m) for k, o in nodes.items() if o.moves}  # once per move, not per pair
    for ka, a in nodes.items():
        for kb, b in nodes.items():
            if a.key == b.key:
                continue
            if a.moves and b.moves:
                onto = _supports(b, a, a.place, b.place, cfg)
                if onto or _meets(near[ka], b.now):
                    graph[ka].add(kb)  # a waits until b has left its spot (or stands at its goal)
            if ka in objects and kb in objects and b.moves and _supports(b, a, a.now, b.now, cfg) and \
                    a.footprint.height > b.footprint.height:
                if a.moves:
                    graph[kb].add(ka)  # a stands on b: a first
                else:
                    for entry in (b.entry, b.then.entry if b.then else None):
                        if entry is not None and a.key not in entry.carries:
                            entry.carries.append(a.key)  # a stays where it is, and rides along
    for o in objects.values():
        if o.then is not None:
            graph[(*o.key, "on")].add(o.key)  # on from the free spot once there
    return nodes, graph


def _unstage(obj: _Object, objects: dict[tuple[str, int], _Object], geo: _Geo, cfg: OrderConfig) -> bool:
    """Give a staged object its straight move back where the order stands without the detour (it was
    staged before another of its cycle that broke it); True if so."""
    if obj.then is None or obj.entry is None or not obj.entry.staged:
        return False
    staged, spot, cells, then = replace(obj.entry), obj.place, obj.place_cells, obj.then
    obj.entry.transform, obj.entry.place = then.entry.transform @ staged.transform, then.entry.place
    obj.entry.delta = {**geo.delta(obj.entry.transform, obj.entry.pick, obj.entry.place),
                       "theta": then.entry.delta["theta"]}
    obj.entry.staged, obj.place, obj.place_cells, obj.then = False, then.place, then.place_cells, None
    try:
        graphlib.TopologicalSorter(_graph(objects, cfg)[1]).prepare()
        return True
    except graphlib.CycleError:
        obj.entry.transform, obj.entry.place, obj.entry.delta, obj.entry.staged = \
            staged.transform, staged.place, staged.delta, True
        obj.place, obj.place_cells, obj.then = spot, cells, then
        return False


def _depth(key: tuple, graph: Mapping[tuple, set[tuple]]) -> int:
    """How many moves must come before this one, at least (a chain's length)."""
    seen: dict[tuple, int] = {}

    def walk(k: tuple) -> int:
        if k not in seen:
            seen[k] = 0
            seen[k] = 1 + max((walk(d) for d in graph.get(k, ())), default=-1)
        return seen[k]

    return walk(key)


def _stage(obj: _Object, objects: dict[tuple[str, int], _Object], geo: _Geo, cfg: OrderConfig) -> bool:
    """Send `obj`'s move to the nearest free spot instead, and from there a second move on to its goal
    (`_Object.then`, ordered like any other); False if there is no free spot."""
    m = obj.entry
    reach = int(cfg.free_reach_m / QUANTUM_M + 1e-9)
    if reach >= 1:
        shifts = _Shifts(obj.now, reach)
        clear = math.ceil(cfg.free_clearance_m / QUANTUM_M - 1e-9)
        taken = np.zeros(shifts.window_shape, bool)
        for o in objects.values():
            if o is not obj:
                taken |= shifts.image(np.concatenate([o.now, o.final()]), clear)
                if o.then is not None:
                    taken |= shifts.image(o.place, clear)
        off, blind = geo.table_shares(shifts, cfg.table_drop_m)
        shift = shifts.nearest((shifts.count(taken) == 0) & (off == 0) & (blind <= cfg.unread_share), reach)
        if shift is not None:
            d = np.asarray(shift, dtype=np.float64) * QUANTUM_M
            t = np.eye(4)
            t[:3, 3] = d[0] * geo.e1 + d[1] * geo.e2
            spot = Pose(np.asarray(m.pick.position, dtype=np.float64) + t[:3, 3],
                        np.asarray(m.pick.orientation, dtype=np.float64))
            on = replace(m, pick=spot, transform=m.transform @ np.linalg.inv(t), carries=list(m.carries))
            on.delta = {**geo.delta(on.transform, spot, m.place), "theta": m.delta.get("theta", 0.0)}  # as judged
            u, v = spatial.project(spot.position[None], geo.k)
            on.pick_pixel = (float(u[0]), float(v[0]))
            obj.then = _Object(obj.key, obj.footprint, obj.cells + d, obj.now + shift[0] * _SCALE + shift[1], on,
                               obj.place, obj.place_cells)
            m.transform, m.staged, m.place = t, True, spot
            m.delta = geo.delta(t, m.pick, spot)  # place_pixel stays the goal's
            obj.place_cells, obj.place = obj.cells + d, obj.then.now
            return True
    return False


def _drop(result: MatchResult, obj: _Object, detail: str, reason: str = reasons.PLACE_TAKEN) -> None:
    """`obj`'s move leaves the plan, reported as `reason`: it stays where it stands."""
    result.unmatched.append(Unmatched(obj.key[0], "real", obj.key[1], reason, detail))
    result.objects = [m for m in result.objects if m is not obj.entry]
    obj.place = obj.place_cells = obj.then = None
    obj.entry = None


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

