"""Steps 4 and 5 of PACA: match goal and real representations per word, then pick and place poses.

`match` runs the method's phases in order, each a function of its own: the inputs checked
(`paca.matching.inputs`), each side's instances, the table (pixels, plane, the goal depth aligned
to it), touching instances split, top views, the assignment of real instances to goal instances,
each pair's transform and poses (`paca.matching.fit`), the task's track (`paca.matching.track`),
one move per object (`paca.matching.moves`), and the plan's places, order and steps
(`paca.matching.order`). Every instance left without a move is reported with its reason
(`paca.matching.reasons`) by the phase that leaves it so.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from typing import Any

import cv2
import numpy as np

from paca import deadline
from paca.errors import InputError
from paca.matching import reasons, spatial
from paca.matching.assign import assign
from paca.matching.config import MatchConfig, area_floor
from paca.matching.fit import Grasp, TableGeometry, depth_points_needed, fit_3dof, fit_6dof
from paca.matching.inputs import MatchInputs, read_inputs
from paca.matching.instances import Footprint, Instance, capped_instances, split_merged
from paca.matching.moves import one_move_per_object, words_not_seen
from paca.matching.order import arrange
from paca.matching.poses import quaternion_from_matrix
from paca.matching.tolerance import Tolerance
from paca.matching.track import Tracks, follow, kept_pairs
from paca.matching.types import DepthAlignment, MatchResult, Pose, Unmatched

Instances = dict[str, list[Instance]]  # word -> its instances on one side
Stands = dict[tuple[str, int], Footprint | None]  # (word, real instance) -> its footprint for the pick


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
    region_scale: float = 1.0,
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

    `region_scale` is the model's working pixels per frame pixel the masks were drawn at (the framing's
    `scale`): outlines are judged for symmetry at that detail (paca.matching.symmetry).
    """
    cfg = config or MatchConfig()
    # Under a service's deadline (`paca.deadline.scope`) each footprint, word and pair first checks it, so a
    # match its caller stopped waiting for frees its worker within one step instead of running to its end.
    inputs = read_inputs(goal, real, mode, real_depth, goal_depth, intrinsics, goal_depth_kind, region_scale)
    detail = min(1.0, inputs.region_scale)  # a model finer than the frame draws no finer than its pixels
    min_area = area_floor(cfg, inputs.shape, detail)
    result = MatchResult(mode=mode)
    reals, goals, capped = find_instances(inputs, min_area, cfg)
    table = table_pixels(inputs, cfg.table_margin_px)
    geometry = table_geometry(inputs, table, cfg, result)
    aligned_goal = None
    if mode == "6dof":
        aligned_goal = align_goal_depth(inputs, table, cfg, result)
        if aligned_goal is None:  # no usable geometry: every real word was reported depth_unaligned
            result.track = follow(result, track, moved, tolerance, cfg.track)
            return result
    split_touching(reals, goals, inputs.real_depth, aligned_goal, min_area, cfg)
    for inst in (i for side in (reals, goals) for insts in side.values() for i in insts):
        inst.detail = detail
    result.instances = {"real": reals, "goal": goals}
    if mode == "6dof":
        assert geometry is not None and inputs.real_depth is not None and aligned_goal is not None
        top_views(reals, goals, geometry, inputs.real_depth, aligned_goal, cfg)
    stands = pick_footprints(reals, geometry, cfg)
    cells = {key: spatial.footprint_cells(fp) for key, fp in stands.items() if fp is not None}
    for word in list(dict.fromkeys(list(inputs.real) + list(inputs.goal))):
        deadline.check()
        if word not in inputs.goal or word not in inputs.real:
            result.unmatched += one_sided(word, reals, goals)
            continue
        pairs = assign_instances(word, reals[word], goals[word], geometry, aligned_goal, inputs.shape, min_area,
                                 cfg, result, track)
        fit_pairs(pairs, mode, geometry, aligned_goal, stands, cells, cfg, result)
    result.unmatched += capped
    standing = [(inst, stands.get((inst.word, inst.index))) for insts in reals.values() for inst in insts]
    # Numbers first (the track's), so that a shared_pick names the entry that moves the object as the plan does.
    result.track = follow(result, track, moved, tolerance, cfg.track)
    one_move_per_object(result, {(i.word, i.index): i for insts in reals.values() for i in insts}, cfg)
    words_not_seen(result, reals)
    plane, k, depth = (None, None, None) if geometry is None else (geometry.plane, geometry.k, geometry.depth)
    deadline.check()
    arrange(result, {(inst.word, inst.index): fp for inst, fp in standing}, plane, k, depth, tolerance, cfg.order)
    return result


# -- instances ---------------------------------------------------------------------------------------
def find_instances(inputs: MatchInputs, min_area: int,
                   cfg: MatchConfig) -> tuple[Instances, Instances, list[Unmatched]]:
    """Each side's instances per word: its region's components of at least `min_area` pixels, the largest
    `max_instances_per_word` of them; one too_many_instances entry per word for the rest."""
    found: dict[str, Instances] = {"real": {}, "goal": {}}
    capped: list[Unmatched] = []
    for side, masks in (("real", inputs.real), ("goal", inputs.goal)):
        insts = found[side]
        for word, (region, core) in masks.items():
            insts[word], past = capped_instances(word, region, core, min_area, cfg.max_instances_per_word)
            if past:  # one entry for all of them: thousands of entries would be the amplification again
                capped.append(Unmatched(word, side, None, reasons.TOO_MANY_INSTANCES, (
                    f"{len(past)} of its {len(insts[word]) + len(past)} components of at least {min_area} px "
                    f"({min(past)}-{max(past)} px) are past the cap of {cfg.max_instances_per_word} per word: "
                    "the largest are matched")))
    return found["real"], found["goal"], capped


def split_touching(reals: Instances, goals: Instances, real_depth: np.ndarray | None, goal_depth: np.ndarray | None,
                   min_area: int, cfg: MatchConfig) -> None:
    """Same-word objects touching in the image form one component: where the other side shows more
    instances, split components at their separate cores or (with metric depth) at depth steps."""
    for word in set(reals) & set(goals):
        real_insts, goal_insts = reals[word], goals[word]
        if len(real_insts) < len(goal_insts):
            reals[word] = split_merged(real_insts, len(goal_insts), real_depth, min_area, cfg.split_jump)
        elif len(goal_insts) < len(real_insts):
            goals[word] = split_merged(goal_insts, len(real_insts), goal_depth, min_area, cfg.split_jump)


# -- the table ---------------------------------------------------------------------------------------
def table_pixels(inputs: MatchInputs, margin_px: int) -> np.ndarray:
    """Table pixels: outside every region of either side, with a safety margin for soft mask edges."""
    union = np.zeros(inputs.shape, dtype=np.uint8)
    for region, _ in list(inputs.real.values()) + list(inputs.goal.values()):
        union |= region.astype(np.uint8)
    if margin_px > 0:
        size = 2 * margin_px + 1
        union = cv2.dilate(union, np.ones((size, size), np.uint8))
    return union == 0


def table_geometry(inputs: MatchInputs, table: np.ndarray, cfg: MatchConfig,
                   result: MatchResult) -> TableGeometry | None:
    """The table plane in the real depth, and the result's table plane and frame; None without depth and
    intrinsics (the plan is then in pixels)."""
    if inputs.real_depth is None or inputs.intrinsics is None:
        return None
    geometry = TableGeometry(inputs.intrinsics, inputs.real_depth, table, cfg)
    result.table_plane = (geometry.plane.normal.copy(), geometry.plane.offset)
    origin, axes = geometry.plane.pose()
    result.table_frame = Pose(origin, quaternion_from_matrix(axes))
    return geometry


def align_goal_depth(inputs: MatchInputs, table: np.ndarray, cfg: MatchConfig,
                     result: MatchResult) -> np.ndarray | None:
    """6-DoF: the goal depth aligned to the real one on the table (`result.depth_alignment`), or None with
    every real word reported depth_unaligned when no affine map fits it.

    A goal seen from another view than the real camera fits no affine map of its depth: metric poses
    from it would be metres off (and their footprints rasters of metres at millimetre cells). Valid
    input, no usable geometry: every real object is reported unmatched, not refused.
    """
    assert inputs.goal_depth is not None and inputs.real_depth is not None
    relative = inputs.goal_depth_kind == "relative"
    try:
        alignment: DepthAlignment = spatial.align_depth(inputs.goal_depth, inputs.real_depth, table,
                                                        threshold=cfg.depth_threshold, fit_scale=relative,
                                                        seed=cfg.seed)
    except ValueError as exc:
        raise InputError("goal.depth", f"cannot align to real.depth: {exc}") from None
    result.depth_alignment = alignment
    fit = alignment.inliers / max(alignment.total, 1)
    unfit = None
    if relative and alignment.scale <= 0:
        unfit = (f"goal depth aligns to the real depth only with scale {alignment.scale:.3g} <= 0: "
                 "the goal's table does not recede as the real one does")
    elif fit < cfg.min_table_fit:
        unfit = (f"goal depth fits the real depth on {fit:.0%} of the table (need {cfg.min_table_fit:.0%}): "
                 "the goal is not seen from the real camera")
    if unfit:
        result.unmatched = [Unmatched(w, "real", None, reasons.DEPTH_UNALIGNED, unfit) for w in inputs.real]
        return None
    return alignment.scale * inputs.goal_depth + alignment.shift


# -- top views ---------------------------------------------------------------------------------------
def top_views(reals: Instances, goals: Instances, geometry: TableGeometry, real_depth: np.ndarray,
              goal_depth: np.ndarray, cfg: MatchConfig) -> None:
    """6-DoF: every instance's metric footprint, for the assignment: perspective changes image sizes more
    than objects differ."""
    for insts, depth in ((reals, real_depth), (goals, goal_depth)):
        for word_insts in insts.values():
            for inst in word_insts:
                deadline.check()
                inst.footprint = spatial.footprint(inst, depth, geometry.k, geometry.plane, cfg.footprint_cell,
                                                   depth_points_needed(inst, cfg))


def pick_footprints(reals: Instances, geometry: TableGeometry | None, cfg: MatchConfig) -> Stands:
    """Where each real object stands, seen from above: the pick's footprint, and what other picks must clear."""
    stands: Stands = {}
    if geometry is not None:
        for word_insts in reals.values():
            for inst in word_insts:
                deadline.check()
                stands[(inst.word, inst.index)] = spatial.footprint(
                    inst, geometry.depth, geometry.k, geometry.plane, cfg.footprint_cell,
                    depth_points_needed(inst, cfg), fill=True)
    return stands


# -- assignment --------------------------------------------------------------------------------------
def one_sided(word: str, reals: Instances, goals: Instances) -> list[Unmatched]:
    """A word with a representation on one side only: each of its instances is reported, none is paired."""
    if word not in goals:
        return [Unmatched(word, "real", i.index, reasons.WORD_NOT_IN_GOAL, "no goal representation")
                for i in reals[word]]
    return [Unmatched(word, "goal", i.index, reasons.WORD_NOT_IN_REAL, "no real representation") for i in goals[word]]


def assign_instances(word: str, reals: list[Instance], goals: list[Instance], geometry: TableGeometry | None,
                     goal_depth: np.ndarray | None, shape: tuple[int, int], min_area: int, cfg: MatchConfig,
                     result: MatchResult, track: Tracks | None = None) -> list[tuple[Instance, Instance, float]]:
    """Assign one word's real instances to its goal instances (`paca.matching.assign`) and report every
    instance left without a partner, with why; (real, goal, cost) per pair.

    Goal instances where the real table is not are no place to send an object: the rest are paired
    first, and a real instance left over is off_table while one of them is left.
    """
    for side, insts in (("real", reals), ("goal", goals)):
        if not insts:
            result.unmatched.append(Unmatched(word, side, None, reasons.EMPTY_REPRESENTATION,
                                              f"no region component of at least {min_area} px"))
    held = {g.index: 1.0 if geometry is None else geometry.support(g, goal_depth, cfg.support_drop) for g in goals}
    off = [g for g in goals if held[g.index] < cfg.support_share]
    placeable = [g for g in goals if held[g.index] >= cfg.support_share]
    pairs, lone_real, lone_goal = assign(reals, placeable, shape, cfg.travel_weight,
                                         kept_pairs(reals, placeable, track, cfg.track))
    for i in lone_real:
        if off:
            g = off.pop(0)
            result.unmatched.append(Unmatched(word, "real", reals[i].index, reasons.OFF_TABLE, (
                f"goal instance {g.index} lies where the real view shows no table under "
                f"{1 - held[g.index]:.0%} of it")))
        else:
            result.unmatched.append(Unmatched(word, "real", reals[i].index, reasons.NO_GOAL_INSTANCE,
                                              "more real than goal instances"))
    result.unmatched += [
        Unmatched(word, "goal", g.index, reasons.NO_REAL_INSTANCE, "more goal than real instances")
        for g in [placeable[j] for j in lone_goal] + off
    ]
    return [(reals[i], placeable[j], cost) for i, j, cost in pairs]


# -- transforms and poses ----------------------------------------------------------------------------
def fit_pairs(pairs: list[tuple[Instance, Instance, float]], mode: str, geometry: TableGeometry | None,
              goal_depth: np.ndarray | None, stands: Stands, cells: dict[tuple[str, int], np.ndarray],
              cfg: MatchConfig, result: MatchResult) -> None:
    """Each pair's transform and pick and place poses (`paca.matching.fit`): a move in `result.objects`, or
    the reason it has none in `result.unmatched`. `cells`: each real object's footprint cells, which a pick
    keeps clear of."""
    for real_inst, goal_inst, cost in pairs:
        deadline.check()
        key = (real_inst.word, real_inst.index)
        grasp = Grasp(stands.get(key), [c for other, c in cells.items() if other != key])
        if mode == "3dof":
            m = fit_3dof(real_inst, goal_inst, cost, geometry, cfg, grasp)
        else:
            assert geometry is not None and goal_depth is not None
            m = fit_6dof(real_inst, goal_inst, cost, geometry, goal_depth, cfg, grasp)
        if isinstance(m, Unmatched):
            result.unmatched.append(m)
        else:
            fp = stands.get(key)
            m.height = None if fp is None else fp.height
            result.objects.append(m)
