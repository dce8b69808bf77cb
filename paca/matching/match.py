"""Step 4 and 5 of PACA: match goal and real representations per word, then pick and place poses."""

from __future__ import annotations

import itertools
import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from scipy.sparse.csgraph import connected_components

from paca.errors import InputError
from paca.limits import MAX_INSTANCES_PER_WORD, check_intrinsics, check_mode
from paca.matching import reasons, spatial
from paca.matching.assign import assign
from paca.matching.instances import Footprint, Instance, capped_instances, principal_axes, split_merged
from paca.matching.order import OrderConfig, arrange
from paca.matching.planar import PlanarFit, fit_planar, rigid_fit_2d
from paca.matching.poses import PIXEL_TABLE, grasp_frame, quaternion_from_matrix, table_delta
from paca.matching.symmetry import NONE, fold_turn, pair_symmetry
from paca.matching.tolerance import Tolerance
from paca.matching.track import TrackConfig, Tracks, follow
from paca.matching.types import DepthAlignment, Intrinsics, MatchResult, ObjectMatch, Pose, Unmatched


@dataclass(frozen=True)
class MatchConfig:
    """Tunables of the matcher; the defaults suit 128-512 px images of a table seen from ~0.3-1 m."""

    # Components smaller than min_area_share of the frame's short side squared are attention specks, not
    # objects (230 px at 848x480, 518 px at 1280x720), and never smaller than min_area_floor (20 px: all
    # of it at 64 px, where 12 px let the toy model's pen attention spilling onto a book count as a second
    # pen); min_area, when set, is a fixed floor in pixels instead. The share keeps a pen seen obliquely at
    # 256 px (71 px in bench/matching.py's scenes, 0.11% of 256^2): 0.3% dropped every fifth knife or pen.
    min_area: int | None = None
    min_area_share: float = 0.001
    min_area_floor: int = 20
    # Components of one word past this many (the smallest) are reported too_many_instances, not matched:
    # each kept one costs a fit, and a few KB of PNG can draw thousands.
    max_instances_per_word: int | None = MAX_INSTANCES_PER_WORD
    shared_pick_m: float = 0.01  # picks closer than this are one object's
    # A pick closer than this to another real object's footprint moves along its own footprint, away from it:
    # a gripper closing there would take the neighbour (a pen against a book, an orange against an apple).
    grip_clearance_m: float = 0.012
    travel_weight: float = 0.05
    core_weight: float = 0.5
    pixel_tolerance: float = 2.0
    max_points: int = 2000
    table_margin_px: int = 3
    depth_threshold: float = 0.005
    min_table_fit: float = 0.2  # share of table pixels the aligned goal depth must fit within depth_threshold
    plane_threshold: float = 0.004
    # Depth an instance needs for a metric fit: min_depth_points, or half its pixels if it has fewer (a pen is
    # about 20 pixels in a 64 px frame, and sensors drop depth at edges, which is all of a pen), at least the floor.
    min_depth_points: int = 30
    min_depth_share: float = 0.5
    min_depth_floor: int = 8
    voxel: float = 0.002
    footprint_cell: float = 0.0015
    split_jump: float = 0.01
    # A goal instance is placeable when the real view shows the table (or an object on it: depth no more than
    # support_drop below the table plane) under at least support_share of its footprint; beyond the table's
    # edge a sensor sees the floor, or nothing.
    # 6-DoF: footprint fits within this share of the best residual are one reading; the smallest turn is asked.
    twin_share: float = 0.1
    support_share: float = 0.5
    support_drop: float = 0.03
    seed: int = 0
    track: TrackConfig = TrackConfig()
    order: OrderConfig = OrderConfig()


def area_floor(cfg: MatchConfig, shape: tuple[int, int]) -> int:
    """The smallest component, in pixels, that counts as an instance in a frame of `shape` (see MatchConfig)."""
    if cfg.min_area is not None:
        return cfg.min_area
    return max(cfg.min_area_floor, round(cfg.min_area_share * min(shape) ** 2))


def parse_intrinsics(value: Any, field: str = "intrinsics") -> Intrinsics:
    """Accept Intrinsics, (fx, fy, cx, cy), a mapping or anything with those attributes; check them."""
    if isinstance(value, Intrinsics):
        k = value
    elif isinstance(value, Mapping):
        try:
            k = Intrinsics(*(float(value[n]) for n in ("fx", "fy", "cx", "cy")))
        except KeyError as exc:
            raise InputError(f"{field}.{exc.args[0]}", "missing") from None
    elif isinstance(value, (Sequence, np.ndarray)):
        if len(value) != 4:
            raise InputError(field, f"expected 4 values fx, fy, cx, cy, got {len(value)}")
        k = Intrinsics(*(float(v) for v in value))
    elif all(hasattr(value, n) for n in ("fx", "fy", "cx", "cy")):
        k = Intrinsics(float(value.fx), float(value.fy), float(value.cx), float(value.cy))
    else:
        raise InputError(field, f"expected fx, fy, cx, cy, got {type(value).__name__}")
    check_intrinsics(k.fx, k.fy, k.cx, k.cy, field)
    return k


def _mask(value: Any, field: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != 2 or arr.size == 0:
        raise InputError(field, f"expected a non-empty 2-D mask, got shape {arr.shape}")
    if arr.dtype == bool:
        return arr
    if not np.issubdtype(arr.dtype, np.number):
        raise InputError(field, f"expected a boolean or numeric mask, got dtype {arr.dtype}")
    if np.issubdtype(arr.dtype, np.floating) and not np.isfinite(arr).all():
        raise InputError(field, "contains NaN or infinity")
    return arr > 0.5 if np.issubdtype(arr.dtype, np.floating) else arr > 0


def _side(objects: Any, side: str, shape: list[tuple[int, int]]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    if objects is None:
        objects = {}
    if not isinstance(objects, Mapping):
        raise InputError(f"{side}.objects", f"expected a mapping word -> representation, got {type(objects).__name__}")
    out = {}
    for word, rep in objects.items():
        base = f"{side}.objects.{word}"
        if not isinstance(word, str) or not word.strip():
            raise InputError(f"{side}.objects", f"object words must be non-empty strings, got {word!r}")
        if not isinstance(rep, Mapping) or rep.get("region") is None:
            raise InputError(f"{base}.region", "missing")
        masks = []
        for key in ("region", "core"):
            if rep.get(key) is None:
                masks.append(None)
                continue
            m = _mask(rep[key], f"{base}.{key}")
            if not shape:
                shape.append(m.shape)
            elif m.shape != shape[0]:
                raise InputError(f"{base}.{key}", f"shape {m.shape} differs from the other masks' {shape[0]}")
            masks.append(m)
        region, core = masks
        out[word] = (region, np.zeros_like(region) if core is None else core)
    return out


def _depth(value: Any, field: str, shape: tuple[int, int], metric: bool) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise InputError(field, f"shape {arr.shape} differs from the masks' {shape}")
    if np.isinf(arr).any() or (metric and np.isnan(arr).any()):
        raise InputError(field, "contains NaN or infinity (use 0 for a missing reading)")
    if metric and (arr < 0).any():
        raise InputError(field, "negative depth")
    if metric and not (arr > 0).any():
        raise InputError(field, "all zero: no depth reading at all")
    # Relative depth is NaN where the goal has no value (frame pixels the model did not see).
    if not metric and (np.isnan(arr).all() or float(np.nanmax(arr) - np.nanmin(arr)) == 0.0):
        raise InputError(field, "constant: carries no relative depth")
    return arr


class _Geometry:
    """What the metric parts share: intrinsics, real depth, table plane."""

    def __init__(self, k: Intrinsics, real_depth: np.ndarray, table_mask: np.ndarray, cfg: MatchConfig):
        self.k = k
        self.depth = real_depth
        pts = spatial.lift_mask(table_mask, real_depth, k)
        try:
            self.plane = spatial.fit_table_plane(pts, cfg.plane_threshold, seed=cfg.seed)
        except ValueError as exc:
            raise InputError("real.depth", f"cannot find the table plane: {exc}") from None

    def height_plane(self, inst: Instance, points: np.ndarray) -> spatial.TablePlane:
        """The plane through the instance's visible top: the table plane raised by its median height."""
        h = float(np.median(points @ self.plane.normal + self.plane.offset)) if len(points) else 0.0
        return spatial.TablePlane(self.plane.normal, self.plane.offset - h, 0)

    def support(self, inst: Instance, depth: np.ndarray | None, drop: float) -> float:
        """Share of the instance's footprint where the real view shows the table, or an object on it.

        With the instance's own depth (a 6-DoF goal's, aligned), its points are dropped onto the table
        plane and looked up in the real view: seen obliquely, an object standing at the table's far edge
        shows its top past the edge, so its pixels alone would call it off the table. Without, as from
        above, its pixels are its footprint. Points outside the real image are not judged.
        """
        n, offset = self.plane.normal, self.plane.offset
        if depth is None:
            pts = spatial.lift_mask(inst.mask, self.depth, self.k, inst.origin)
            return int(np.count_nonzero(pts @ n + offset >= -drop)) / max(inst.area, 1)
        pts = spatial.lift_mask(inst.mask, depth, self.k, inst.origin)
        base = pts - np.outer(pts @ n + offset, n)
        base = base[base[:, 2] > 0]
        h, w = self.depth.shape
        u, v = spatial.project(base, self.k)
        ui, vi = np.rint(u).astype(int), np.rint(v).astype(int)
        inside = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        if not inside.any():
            return 1.0  # nothing to judge by: too little depth is depth_missing's to report
        ui, vi = ui[inside], vi[inside]
        z = self.depth[vi, ui]
        seen = spatial.backproject(ui.astype(np.float64), vi.astype(np.float64), z, self.k)
        return int(np.count_nonzero((z > 0) & (seen @ n + offset >= -drop))) / len(z)


def _planar_to_metric(fit: PlanarFit, inst: Instance, geo: _Geometry, points: np.ndarray) -> np.ndarray:
    """Camera-frame 4x4 of a pixel fit: real pixels and their images, lifted to the instance's height plane.

    The object slides on the table, so its visible top stays at one height above it; lifting both
    pixel sets to that plane turns the image transform into a turn about the normal plus a shift.
    """
    hp = geo.height_plane(inst, points)
    px = inst.pixels
    if len(px) > 3000:
        px = px[np.linspace(0, len(px) - 1, 3000).astype(int)]
    src = spatial.ray_plane(px[:, 0], px[:, 1], geo.k, hp.normal, hp.offset)
    dst_px = fit.apply(px)
    dst = spatial.ray_plane(dst_px[:, 0], dst_px[:, 1], geo.k, hp.normal, hp.offset)
    rot = geo.plane.table_from_camera_rotation()
    r2, t2 = rigid_fit_2d((src @ rot.T)[:, :2], (dst @ rot.T)[:, :2])
    t_tab = np.eye(4)
    t_tab[:2, :2], t_tab[:2, 3] = r2, t2
    return geo.plane.to_camera(t_tab)


def match(
    goal: Mapping[str, Mapping[str, np.ndarray]],
    real: Mapping[str, Mapping[str, np.ndarray]],
    *,
    mode: str = "3dof",
    real_depth: np.ndarray | None = None,
    goal_depth: np.ndarray | None = None,
    intrinsics: Any = None,
    goal_depth_kind: str = "relative",
    config: MatchConfig | None = None,
    track: Tracks | None = None,
    moved: Collection[tuple[str, int]] | None = None,
    tolerance: Tolerance = Tolerance(),
) -> MatchResult:
    """Pair each word's goal and real instances and return pick/place poses for the robot.

    `goal` and `real` map a word to its representation {"region": HxW bool, "core": HxW bool}
    (R(w) = Step(M(T/2), 0.3) + Step(M(1), 0.9)). 3-DoF fits a planar transform in the image, in
    metres on the table when `real_depth` and `intrinsics` are given. 6-DoF needs both depths and the
    intrinsics: the goal depth (relative, e.g. Marigold; or metric) is aligned to the real one on the
    table, both instances are lifted to point clouds and registered by ICP under a turn about the
    table normal. Bad input raises paca.errors.InputError naming the field.

    `track` is the previous look's `result.track` when re-observing a task (with `moved`, the (word,
    instance) pairs the robot says it moved since): real instances keep their ids, pieces split off an
    instance in place are reported, and still objects' readings are averaged (paca.matching.track).
    """
    cfg = config or MatchConfig()
    check_mode(mode)
    if goal_depth_kind not in ("relative", "metric"):
        raise InputError("goal.depth_kind", f"expected 'relative' or 'metric', got {goal_depth_kind!r}")
    shape: list[tuple[int, int]] = []
    reps_r = _side(real, "real", shape)
    reps_g = _side(goal, "goal", shape)
    if not reps_r and not reps_g:
        raise InputError("real.objects", "no object representations on either side")
    hw = shape[0]
    min_area = area_floor(cfg, hw)

    k = None if intrinsics is None else parse_intrinsics(intrinsics)
    depth_r = None if real_depth is None else _depth(real_depth, "real.depth", hw, metric=True)
    depth_g = None
    if mode == "6dof":
        if depth_r is None:
            raise InputError("real.depth", "required in 6dof mode")
        if goal_depth is None:
            raise InputError("goal.depth", "required in 6dof mode")
        if k is None:
            raise InputError("intrinsics", "required in 6dof mode")
        depth_g = _depth(goal_depth, "goal.depth", hw, metric=goal_depth_kind == "metric")
    elif depth_r is not None and k is None:
        raise InputError("intrinsics", "required to turn real.depth into metres")

    result = MatchResult(mode=mode)
    inst_r: dict[str, list[Instance]] = {}
    inst_g: dict[str, list[Instance]] = {}
    capped: list[Unmatched] = []
    for side, reps, insts in (("real", reps_r, inst_r), ("goal", reps_g, inst_g)):
        for w, (r, c) in reps.items():
            insts[w], past = capped_instances(w, r, c, min_area, cfg.max_instances_per_word)
            if past:  # one entry for all of them: thousands of entries would be the amplification again
                capped.append(Unmatched(w, side, None, reasons.TOO_MANY_INSTANCES, (
                    f"{len(past)} of its {len(insts[w]) + len(past)} components of at least {min_area} px "
                    f"({min(past)}-{max(past)} px) are past the cap of {cfg.max_instances_per_word} per word: "
                    "the largest are matched")))

    # Table pixels: outside every region of either side, with a safety margin for soft mask edges.
    union = np.zeros(hw, dtype=np.uint8)
    for region, _ in list(reps_r.values()) + list(reps_g.values()):
        union |= region.astype(np.uint8)
    if cfg.table_margin_px > 0:
        size = 2 * cfg.table_margin_px + 1
        union = cv2.dilate(union, np.ones((size, size), np.uint8))
    table = union == 0

    geo = None
    if depth_r is not None and k is not None:
        geo = _Geometry(k, depth_r, table, cfg)
        result.table_plane = (geo.plane.normal.copy(), geo.plane.offset)
        origin, axes = geo.plane.pose()
        result.table_frame = Pose(origin, quaternion_from_matrix(axes))
    aligned_goal = None
    if mode == "6dof":
        assert depth_g is not None and depth_r is not None
        try:
            alignment: DepthAlignment = spatial.align_depth(
                depth_g,
                depth_r,
                table,
                threshold=cfg.depth_threshold,
                fit_scale=goal_depth_kind == "relative",
                seed=cfg.seed,
            )
        except ValueError as exc:
            raise InputError("goal.depth", f"cannot align to real.depth: {exc}") from None
        result.depth_alignment = alignment
        # A goal seen from another view than the real camera fits no affine map of its depth: metric
        # poses from it would be metres off (and their footprints rasters of metres at millimetre cells).
        # Valid input, no usable geometry: every real object is reported unmatched, not refused.
        fit = alignment.inliers / max(alignment.total, 1)
        unfit = None
        if goal_depth_kind == "relative" and alignment.scale <= 0:
            unfit = (f"goal depth aligns to the real depth only with scale {alignment.scale:.3g} <= 0: "
                     "the goal's table does not recede as the real one does")
        elif fit < cfg.min_table_fit:
            unfit = (f"goal depth fits the real depth on {fit:.0%} of the table (need {cfg.min_table_fit:.0%}): "
                     "the goal is not seen from the real camera")
        if unfit:
            result.unmatched = [Unmatched(w, "real", None, reasons.DEPTH_UNALIGNED, unfit) for w in reps_r]
            result.track = follow(result, track, moved, tolerance, cfg.track)
            return result
        aligned_goal = alignment.scale * depth_g + alignment.shift

    # Same-word objects touching in the image form one component: where the other side shows more
    # instances, split components at their separate cores or (with metric depth) at depth steps.
    for word in set(inst_r) & set(inst_g):
        rs, gs = inst_r[word], inst_g[word]
        if len(rs) < len(gs):
            inst_r[word] = split_merged(rs, len(gs), depth_r, min_area, cfg.split_jump)
        elif len(gs) < len(rs):
            inst_g[word] = split_merged(gs, len(rs), aligned_goal, min_area, cfg.split_jump)
    result.instances = {"real": inst_r, "goal": inst_g}

    if mode == "6dof":
        # Metric top views for the assignment: perspective changes image sizes more than objects differ.
        assert geo is not None and depth_r is not None and aligned_goal is not None
        for insts, depth in ((inst_r, depth_r), (inst_g, aligned_goal)):
            for word_insts in insts.values():
                for inst in word_insts:
                    inst.footprint = spatial.footprint(inst, depth, geo.k, geo.plane, cfg.footprint_cell,
                                                   depth_points_needed(inst, cfg))

    # Where each real object stands, seen from above: the pick's footprint, and what other picks must clear.
    stands: dict[tuple[str, int], Footprint | None] = {}
    if geo is not None:
        for word_insts in inst_r.values():
            for inst in word_insts:
                stands[(inst.word, inst.index)] = spatial.footprint(
                    inst, geo.depth, geo.k, geo.plane, cfg.footprint_cell, depth_points_needed(inst, cfg), fill=True)
    cells = {key: spatial.footprint_cells(fp) for key, fp in stands.items() if fp is not None}

    def grasp(r: Instance) -> _Grasp:
        return _Grasp(stands.get((r.word, r.index)), [c for key, c in cells.items() if key != (r.word, r.index)])

    for word in list(dict.fromkeys(list(reps_r) + list(reps_g))):
        if word not in reps_g:
            result.unmatched += [Unmatched(word, "real", i.index, reasons.WORD_NOT_IN_GOAL, "no goal representation")
                                 for i in inst_r[word]]
            continue
        if word not in reps_r:
            result.unmatched += [Unmatched(word, "goal", i.index, reasons.WORD_NOT_IN_REAL, "no real representation")
                                 for i in inst_g[word]]
            continue
        rs, gs = inst_r[word], inst_g[word]
        for side, insts in (("real", rs), ("goal", gs)):
            if not insts:
                result.unmatched.append(Unmatched(word, side, None, reasons.EMPTY_REPRESENTATION,
                                                  f"no region component of at least {min_area} px"))
        # Goal instances where the real table is not are no place to send an object: pair the rest first.
        held = {g.index: 1.0 if geo is None else geo.support(g, aligned_goal, cfg.support_drop) for g in gs}
        off = [g for g in gs if held[g.index] < cfg.support_share]
        gs = [g for g in gs if held[g.index] >= cfg.support_share]
        pairs, lone_r, lone_g = assign(rs, gs, hw, cfg.travel_weight)
        for i in lone_r:
            if off:
                g = off.pop(0)
                result.unmatched.append(Unmatched(word, "real", rs[i].index, reasons.OFF_TABLE, (
                    f"goal instance {g.index} lies where the real view shows no table under "
                    f"{1 - held[g.index]:.0%} of it")))
            else:
                result.unmatched.append(Unmatched(word, "real", rs[i].index, reasons.NO_GOAL_INSTANCE,
                                                  "more real than goal instances"))
        result.unmatched += [
            Unmatched(word, "goal", g.index, reasons.NO_REAL_INSTANCE, "more goal than real instances")
            for g in [gs[j] for j in lone_g] + off
        ]
        for i, j, cost in pairs:
            if mode == "3dof":
                m = _match_3dof(rs[i], gs[j], cost, geo, cfg, grasp(rs[i]))
            else:
                assert geo is not None and aligned_goal is not None
                m = _match_6dof(rs[i], gs[j], cost, geo, aligned_goal, cfg, grasp(rs[i]))
            if isinstance(m, Unmatched):
                result.unmatched.append(m)
            else:
                fp = stands.get((rs[i].word, rs[i].index))
                m.height = None if fp is None else fp.height
                result.objects.append(m)
    result.unmatched += capped
    standing = [(inst, stands.get((inst.word, inst.index))) for insts in inst_r.values() for inst in insts]
    # Numbers first (the track's), so that a shared_pick names the entry that moves the object as the plan does.
    result.track = follow(result, track, moved, tolerance, cfg.track)
    _one_move_per_object(result, {(i.word, i.index): i for insts in inst_r.values() for i in insts}, cfg)
    _words_not_seen(result, inst_r)
    arrange(result, {(inst.word, inst.index): fp for inst, fp in standing}, None if geo is None else geo.plane,
            None if geo is None else geo.k, None if geo is None else geo.depth, tolerance, cfg.order)
    return result


def _words_not_seen(result: MatchResult, real: Mapping[str, list[Instance]]) -> None:
    """A word every region of which is another entry's object (shared_pick) has no object of its own in view:
    its object fell off the table, or is hidden; the table is not done while it is missing."""
    kept = {m.word for m in result.objects}
    for word, insts in real.items():
        if insts and word not in kept and not any(
                u.word == word and u.side == "real" and u.reason != reasons.SHARED_PICK for u in result.unmatched):
            result.unmatched.append(Unmatched(word, "real", None, reasons.NOT_SEEN, (
                f"each of its {len(insts)} regions lies on another entry's object: no {word} of its own is in view")))


def _one_move_per_object(result: MatchResult, real: dict[tuple[str, int], Instance], cfg: MatchConfig) -> None:
    """Two entries whose picks are one object (each pick inside the other's region, or the picks closer than
    `shared_pick_m`) would send a gripper to the same place twice: one of them moves it, the other is reported
    `shared_pick`.

    Which one: the choice that moves the most objects, then leaves the most of the plan's words an object,
    then fits best. Attention of one word spilling onto its neighbour of another word (a fork's onto the
    spoon beside it, a pen's onto a stapler) claims the neighbour twice, and the spilling word has its own
    object elsewhere; taking the better fit alone gave the neighbour to the spilling word and left its own
    word with nothing to move.
    """
    entries = sorted(result.objects, key=lambda o: o.cost)
    n = len(entries)
    pairs = np.zeros((n, n), bool)
    for i in range(n):
        for j in range(i):  # _same_pick is symmetric
            pairs[i, j] = pairs[j, i] = _same_pick(entries[i], entries[j], real, cfg)
    clash = [{int(j) for j in np.flatnonzero(row)} for row in pairs]
    chosen: set[int] = set()
    groups: list[list[frozenset[int]]] = []  # per group of clashing entries, the ways to keep one per object
    labels = connected_components(pairs, directed=False)[1] if n else np.zeros(0, int)
    for label in np.unique(labels):
        group = [int(i) for i in np.flatnonzero(labels == label)]
        if len(group) == 1:
            chosen |= set(group)
        else:
            groups.append(_keeps(group, clash))
    ways = math.prod(len(g) for g in groups)
    combos = itertools.product(*groups) if ways <= _MAX_WAYS else [tuple(g[0] for g in groups)]
    fixed = {entries[i].word for i in chosen}

    def score(combo: tuple[frozenset[int], ...]) -> tuple[int, int, float]:
        kept = set().union(*combo)
        return (-len(kept), -len(fixed | {entries[i].word for i in kept}), sum(entries[i].cost for i in kept))

    chosen |= set().union(*min(combos, key=score, default=()))
    for i, m in enumerate(entries):
        if i not in chosen:
            other = next(entries[j] for j in sorted(clash[i]) if j in chosen)
            detail = f"its pick lies on {other.word}#{other.instance}, which is moved instead"
            result.unmatched.append(Unmatched(m.word, "real", m.instance, reasons.SHARED_PICK, detail))
    moved = {id(entries[i]) for i in chosen}
    result.objects = [m for m in result.objects if id(m) in moved]


_MAX_WAYS = 4096  # beyond this many combinations (a hostile plan), each group keeps its best fits greedily


def _keeps(group: list[int], clash: list[set[int]]) -> list[frozenset[int]]:
    """The maximal sets of a group's entries (in cost order) that keep no two clashing ones, best fits first.

    A group of n entries has at most 2^n subsets; groups past 10 entries keep only the greedy choice.
    """
    greedy: set[int] = set()
    for i in group:
        if not clash[i] & greedy:
            greedy.add(i)
    if len(group) > 10:
        return [frozenset(greedy)]
    out = [frozenset(greedy)]
    for bits in range(1, 1 << len(group)):
        pick = frozenset(group[k] for k in range(len(group)) if bits >> k & 1)
        free = all(not clash[i] & pick for i in pick)
        maximal = free and all(clash[j] & pick for j in group if j not in pick)
        if maximal and pick != out[0]:
            out.append(pick)
    return out


def _same_pick(a: ObjectMatch, b: ObjectMatch, real: dict[tuple[str, int], Instance], cfg: MatchConfig) -> bool:
    def inside(m: ObjectMatch, inst: Instance) -> bool:
        return inst.contains(*(round(c) for c in m.pick_pixel))

    if inside(a, real[b.word, b.instance]) and inside(b, real[a.word, a.instance]):
        return True
    gap = float(np.linalg.norm(np.subtract(a.pick.position, b.pick.position)))
    return a.units == b.units == "m" and gap < cfg.shared_pick_m


def _by_symmetry(t: np.ndarray, pick: np.ndarray, normal: np.ndarray, order: int,
                 extra: float | None = None) -> np.ndarray:
    """`t` with its turn folded by the pair's symmetry order about the pick: none for a round pair, the
    smaller twin for a twofold one (paca.matching.symmetry); the place T x pick stays where it was.
    `extra` turns it by that much about the pick instead."""
    theta = spatial.angle_about(t[:3, :3], normal)
    if extra is None:
        extra = fold_turn(theta, order) - theta
    if abs(extra) < 1e-12:
        return t
    r = spatial.rotation_about(normal, extra)
    out = np.eye(4)
    out[:3, :3] = t[:3, :3] @ r
    out[:3, 3] = t[:3, :3] @ (pick - r @ pick) + t[:3, 3]
    return out


def _object_match(r: Instance, g: Instance, cost: float, fit: tuple[float, float], t: np.ndarray, pick: np.ndarray,
                  frame: np.ndarray, normal: np.ndarray, rot_table: np.ndarray, units: str,
                  symmetry: int) -> ObjectMatch:
    """Pick at `pick` with the grasp `frame`; the place is T x pick, the grasp turned with the object.

    `fit` is the fit's (fitness, rmse); `t` is folded by `symmetry` first (see _by_symmetry).
    """
    t = _by_symmetry(t, pick, normal, symmetry)
    place = t[:3, :3] @ pick + t[:3, 3]
    return ObjectMatch(
        word=r.word,
        instance=r.index,
        goal_instance=g.index,
        pick=Pose(pick, quaternion_from_matrix(frame)),
        place=Pose(place, quaternion_from_matrix(t[:3, :3] @ frame)),
        transform=t,
        delta=table_delta(t, pick, place, normal, rot_table),
        fitness=fit[0],
        rmse=fit[1],
        cost=cost,
        units=units,
        pick_pixel=(float(r.centroid[0]), float(r.centroid[1])),
        place_pixel=(float(g.centroid[0]), float(g.centroid[1])),
        symmetry=symmetry,
    )


@dataclass
class _Grasp:
    """A real instance's footprint for the pick (filled where depth is missing, see spatial.footprint,
    unlike the assignment's; None with too little depth) and the other real objects' footprint cells."""

    footprint: Footprint | None
    others: list[np.ndarray]


def _top_grasp(grasp: _Grasp, geo: _Geometry, cfg: MatchConfig, fallback: np.ndarray,
               axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pick point and grasp frame: above the real footprint's centre at the object's top, x along its
    principal axis, moved along the footprint where the centre is within reach of another object.
    Seen obliquely, the visible points lie on the camera-facing side at mid-height, so their mean is no
    place for a top-down grasp; without a footprint (too little depth) it is what is left."""
    normal = geo.plane.normal
    fp = grasp.footprint
    if fp is None:
        return fallback, grasp_frame(normal, axis)
    at = spatial.clear_point(fp, grasp.others, cfg.grip_clearance_m)
    return spatial.top_centre(fp, geo.plane, at), grasp_frame(normal, spatial.footprint_axis(fp, geo.plane))


def _match_3dof(r: Instance, g: Instance, cost: float, geo: _Geometry | None, cfg: MatchConfig,
                grasp: _Grasp) -> ObjectMatch:
    order = pair_symmetry(r.symmetry, g.symmetry)
    fit = fit_planar(r, g, cfg.core_weight, cfg.pixel_tolerance, cfg.max_points, symmetry=order)
    axis_img = np.array([math.cos(r.angle), math.sin(r.angle)])
    if geo is None:
        # Pixel mode: the table is taken as parallel to the image (top-down), normal = -camera z.
        t = np.eye(4)
        t[:2, :2], t[:2, 3] = fit.rotation, fit.translation
        pick = np.array([r.centroid[0], r.centroid[1], 0.0])
        normal = np.array([0.0, 0.0, -1.0])
        frame = grasp_frame(normal, np.array([axis_img[0], axis_img[1], 0.0]))
        return _object_match(r, g, cost, (fit.fitness, fit.rmse), t, pick, frame, normal, PIXEL_TABLE, "px", order)
    pts = spatial.lift_mask(r.mask, geo.depth, geo.k, r.origin)
    if len(pts) < 3:
        pts = spatial.ray_plane(r.pixels[:, 0], r.pixels[:, 1], geo.k, geo.plane.normal, geo.plane.offset)
    t = _planar_to_metric(fit, r, geo, pts)
    normal = geo.plane.normal
    a = spatial.ray_plane(
        np.array([r.centroid[0], r.centroid[0] + axis_img[0]]),
        np.array([r.centroid[1], r.centroid[1] + axis_img[1]]),
        geo.k,
        normal,
        geo.plane.offset,
    )
    pick, frame = _top_grasp(grasp, geo, cfg, pts.mean(axis=0), a[1] - a[0])
    return _object_match(r, g, cost, (fit.fitness, fit.rmse), t, pick, frame, normal,
                         geo.plane.table_from_camera_rotation(), "m", order)


def depth_points_needed(inst: Instance, cfg: MatchConfig) -> int:
    """How many of the instance's pixels must have depth for its 6-DoF fit (see MatchConfig)."""
    share = math.ceil(cfg.min_depth_share * inst.area)
    return max(cfg.min_depth_floor, min(cfg.min_depth_points, share))


def _match_6dof(
    r: Instance, g: Instance, cost: float, geo: _Geometry, goal_depth: np.ndarray, cfg: MatchConfig, grasp: _Grasp
) -> ObjectMatch | Unmatched:
    src = spatial.lift_mask(r.mask, geo.depth, geo.k, r.origin)
    dst = spatial.lift_mask(g.mask, goal_depth, geo.k, g.origin)
    for points, inst, what in ((src, r, f"{len(src)} region pixels with real depth"),
                               (dst, g, f"goal instance {g.index} has {len(dst)} pixels with positive aligned depth")):
        if len(points) < (need := depth_points_needed(inst, cfg)):
            return Unmatched(r.word, "real", r.index, reasons.DEPTH_MISSING, f"{what}, need {need}")
    extent = float(np.linalg.norm(np.ptp(src, axis=0)))
    cell = float(np.clip(extent / 100.0, 1e-3, 3e-3))
    order = pair_symmetry(r.symmetry, g.symmetry)
    fit = spatial.register(
        src,
        dst,
        geo.plane,
        voxel=cfg.voxel,
        cell=cell,
        real_core=spatial.lift_mask_dense(r.core_mask, geo.depth, geo.k, cell, origin=r.origin),
        goal_core=spatial.lift_mask_dense(g.core_mask, goal_depth, geo.k, cell, origin=g.origin),
        real_footprint=spatial.lift_mask_dense(r.mask, geo.depth, geo.k, cell, origin=r.origin),
        goal_footprint=spatial.lift_mask_dense(g.mask, goal_depth, geo.k, cell, origin=g.origin),
        twin_share=cfg.twin_share,
        symmetry=order,
    )
    e1, e2 = geo.plane.basis()
    _, _, ang, _ = principal_axes(np.stack([src @ e1, src @ e2], axis=1))
    pick, frame = _top_grasp(grasp, geo, cfg, src.mean(axis=0), math.cos(ang) * e1 + math.sin(ang) * e2)
    t = fit.transform
    if order == NONE:
        t = _twin_by_outline(t, r, g, pick, geo.plane.normal, cfg)
    return _object_match(r, g, cost, (fit.fitness, fit.rmse), t, pick, frame, geo.plane.normal,
                         geo.plane.table_from_camera_rotation(), "m", order)


def _twin_by_outline(t: np.ndarray, r: Instance, g: Instance, pick: np.ndarray, normal: np.ndarray,
                     cfg: MatchConfig) -> np.ndarray:
    """`t`, or its half-turn twin about the pick, whichever agrees with the image outlines' fit.

    A 6-DoF goal is seen from the real camera, so its outline shows what the footprints, lifted through
    noisy depth, blur: a mug's handle. The footprint fit prefers the wrong twin of a mug; the outlines'
    turn (about the camera's -z, as the table's normal faces the camera) is off by perspective but never
    by a quarter turn, so it can tell the twins apart.
    """
    img = fit_planar(r, g, cfg.core_weight, cfg.pixel_tolerance, cfg.max_points)
    facing = 1.0 if normal[2] < 0 else -1.0  # the normal towards the camera is about -z: image turns are -theta
    theta = spatial.angle_about(t[:3, :3], normal)
    if abs(fold_turn(theta - facing * -img.theta, NONE)) <= math.pi / 2:
        return t
    return _by_symmetry(t, pick, normal, NONE, extra=math.pi)
