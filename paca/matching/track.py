"""Following real instances across the looks of one task: stable ids, split-off pieces, still readings averaged.

A robot re-observes its table after each plan, and each look is matched afresh: the matcher numbers a
word's components in image order, so without a track `apple#1` of one plan can be `apple#0` of the next,
a robot cannot follow an object across plans, and nothing tells a piece of attention split off an apple
from an apple not seen before. The track is what carries from one look to the next (the client sends
back what the last plan returned, as it does the goal):

- **Ids.** Each real instance is paired with the previous look's instances of its word by where it was
  or, for one its plan said to move, where that plan put it (its goal instance); it keeps that id, and
  a new one gets the next id the word has not used.
- **Splits.** An instance first seen in a re-observation, next to one of its word that is in place, is
  a piece of that one's region (attention splitting it), not an object to move: `split_instance`,
  which does not keep the task from done.
- **Still objects.** While an object is not moved (the robot says so; or, without its word, the plan
  had it in place or its reading moved less than the tolerance), its readings are one object's: the
  pick, the place and the turn are averaged over the looks since it last moved, so a noisy reading
  does not send it back and forth. A reading far from the average means it was moved after all.
- **Gone.** An object matched before with no region now, while others of its word are seen, is
  `not_seen` for as long as its track is kept: the task is not done without it.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Collection
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.transform import Rotation

from paca.matching import reasons
from paca.matching.instances import Instance
from paca.matching.poses import PIXEL_NORMAL, PIXEL_TABLE, quaternion_from_matrix, table_delta, turn_and_shift
from paca.matching.spatial import TablePlane
from paca.matching.symmetry import CONTINUOUS, fold_turn
from paca.matching.tolerance import Tolerance, within_tolerance
from paca.matching.types import MatchResult, ObjectMatch, Pose, Track, Tracks, Unmatched


@dataclass(frozen=True)
class TrackConfig:
    """How far an instance may be from where its track expects it, and how long readings are averaged."""

    gate: float = 0.15  # share of the frame's diagonal an instance may lie from its track's expected place
    split_gap: float = 0.05  # share of the frame's short side: a new instance this close to one in place is a split
    min_split_gap_px: float = 2.0
    max_readings: int = 8  # readings averaged at most (older ones drop out as new ones come)
    moved_gate: float = 4.0  # tolerances: a still object's reading this far from its average was moved after all
    keep_unseen: int = 2  # looks a track is kept without being seen (an object occluded for a look)


KEPT_GOAL_PX = 1.0  # a goal instance this close to a track's last place is the one it was paired with


def _gap_px(a: Instance, b: Instance) -> float:
    """Pixels between two regions of one frame (0 when they touch)."""
    (av, au), (bv, bu) = a.origin, b.origin
    v0, u0 = min(av, bv), min(au, bu)
    v1 = max(av + a.mask.shape[0], bv + b.mask.shape[0])
    u1 = max(au + a.mask.shape[1], bu + b.mask.shape[1])
    free = np.ones((v1 - v0, u1 - u0), np.uint8)
    free[bv - v0:bv - v0 + b.mask.shape[0], bu - u0:bu - u0 + b.mask.shape[1]][b.mask] = 0
    dist = cv2.distanceTransform(free, cv2.DIST_L2, 3)
    window = dist[av - v0:av - v0 + a.mask.shape[0], au - u0:au - u0 + a.mask.shape[1]]
    return max(float(window[a.mask].min()) - 1.0, 0.0)


def _pairs(insts: list[Instance], tracks: list[Track], cfg: TrackConfig) -> dict[int, Track]:
    """Each instance's track: the nearest to where the track expects it, one each, within the gate."""
    if not insts or not tracks:
        return {}
    gate = cfg.gate * math.hypot(*insts[0].frame)
    cost = np.full((len(insts), len(tracks)), 1e9)
    for i, inst in enumerate(insts):
        for k, t in enumerate(tracks):
            expected = [t.pixel] + ([t.place_pixel] if t.place_pixel is not None and not t.in_place else [])
            d = min(math.dist(inst.centroid, p) for p in expected)
            if d <= gate:
                cost[i, k] = d
    rows, cols = linear_sum_assignment(cost)
    return {int(r): tracks[c] for r, c in zip(rows, cols, strict=True) if cost[r, c] < 1e9}


def kept_pairs(insts: list[Instance], goals: list[Instance], previous: Tracks | None,
               config: TrackConfig | None = None) -> list[tuple[int, int]]:
    """(real, goal) list positions the previous look paired: each instance's track, and the goal instance
    standing where that track's place was (the goal is kept, so it is found again to the pixel)."""
    if previous is None or not insts or not goals:
        return []
    word = insts[0].word
    # the pairing `follow` makes of the same instances and tracks, so a kept pair is the track's own
    paired = _pairs(insts, [t for t in previous.objects if t.word == word], config or TrackConfig())
    kept = []
    for i, t in paired.items():
        if t.place_pixel is None:
            continue
        gap, near = min((math.dist(g.centroid, t.place_pixel), j) for j, g in enumerate(goals))
        if gap <= KEPT_GOAL_PX:
            kept.append((i, near))
    return kept


def _frame(result: MatchResult, units: str) -> tuple[np.ndarray, np.ndarray]:
    """The table normal and the table-from-camera rotation of the result's plans."""
    if units == "px" or result.table_plane is None:
        return PIXEL_NORMAL, PIXEL_TABLE
    normal, offset = result.table_plane
    return normal, TablePlane(np.asarray(normal), float(offset), 0).table_from_camera_rotation()


def _turn_vector(theta: float, order: int) -> np.ndarray:
    """(cos k theta, sin k theta), k the symmetry order (0 for round): turns that look the same average as one."""
    k = 0 if order == CONTINUOUS else order
    return np.array([math.cos(k * theta), math.sin(k * theta)])


def _mean_turn(turn: Any, order: int) -> float:
    """The turn whose `_turn_vector` points along `turn` (0 for a round object)."""
    return 0.0 if order == CONTINUOUS else math.atan2(turn[1], turn[0]) / order


def _still(m: ObjectMatch, t: Track, moved: set[tuple[str, int]] | None, tol: Tolerance, cfg: TrackConfig) -> bool:
    """Whether this reading is of the object as the track's readings saw it (not moved since)."""
    if not t.readings or t.goal_instance != m.goal_instance or t.units != m.units or t.symmetry != m.symmetry:
        return False
    assert t.pick is not None and t.turn is not None
    shift = float(np.linalg.norm(np.asarray(m.pick.position) - t.pick))
    turned = abs(fold_turn(m.delta.get("theta", 0.0) - _mean_turn(t.turn, m.symmetry), m.symmetry))
    limit = tol.translation(m.units)
    if shift > cfg.moved_gate * limit or math.degrees(turned) > cfg.moved_gate * tol.rotation_deg:
        return False  # moved after all, whatever was said
    if moved is not None:
        return (m.word, t.id) not in moved
    return t.in_place or (shift <= limit and math.degrees(turned) <= tol.rotation_deg)


def _averaged(m: ObjectMatch, t: Track, cfg: TrackConfig, normal: np.ndarray, rot_table: np.ndarray) -> Track:
    """Fold this reading into the track's average and give the entry the averaged move."""
    assert t.pick is not None and t.place is not None and t.turn is not None
    n = min(t.readings, cfg.max_readings - 1)
    pick = (n * np.asarray(t.pick) + m.pick.position) / (n + 1)
    place = (n * np.asarray(t.place) + m.place.position) / (n + 1)
    turn = (n * np.asarray(t.turn) + _turn_vector(m.delta.get("theta", 0.0), m.symmetry)) / (n + 1)
    theta = _mean_turn(turn, m.symmetry)
    transform = turn_and_shift(pick, place, theta, normal)
    grasp = Rotation.from_quat(m.pick.orientation).as_matrix()
    m.pick = Pose(pick, m.pick.orientation)
    m.place = Pose(place, quaternion_from_matrix(transform[:3, :3] @ grasp))
    m.transform = transform
    m.delta = table_delta(transform, pick, place, normal, rot_table)
    m.delta["theta"] = float(theta)
    m.readings = n + 1
    return Track(m.word, t.id, t.pixel, t.seen, readings=n + 1, units=m.units, symmetry=m.symmetry,
                 pick=tuple(pick), place=tuple(place), turn=tuple(turn))


def _reading(m: ObjectMatch, t_id: int) -> Track:
    return Track(m.word, t_id, (0.0, 0.0), 0, readings=1, units=m.units, symmetry=m.symmetry,
                 pick=tuple(float(v) for v in m.pick.position), place=tuple(float(v) for v in m.place.position),
                 turn=tuple(_turn_vector(m.delta.get("theta", 0.0), m.symmetry)))


def follow(result: MatchResult, previous: Tracks | None, moved: Collection[tuple[str, int]] | None = None,
           tolerance: Tolerance = Tolerance(), config: TrackConfig | None = None) -> Tracks:
    """Give `result`'s real instances their track ids, report split-off pieces, average still readings.

    `result` is changed in place (ids in `objects`, `unmatched` and `instances`; averaged moves); the
    returned track is what the next look of the same task takes as `previous`. Without one, this is the
    task's first look: ids are the matcher's.
    """
    cfg = config or TrackConfig()
    moved = None if moved is None else set(moved)
    look = (previous.looks if previous else 0) + 1
    insts: dict[str, list[Instance]] = result.instances.get("real", {})
    entries: dict[tuple[str, int], ObjectMatch | Unmatched] = {(m.word, m.instance): m for m in result.objects}
    entries |= {(u.word, u.instance): u for u in result.unmatched if u.side == "real" and u.instance is not None}
    frame = next((i.frame for lst in insts.values() for i in lst), (1, 1))
    split_gap = max(cfg.min_split_gap_px, cfg.split_gap * min(frame))
    old = previous.objects if previous else []
    out = Tracks(looks=look)
    renamed: dict[tuple[str, int], int] = {}
    states: dict[tuple[str, int], Track] = {}  # by (word, new id)
    fresh: list[tuple[str, int, Instance]] = []
    for word, lst in insts.items():
        tracks = [t for t in old if t.word == word]
        paired = _pairs(lst, tracks, cfg) if previous else {}
        next_id = max((t.id for t in tracks), default=-1) + 1
        for i, inst in enumerate(lst):
            t = paired.get(i)
            if previous is None:
                new_id = inst.index
            elif t is not None:
                new_id = t.id
            else:
                new_id, next_id = next_id, next_id + 1
                fresh.append((word, new_id, inst))
            renamed[(word, inst.index)] = new_id
            entry = entries.get((word, inst.index))
            state = Track(word, new_id, (0.0, 0.0), look)
            if isinstance(entry, ObjectMatch):
                normal, rot_table = _frame(result, entry.units)
                if t is not None and _still(entry, t, moved, tolerance, cfg):
                    state = _averaged(entry, t, cfg, normal, rot_table)
                else:
                    state = _reading(entry, new_id)
            state.pixel = (float(inst.centroid[0]), float(inst.centroid[1]))
            state.seen = look
            state.split_of = t.split_of if t is not None else None
            state.height = t.height if t is not None and t.height is not None else \
                (entry.height if isinstance(entry, ObjectMatch) else None)
            if isinstance(entry, ObjectMatch):
                state.goal_instance = entry.goal_instance
                state.place_pixel = tuple(entry.place_pixel)  # type: ignore[assignment]
                state.in_place = within_tolerance(entry.delta, entry.units, tolerance, entry.symmetry)
            states[(word, new_id)] = state
    for inst in (i for lst in insts.values() for i in lst):
        inst.index = renamed[(inst.word, inst.index)]
    for m in result.objects:
        m.instance = renamed.get((m.word, m.instance), m.instance)
    for u in result.unmatched:
        if u.side == "real" and u.instance is not None:
            u.instance = renamed.get((u.word, u.instance), u.instance)
    if previous is not None:
        _splits(result, insts, states, fresh, old, split_gap)
    out.objects = [states[k] for k in sorted(states)]
    # Tracks not seen in this look are kept a while: an object occluded for one look keeps its id.
    unseen = [t for t in old if (t.word, t.id) not in states and look - t.seen <= cfg.keep_unseen]
    out.objects += unseen
    new = Counter(w for w, n, _ in fresh if states[(w, n)].split_of is None)
    result.unmatched += _out_of_view(unseen, insts, new, look)
    return out


def _out_of_view(unseen: list[Track], insts: dict[str, list[Instance]], new: Counter, look: int) -> list[Unmatched]:
    """Objects of the task this look shows no region of, where others of their word are seen.

    Two apples, one rolled off the table: the one seen takes its goal and the other goal apple reads as one
    the goal drew twice, which does not block done; the track knows there were two. A region new to the task
    in this look may be the missing one set down far from its place, so each new region excuses one. A word
    with no region at all is `word_not_in_real` already; a piece of another's region was no object.
    A first look that reads one object as two regions (a banana in two pieces) cannot be told from two
    objects by the track alone: the piece the next look no longer shows holds done back while it is kept.
    """
    out = []
    for word in dict.fromkeys(t.word for t in unseen):
        if not insts.get(word):
            continue
        missing = sorted((t for t in unseen if t.word == word and t.goal_instance is not None and t.split_of is None),
                         key=lambda t: -t.seen)
        out += [Unmatched(word, "real", t.id, reasons.NOT_SEEN,
                          f"{word}#{t.id}, seen {look - t.seen} look(s) ago, has no region in this one: it fell off "
                          "the table, is hidden, lies within another's region, or was a piece of one")
                for t in missing[:max(0, len(missing) - new[word])]]
    return out


def _splits(result: MatchResult, insts: dict[str, list[Instance]], states: dict[tuple[str, int], Track],
            fresh: list[tuple[str, int, Instance]], old: list[Track], gap: float) -> None:
    """New instances next to one of their word in place are pieces of it; so stay those split before."""
    was_in_place = {(t.word, t.id) for t in old if t.in_place}
    by_id = {(i.word, i.index): i for lst in insts.values() for i in lst}
    pieces: dict[tuple[str, int], int] = {}
    new = {(w, n) for w, n, _ in fresh}
    for word, new_id, inst in fresh:
        hosts = [i for i in insts[word] if (word, i.index) not in new
                 and (states[(word, i.index)].in_place or (word, i.index) in was_in_place)]
        near = [(h, d) for h in hosts if (d := _gap_px(inst, h)) <= gap]
        if near:
            pieces[(word, new_id)] = min(near, key=lambda hd: hd[1])[0].index
    for (word, new_id), state in states.items():
        if state.split_of is not None and (word, state.split_of) in by_id and (word, new_id) not in pieces:
            pieces[(word, new_id)] = state.split_of
    if not pieces:
        return
    for key, host in pieces.items():
        states[key].split_of = host
        states[key].in_place = False
    detail = {k: f"a piece of {k[0]}#{h}'s region, which is in place: not an object of its own"
              for k, h in pieces.items()}
    kept = []
    for m in result.objects:
        if (m.word, m.instance) in pieces:
            result.unmatched.append(Unmatched(m.word, "real", m.instance, reasons.SPLIT_INSTANCE,
                                              detail[(m.word, m.instance)]))
        else:
            kept.append(m)
    result.objects = kept
    for u in result.unmatched:
        if u.side == "real" and (u.word, u.instance) in pieces and u.reason != reasons.SPLIT_INSTANCE:
            u.reason, u.detail = reasons.SPLIT_INSTANCE, detail[(u.word, u.instance)]
