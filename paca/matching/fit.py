"""Transforms and poses of one pair: a real instance, the goal instance it was assigned, and how to move it.

3-DoF fits a planar transform to the outlines (paca.matching.planar), lifted to metres on the table
when there is depth; 6-DoF registers the lifted point clouds by ICP under a turn about the table
normal (paca.matching.spatial). Either way the pick is above the object's footprint, x along its
axis, and the place is T x pick with the grasp turned with the object, folded by the pair's symmetry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from paca.errors import InputError
from paca.matching import reasons, spatial
from paca.matching.config import MatchConfig
from paca.matching.instances import Footprint, Instance, principal_axes
from paca.matching.planar import PlanarFit, fit_planar, rigid_fit_2d
from paca.matching.poses import PIXEL_TABLE, grasp_frame, quaternion_from_matrix, table_delta
from paca.matching.symmetry import NONE, fold_turn, footprint_order, pair_symmetry
from paca.matching.types import Intrinsics, ObjectMatch, Pose, Unmatched


class TableGeometry:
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
        h = float(np.median(self.plane.height(points))) if len(points) else 0.0
        return spatial.TablePlane(self.plane.normal, self.plane.offset - h, 0)

    def support(self, inst: Instance, depth: np.ndarray | None, drop: float) -> float:
        """Share of the instance's footprint where the real view shows the table, or an object on it.

        With the instance's own depth (a 6-DoF goal's, aligned), its points are dropped onto the table
        plane and looked up in the real view: seen obliquely, an object standing at the table's far edge
        shows its top past the edge, so its pixels alone would call it off the table. Without, as from
        above, its pixels are its footprint. Points outside the real image are not judged.
        """
        if depth is None:
            pts = spatial.lift_mask(inst.mask, self.depth, self.k, inst.origin)
            return int(np.count_nonzero(self.plane.height(pts) >= -drop)) / max(inst.area, 1)
        pts = spatial.lift_mask(inst.mask, depth, self.k, inst.origin)
        inside, _, held = spatial.grounded(pts, self.depth, self.k, self.plane, drop)
        if not inside.any():
            return 1.0  # nothing to judge by: too little depth is depth_missing's to report
        return int(np.count_nonzero(held)) / int(np.count_nonzero(inside))


def _planar_to_metric(fit: PlanarFit, inst: Instance, geo: TableGeometry, points: np.ndarray) -> np.ndarray:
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
class Grasp:
    """A real instance's footprint for the pick (filled where depth is missing, see spatial.footprint,
    unlike the assignment's; None with too little depth) and the other real objects' footprint cells."""

    footprint: Footprint | None
    others: list[np.ndarray]


def _top_grasp(grasp: Grasp, geo: TableGeometry, cfg: MatchConfig, fallback: np.ndarray,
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


def fit_3dof(r: Instance, g: Instance, cost: float, geo: TableGeometry | None, cfg: MatchConfig,
                grasp: Grasp) -> ObjectMatch:
    # Seen from above, a footprint tells a mouse from a disc where its outline cannot, if it is the whole object.
    fp = grasp.footprint
    whole = fp is not None and geo is not None and not spatial.cut_by_region(r, geo.depth, geo.k, geo.plane)
    order = footprint_order(r.symmetry, g.symmetry, fp.shape.elongation if whole else None)
    fit = fit_planar(r, g, cfg.core_weight, cfg.pixel_tolerance, cfg.max_points, symmetry=order,
                     size_ratio=cfg.size_ratio)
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


def fit_6dof(
    r: Instance, g: Instance, cost: float, geo: TableGeometry, goal_depth: np.ndarray, cfg: MatchConfig, grasp: Grasp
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
    top = float(np.quantile(geo.plane.height(src), spatial.TOP_QUANTILE))
    neighbour = max(cfg.neighbour_rise * top, top + cfg.neighbour_margin_m)
    if len(spatial.below(dst, geo.plane, neighbour)) < depth_points_needed(g, cfg):
        neighbour = math.inf  # a region mostly over its real object's height: the assignment's to judge, not the fit's
    scale = spatial.stand_scale(dst, src, geo.plane, top, neighbour, cfg.max_stand_rescale, cfg.stand_top_ratio)

    def held(points: np.ndarray) -> np.ndarray:
        return spatial.below(points, geo.plane, neighbour) * scale

    fit = spatial.register(
        src,
        held(dst),
        geo.plane,
        voxel=cfg.voxel,
        cell=cell,
        real_core=spatial.lift_mask_dense(r.core_mask, geo.depth, geo.k, cell, origin=r.origin),
        goal_core=held(spatial.lift_mask_dense(g.core_mask, goal_depth, geo.k, cell, origin=g.origin)),
        real_footprint=spatial.lift_mask_dense(r.mask, geo.depth, geo.k, cell, origin=r.origin),
        goal_footprint=held(spatial.lift_mask_dense(g.mask, goal_depth, geo.k, cell, origin=g.origin)),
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
