"""6-DoF: depth alignment, lifting masks to point clouds, the table plane, and table-constrained ICP."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d
from scipy import ndimage
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from paca.matching.instances import Footprint, Instance, describe
from paca.matching.planar import chamfer, fit_planar, rigid_fit_2d
from paca.matching.types import DepthAlignment, Intrinsics

TOP_QUANTILE = 0.95  # an instance's top: the quantile of its heights over the table (a few points are noise)


def backproject(u: np.ndarray, v: np.ndarray, z: np.ndarray, k: Intrinsics) -> np.ndarray:
    """Pinhole lift of pixels (u, v) at camera depth z to (N, 3) camera-frame points."""
    return np.stack([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z], axis=1)


def project(points: np.ndarray, k: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (u, v) of (N, 3) camera-frame points in front of the camera (z > 0)."""
    z = points[:, 2]
    return points[:, 0] / z * k.fx + k.cx, points[:, 1] / z * k.fy + k.cy


def _window(mask: np.ndarray, depth: np.ndarray, origin: tuple[int, int]) -> np.ndarray:
    """The part of a frame-sized `depth` under a mask that starts at `origin` (row, column)."""
    (v0, u0), (h, w) = origin, mask.shape
    return depth[v0:v0 + h, u0:u0 + w]


def lift_mask(mask: np.ndarray, depth: np.ndarray, k: Intrinsics, origin: tuple[int, int] = (0, 0)) -> np.ndarray:
    """Points of the mask pixels that have a depth reading (> 0 and finite).

    The mask may be an instance's box at `origin` (row, column) of the frame `depth` covers.
    """
    depth = _window(mask, depth, origin)
    sel = mask & np.isfinite(depth) & (depth > 0)
    vv, uu = np.nonzero(sel)
    return backproject((uu + origin[1]).astype(np.float64), (vv + origin[0]).astype(np.float64),
                       depth[vv, uu].astype(np.float64), k)


def lift_mask_dense(
    mask: np.ndarray, depth: np.ndarray, k: Intrinsics, spacing: float, max_jump: float = 0.05, max_steps: int = 12,
    origin: tuple[int, int] = (0, 0),
) -> np.ndarray:
    """Mask points plus points interpolated between image neighbours, at most `spacing` apart.

    Seen obliquely, neighbouring pixels land centimetres apart on the table; filling between
    neighbours on the same surface (depth jump below max_jump) makes a hole-free footprint.
    `origin` as in lift_mask.
    """
    depth = _window(mask, depth, origin)
    sel = mask & np.isfinite(depth) & (depth > 0)
    rows, cols = np.flatnonzero(sel.any(axis=1)), np.flatnonzero(sel.any(axis=0))
    if not len(rows):
        return np.empty((0, 3))
    # Only the mask's bounding box: the cost follows the object, not the frame's resolution.
    # Pixels far finer than `spacing` (a 4K frame) add no coverage: every `step`-th is still under half of it.
    step = max(1, int(spacing * min(k.fx, k.fy) / (2.0 * float(np.median(depth[sel])))))
    if not sel[rows[0]::step, cols[0]::step].any():
        step = 1  # the stride passed every pixel (a long focal length, a sparse mask): no points is no footprint
    box = (slice(rows[0], rows[-1] + 1, step), slice(cols[0], cols[-1] + 1, step))
    sel, depth = sel[box], depth[box]
    h, w = sel.shape
    (v0, u0) = origin
    vv, uu = np.mgrid[rows[0] + v0:rows[-1] + 1 + v0:step, cols[0] + u0:cols[-1] + 1 + u0:step]
    z = np.where(sel, depth, 0.0).astype(np.float64)
    xyz = np.stack([(uu - k.cx) / k.fx * z, (vv - k.cy) / k.fy * z, z], axis=-1)
    out = [xyz[sel]]
    for dv, du in ((1, 0), (0, 1), (1, 1)):
        a = sel[: h - dv, : w - du] & sel[dv:, du:]
        pa, pb = xyz[: h - dv, : w - du][a], xyz[dv:, du:][a]
        near = np.abs(pa[:, 2] - pb[:, 2]) < max_jump
        pa, pb = pa[near], pb[near]
        if not len(pa):
            continue
        steps = int(np.clip(np.ceil(np.linalg.norm(pb - pa, axis=1).max() / spacing), 1, max_steps))
        for i in range(1, steps):
            out.append(pa + (pb - pa) * (i / steps))
    return np.concatenate(out)


def ray_plane(u: np.ndarray, v: np.ndarray, k: Intrinsics, normal: np.ndarray, offset: float) -> np.ndarray:
    """Where the rays through pixels meet the plane n . p + offset = 0."""
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u, dtype=np.float64)], axis=1)
    denom = rays @ normal
    z = -offset / np.where(np.abs(denom) < 1e-12, 1e-12, denom)
    return rays * z[:, None]


def align_depth(
    goal: np.ndarray,
    real: np.ndarray,
    mask: np.ndarray,
    *,
    threshold: float = 0.005,
    fit_scale: bool = True,
    iterations: int = 256,
    max_samples: int = 20000,
    seed: int = 0,
) -> DepthAlignment:
    """Fit real ~= scale * goal + shift on `mask` pixels (the table) by RANSAC, then LSQ on inliers.

    Goal depth from a monocular estimator (Marigold) is affine-invariant, so only the table, which is
    the same surface in both images, can pin down scale and shift; objects (moved) are excluded by the
    caller's mask, and RANSAC with a residual threshold in metres rejects what the mask misses
    (shadows, hallucinated clutter in the goal). With fit_scale False (metric goal depth) only the
    shift is fitted.
    """
    sel = mask & np.isfinite(goal) & np.isfinite(real) & (real > 0)
    g = goal[sel].astype(np.float64)
    r = real[sel].astype(np.float64)
    total = len(g)
    if total < 10:
        raise ValueError("fewer than 10 table pixels with depth on both sides")
    rng = np.random.default_rng(seed)
    if total > max_samples:
        pick = rng.choice(total, max_samples, replace=False)
        g, r = g[pick], r[pick]
    if fit_scale and float(np.ptp(g)) < 1e-6:
        raise ValueError("goal table depth is constant, so scale is not observable")

    def solve(gs: np.ndarray, rs: np.ndarray) -> tuple[float, float]:
        if not fit_scale:
            return 1.0, float(np.median(rs - gs))
        a = np.stack([gs, np.ones_like(gs)], axis=1)
        sol, *_ = np.linalg.lstsq(a, rs, rcond=None)
        return float(sol[0]), float(sol[1])

    if fit_scale:
        i = rng.integers(0, len(g), size=(iterations, 2))
        dg = g[i[:, 0]] - g[i[:, 1]]
        ok = np.abs(dg) > 1e-9
        scales = np.where(ok, (r[i[:, 0]] - r[i[:, 1]]) / np.where(ok, dg, 1.0), 0.0)
        shifts = r[i[:, 0]] - scales * g[i[:, 0]]
        sub = g[:: max(1, len(g) // 4000)], r[:: max(1, len(g) // 4000)]
        counts = np.abs(sub[0][None, :] * scales[:, None] + shifts[:, None] - sub[1][None, :]) < threshold
        counts = np.where(ok, counts.sum(axis=1), -1)
        best = int(np.argmax(counts))
        scale, shift = float(scales[best]), float(shifts[best])
    else:
        scale, shift = solve(g, r)
    inl = np.abs(scale * g + shift - r) < threshold
    for _ in range(3):
        if inl.sum() < 2:
            break
        scale, shift = solve(g[inl], r[inl])
        inl = np.abs(scale * g + shift - r) < threshold
    res = scale * g + shift - r
    rmse = float(np.sqrt(np.mean(res[inl] ** 2))) if inl.any() else float("inf")
    ratio = total / len(g)
    return DepthAlignment(scale, shift, round(float(inl.sum()) * ratio), total, rmse)


@dataclass
class TablePlane:
    """n . p + offset = 0 in the camera frame, n pointing towards the camera (offset > 0)."""

    normal: np.ndarray
    offset: float
    inliers: int

    def height(self, points: np.ndarray) -> np.ndarray:
        """(N,) metres of camera-frame points over the table: the camera's side is positive."""
        return np.asarray(points) @ self.normal + self.offset

    def basis(self) -> tuple[np.ndarray, np.ndarray]:
        """In-plane axes: e1 = camera x projected on the table, e2 = n x e1 (right-handed, z = n)."""
        n = self.normal
        e1 = np.array([1.0, 0.0, 0.0]) - n[0] * n
        if np.linalg.norm(e1) < 1e-6:
            e1 = np.array([0.0, 1.0, 0.0]) - n[1] * n
        e1 /= np.linalg.norm(e1)
        return e1, np.cross(n, e1)

    def table_from_camera_rotation(self) -> np.ndarray:
        """Rows e1, e2, n: camera vectors to table-frame components."""
        e1, e2 = self.basis()
        return np.stack([e1, e2, self.normal])

    def origin(self) -> np.ndarray:
        """The table frame's origin: where the camera's optical axis meets the plane (seen from above or
        obliquely), or the camera's foot on the plane if the axis runs nearly parallel to it."""
        n, d = self.normal, self.offset
        if abs(n[2]) > 0.1:
            return np.array([0.0, 0.0, -d / n[2]])
        return -d * n

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The table frame in the camera frame: its origin and the 3x3 whose columns are its axes."""
        return self.origin(), self.table_from_camera_rotation().T

    def to_table(self, transform: np.ndarray) -> np.ndarray:
        """A camera-frame 4x4 motion in table axes (e1, e2, n): a turn about the normal is a turn about z."""
        rot = self.table_from_camera_rotation()
        out = np.eye(4)
        out[:3, :3] = rot @ transform[:3, :3] @ rot.T
        out[:3, 3] = rot @ transform[:3, 3]
        return out

    def to_camera(self, transform: np.ndarray) -> np.ndarray:
        """The inverse of `to_table`: a table-axes 4x4 motion in the camera frame."""
        rot = self.table_from_camera_rotation()
        out = np.eye(4)
        out[:3, :3] = rot.T @ transform[:3, :3] @ rot
        out[:3, 3] = rot.T @ transform[:3, 3]
        return out


def fit_table_plane(
    points: np.ndarray, distance_threshold: float = 0.004, max_points: int = 30000, seed: int = 0
) -> TablePlane:
    """Dominant plane of table points by Open3D RANSAC, refined by least squares on its inliers."""
    if len(points) < 3:
        raise ValueError("fewer than 3 table points with depth")
    if len(points) > max_points:
        points = points[np.linspace(0, len(points) - 1, max_points).astype(int)]
    o3d.utility.random.seed(seed)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    _, idx = pcd.segment_plane(distance_threshold=distance_threshold, ransac_n=3, num_iterations=300)
    if len(idx) < 3:  # RANSAC found none: the points lie on one line (one row of readings)
        raise ValueError(f"the {len(points)} table points with depth span no plane")
    inl = points[np.asarray(idx, dtype=int)]
    centre = inl.mean(axis=0)
    _, _, vt = np.linalg.svd(inl - centre, full_matrices=False)
    n = vt[2]
    offset = -float(n @ centre)
    if offset < 0:
        n, offset = -n, -offset
    return TablePlane(n, offset, len(inl))


def stand_scale(goal: np.ndarray, real: np.ndarray, plane: TablePlane, top: float, neighbour: float, limit: float,
                agree: float) -> float:
    """The factor along the camera's rays that sets a goal instance's top as high over the table as its real
    one's, `top` (TOP_QUANTILE of their heights; goal points over `neighbour` left out), within 1 +- `limit`.
    It is 1 where the real region is mostly table (its median under half its top) or the two tops are more
    than `agree` times apart: one region then is not on its object (it lies on the table, or takes in a
    taller neighbour) and says nothing of the goal's depth.

    A 6-DoF goal's depth is a model's, aligned to the real depth on the table only: a drawn mug came out
    2 to 3 cm high as a whole, and a point too high on its ray is also too near the camera, so an oblique
    place fell 4 to 5 cm short. An upright object that slides on the table keeps its height; what stands
    far higher than it is a neighbour the region took in (a mug's side in a mouse's).
    """
    h = plane.height(goal)
    h = h[h <= neighbour]
    if not len(h) or not len(real):
        return 1.0
    h_g = float(np.quantile(h, TOP_QUANTILE))
    on_table = np.median(plane.height(real)) < 0.5 * top  # the real region is mostly table
    if min(top, h_g) <= 0 or on_table or max(top, h_g) > agree * min(top, h_g):
        return 1.0
    return float(np.clip((plane.offset - top) / max(plane.offset - h_g, 1e-9), 1 - limit, 1 + limit))


def below(points: np.ndarray, plane: TablePlane, height: float) -> np.ndarray:
    """The points no higher than `height` over the table."""
    return points[plane.height(points) <= height]


def rotation_about(axis: np.ndarray, theta: float) -> np.ndarray:
    """Rotation by theta about `axis`."""
    return Rotation.from_rotvec(np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis) * theta).as_matrix()


def angle_about(rotation: np.ndarray, axis: np.ndarray) -> float:
    """Turn about `axis` of the rotation about it closest to `rotation` (maximises trace agreement).

    For R = Rot(n, t): vee(R - R^T) . n = 2 sin t and trace R - n^T R n = 2 cos t; for any other R the
    same formula gives the angle of the nearest rotation about n in the Frobenius sense.
    """
    r = rotation
    vee = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return math.atan2(float(vee @ axis), float(np.trace(r) - axis @ r @ axis))


@dataclass
class SpatialFit:
    """4x4 camera-frame transform real -> goal, constrained to a turn about the table normal."""

    transform: np.ndarray
    theta: float
    fitness: float
    rmse: float
    score: float
    start: np.ndarray | None = None


def _constrained_refine(
    src: np.ndarray, dst: np.ndarray, t: np.ndarray, plane: TablePlane, max_corr: float, iterations: int = 20,
    turn: bool = True,
) -> np.ndarray:
    """ICP whose motion is a turn about the normal plus an in-plane shift, solved in table coordinates.

    `turn=False` keeps the start's turn and solves the shift alone (round objects).
    """
    rot = plane.table_from_camera_rotation()
    s_tab, d_tab = src @ rot.T, dst @ rot.T
    t_tab = plane.to_table(t)
    tree = cKDTree(d_tab)
    for _ in range(iterations):
        moved = s_tab @ t_tab[:3, :3].T + t_tab[:3, 3]
        dist, idx = tree.query(moved)
        keep = dist < max_corr
        if keep.sum() < 6:
            break
        if turn:
            r2, t2 = rigid_fit_2d(s_tab[keep, :2], d_tab[idx[keep], :2])
        else:
            r2 = t_tab[:2, :2]
            t2 = (d_tab[idx[keep], :2] - s_tab[keep, :2] @ r2.T).mean(axis=0)
        tz = t_tab[2, 3]  # the normal offset stays that of the tops: sides differ between views
        new = np.eye(4)
        new[:2, :2], new[:2, 3], new[2, 3] = r2, t2, tz
        change = np.abs(new - t_tab).max()
        t_tab = new
        if change < 1e-7:
            break
    return plane.to_camera(t_tab)


def _cloud(points: np.ndarray, voxel: float) -> o3d.geometry.PointCloud:
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    return pcd.voxel_down_sample(voxel) if voxel > 0 else pcd


MAX_FOOTPRINT_SIDE = 2048  # cells; a wider cloud gets coarser cells, never a raster of gigabytes


def _footprints(clouds: list[np.ndarray], plane: TablePlane, cell: float) -> tuple[list[np.ndarray], np.ndarray, float]:
    """Rasterise clouds seen from above (projected on the table plane) onto one shared grid.

    Seen from above, an upright object's top face and sides fall on its footprint whatever the
    camera's view, so footprints compare across views where raw visible surfaces do not. Returns
    the masks, the grid's origin and its cell (coarser than asked if the clouds span more than
    MAX_FOOTPRINT_SIDE cells).
    """
    e1, e2 = plane.basis()
    flat = [np.stack([c @ e1, c @ e2], axis=1) for c in clouds]
    every = np.concatenate([f for f in flat if len(f)])
    span = float(np.ptp(every, axis=0).max()) + 2 * (4 * cell + 0.02)
    cell = max(cell, span / MAX_FOOTPRINT_SIDE)
    pad = 4 * cell + 0.02
    lo = every.min(axis=0) - pad
    size = np.ceil((every.max(axis=0) + pad - lo) / cell).astype(int) + 1
    masks = []
    kernel = np.ones((3, 3), np.uint8)
    for f in flat:
        m = np.zeros((size[1], size[0]), np.uint8)
        if len(f):
            idx = np.rint((f - lo) / cell).astype(int)
            m[idx[:, 1], idx[:, 0]] = 1
            m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, kernel)
        masks.append(m.astype(bool))
    return masks, lo, cell


def _cast_on_top(mask: np.ndarray, k: Intrinsics, plane: TablePlane, height: float, spacing: float,
                 origin: tuple[int, int]) -> np.ndarray:
    """Points where the rays through `mask` pixels (sub-sampled to about `spacing`) meet the plane `height`
    above the table."""
    vv, uu = np.nonzero(mask)
    if not len(vv):
        return np.empty((0, 3))
    z = -(plane.offset - height) / max(float(np.abs(plane.normal[2])), 1e-6)
    steps = int(np.clip(np.ceil(abs(z) / min(k.fx, k.fy) / spacing), 1, 8))
    sub = (np.arange(steps) + 0.5) / steps - 0.5
    du, dv = (a.ravel() for a in np.meshgrid(sub, sub))
    u = ((uu + origin[1])[:, None] + du[None, :]).ravel().astype(np.float64)
    v = ((vv + origin[0])[:, None] + dv[None, :]).ravel().astype(np.float64)
    return ray_plane(u, v, k, plane.normal, plane.offset - height)


TABLE_CLEARANCE = 0.003  # m: lifted points lower than this (or a quarter of the top) above the table are table
GROUND_DROP = 0.03  # m below the table plane that a view still counts as the table (or an object on it)
CAST_GAPS_PX = 6  # a rim pixel cast onto a top stands over readings, or over a gap in them this wide at most


def grounded(points: np.ndarray, depth: np.ndarray, k: Intrinsics, plane: TablePlane,
             drop: float = GROUND_DROP, gaps_px: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per point: whether the foot of it on the table plane falls in the view (`inside`), has a depth reading
    there (`read`), and whether that shows the table or an object on it (`held`: no lower than `drop` under
    the plane). With `gaps_px`, a foot in a gap of the readings up to about that wide (a sensor's dead spot,
    an edge it drops) counts as held: the void past the table's edge is wider."""
    base = points - np.outer(plane.height(points), plane.normal)
    ahead = base[:, 2] > 0
    u, v = project(np.where(ahead[:, None], base, 1.0), k)
    h, w = depth.shape
    ui, vi = np.rint(u).astype(int), np.rint(v).astype(int)
    inside = ahead & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    z = np.zeros(len(points))
    z[inside] = depth[vi[inside], ui[inside]]
    seen = backproject(ui.astype(np.float64), vi.astype(np.float64), z, k)
    read = inside & (z > 0)
    held = read & (plane.height(seen) >= -drop)
    gap = inside & ~read
    if gaps_px > 0 and gap.any():
        pad = 2 * gaps_px
        v0, v1 = max(int(vi[gap].min()) - pad, 0), min(int(vi[gap].max()) + pad + 1, h)
        u0, u1 = max(int(ui[gap].min()) - pad, 0), min(int(ui[gap].max()) + pad + 1, w)
        window = (depth[v0:v1, u0:u1] > 0).astype(np.uint8)
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * gaps_px + 1, 2 * gaps_px + 1))
        closed = cv2.morphologyEx(window, cv2.MORPH_CLOSE, kernel, borderType=cv2.BORDER_REPLICATE).astype(bool)
        held[gap] = closed[vi[gap] - v0, ui[gap] - u0]
    return inside, read, held


def _dropped_at_top(inst: Instance, depth: np.ndarray, heights: np.ndarray, top: float) -> np.ndarray:
    """Region pixels without depth whose nearest reading is on the object's upper half: the rim of its top.

    A region bleeds onto the table around the object, and the sensor drops table pixels too; cast onto the
    top's plane those would land beyond the object and drag the footprint's centre away from the camera.
    """
    win = _window(inst.mask, depth, inst.origin)
    valid = inst.mask & np.isfinite(win) & (win > 0)
    dropped = inst.mask & ~valid
    if not dropped.any() or not valid.any():
        return dropped & valid.any()
    high = np.zeros(valid.shape, bool)
    high[valid] = heights > 0.5 * top  # of lift_mask's points, in np.nonzero order
    # each pixel's nearest reading: zeros of the input are labelled one by one in raster order
    _, labels = cv2.distanceTransformWithLabels((~valid).astype(np.uint8), cv2.DIST_L2, 5,
                                                labelType=cv2.DIST_LABEL_PIXEL)
    nearest_high = np.concatenate([[False], high[valid]])
    return dropped & nearest_high[labels]


def footprint(
    inst: Instance, depth: np.ndarray, k: Intrinsics, plane: TablePlane, cell: float = 0.0015, min_points: int = 30,
    fill: bool = False,
) -> Footprint | None:
    """The instance's metric top view: region and core lifted through `depth`, rasterised on the table plane.

    An oblique camera sees near objects larger than far ones and squashes them along its tilt; on the
    table plane an upright object's visible top and sides fall on its footprint from any view, so areas,
    lengths and moments of footprints compare in metres. `depth` must be metric and in the frame of
    `plane` (for the goal: its depth aligned to the real one on the table). None with under `min_points`
    depth readings.

    `fill` (for the pick) casts region pixels without depth onto the plane of the object's top and keeps
    those on the far side of the footprint's centre (from the camera's foot), then fills the raster's
    holes. Sensors drop depth where it steps, which for an upright object seen from above is the rim of
    its top away from the camera: without them the footprint shrinks towards the camera and its centre
    moves by a centimetre. A dropped pixel of a side, cast so, lands towards the camera, inside the
    footprint or off it on the near side, so only the far side's are kept. The pick's footprint also
    leaves out what is the table, not the object: region points at table level, and points interpolated
    across the step from the object's edge down to the table.
    """
    pts = lift_mask(inst.mask, depth, k, inst.origin)
    if len(pts) < min_points:
        return None
    heights = plane.height(pts)
    top = float(np.quantile(heights, 0.95))
    # For the pick, neighbours a step of half the object's height apart are its edge and the table, not one
    # surface: points between them would be a side that is not there. Under 1 cm a step is taken as one
    # surface whatever the object (an oblique plate's far half steps by more than half its 12 mm).
    jump = min(0.05, max(0.5 * top, 0.01)) if fill else 0.05
    dense = lift_mask_dense(inst.mask, depth, k, cell, max_jump=jump, origin=inst.origin)
    core = (lift_mask_dense(inst.core_mask, depth, k, cell, origin=inst.origin) if inst.core_mask.any()
            else np.empty((0, 3)))
    cast = np.empty((0, 3))
    if fill:
        # The region bleeds onto the table around the object: seen off-axis, those table points land beyond
        # the object's edge on its far side (by the parallax of its height), and filling between them and
        # the object pulls the centre away from the camera (1.7 cm for an orange at 848x480).
        above = plane.height(dense) > max(TABLE_CLEARANCE, 0.25 * top)
        if int(above.sum()) >= min_points:
            dense = dense[above]
        cast = _cast_on_top(_dropped_at_top(inst, depth, heights, top), k, plane, top, cell, inst.origin)
        e1, e2 = plane.basis()
        flat = np.stack([dense @ e1, dense @ e2], axis=1)
        centre = flat.mean(axis=0)  # the camera's foot is the plane's in-plane origin: the camera is at 0
        away = centre / max(float(np.linalg.norm(centre)), 1e-9)
        cast = cast[(np.stack([cast @ e1, cast @ e2], axis=1) - centre) @ away > 0]
        # An object at the table's far edge has the void behind it in its region: no depth there either,
        # but nothing under it to be a rim of.
        cast = cast[grounded(cast, depth, k, plane, gaps_px=CAST_GAPS_PX)[2]]
    (m_region, m_core, m_cast), lo, cell = _footprints([dense, core, cast], plane, cell)
    if fill:  # sparse lifted points (far pixels cover more table) leave holes, more on the far side
        m_region = ndimage.binary_fill_holes(m_region | m_cast)
    shape = describe(inst.word, inst.index, m_region, m_core & m_region)
    return Footprint(shape, cell, top, lo)


def top_centre(fp: Footprint, plane: TablePlane, at: np.ndarray | None = None) -> np.ndarray:
    """Camera-frame point above the footprint's centre (or in-plane point `at`) at the object's top:
    where a top-down grasp closes."""
    e1, e2 = plane.basis()
    c = fp.centre if at is None else at
    return c[0] * e1 + c[1] * e2 + (fp.height - plane.offset) * plane.normal


def footprint_cells(fp: Footprint) -> np.ndarray:
    """The footprint's raster cells as (e1, e2) points on the table plane, metres."""
    rows, cols = np.nonzero(fp.shape.mask)
    r0, c0 = fp.shape.origin
    return fp.origin + np.stack([cols + c0, rows + r0], axis=1) * fp.cell


def cut_by_region(inst: Instance, depth: np.ndarray, k: Intrinsics, plane: TablePlane, ring_px: int = 2,
                  share: float = 0.2) -> bool:
    """Whether the surface under the instance's region goes on past its edge: more than `share` of the
    readings in a ring `ring_px` wide around it stand above the table. The footprint of a region that cuts
    its object so is a part of the object (a lens of a plate), no shape of it."""
    (v0, u0), (h, w) = inst.origin, inst.mask.shape
    top, left = max(v0 - ring_px, 0), max(u0 - ring_px, 0)
    bottom, right = min(v0 + h + ring_px, depth.shape[0]), min(u0 + w + ring_px, depth.shape[1])
    win = np.zeros((bottom - top, right - left), np.uint8)
    win[v0 - top:v0 - top + h, u0 - left:u0 - left + w] = inst.mask
    ring = cv2.dilate(win, np.ones((2 * ring_px + 1,) * 2, np.uint8)).astype(bool) & ~win.astype(bool)
    pts = lift_mask(ring, depth, k, (top, left))
    return bool(len(pts)) and float(np.mean(plane.height(pts) > TABLE_CLEARANCE)) > share


def clear_point(fp: Footprint, others: list[np.ndarray], clearance: float) -> np.ndarray:
    """Where on the footprint a top-down gripper closes without reaching another object: its centre when
    every other object's footprint cell (`others`, (e1, e2) points) is `clearance` or more away, else the
    footprint point nearest the centre that is, among those at least half as deep inside the footprint as
    the deepest (a pen lying against a book is picked by its free end, not next to the book). With no such
    point, the one farthest from the others."""
    own = fp.shape.mask
    r0, c0 = fp.shape.origin
    pad = math.ceil(clearance / fp.cell) + 1
    lo = fp.origin + (np.array([c0, r0]) - pad) * fp.cell  # (e1, e2) of the padded box's cell (0, 0)
    size = (own.shape[0] + 2 * pad, own.shape[1] + 2 * pad)
    inside = np.zeros(size, bool)
    inside[pad:pad + own.shape[0], pad:pad + own.shape[1]] = own
    taken = np.zeros(size, bool)
    for pts in others:
        if len(pts):
            idx = np.rint((pts - lo) / fp.cell).astype(int)
            keep = (idx[:, 0] >= 0) & (idx[:, 0] < size[1]) & (idx[:, 1] >= 0) & (idx[:, 1] < size[0])
            u, v = idx[keep, 0], idx[keep, 1]
            if inside[v, u].sum() > 0.5 * len(pts):
                continue  # mostly this footprint: the same object read twice (the plan's shared_pick)
            taken[v, u] = True
    if not taken.any():
        return fp.centre
    room = ndimage.distance_transform_edt(~taken) * fp.cell
    u, v = np.rint((fp.centre - lo) / fp.cell).astype(int)
    if 0 <= v < size[0] and 0 <= u < size[1] and room[v, u] >= clearance:
        return fp.centre
    depth = ndimage.distance_transform_edt(inside)
    ok = inside & (room >= clearance)
    if ok.any():
        ok &= depth >= 0.5 * depth[ok].max()
        vs, us = np.nonzero(ok)
        i = int(np.argmin(np.hypot(us - u, vs - v)))
    else:
        vs, us = np.nonzero(inside)
        i = int(np.argmax(room[vs, us]))
    return lo + np.array([us[i], vs[i]]) * fp.cell


def footprint_axis(fp: Footprint, plane: TablePlane) -> np.ndarray:
    """Camera-frame direction of the footprint's principal axis (defined up to a half turn)."""
    e1, e2 = plane.basis()
    return math.cos(fp.shape.angle) * e1 + math.sin(fp.shape.angle) * e2


def register(
    real: np.ndarray,
    goal: np.ndarray,
    plane: TablePlane,
    *,
    real_core: np.ndarray | None = None,
    goal_core: np.ndarray | None = None,
    real_footprint: np.ndarray | None = None,
    goal_footprint: np.ndarray | None = None,
    voxel: float = 0.002,
    max_corr: float | None = None,
    iterations: int = 60,
    cell: float | None = None,
    twin_share: float = 0.0,
    symmetry: int = 1,
) -> SpatialFit:
    """Real -> goal cloud transform, a turn about the table normal plus a translation.

    1. Start: both clouds (cores, and the densified `*_footprint` clouds if given) are seen from
       above as footprints on the table plane; the planar fit (centroid + principal axis, its
       180-degree twin, outline ICP, best residual) gives the turn and shift, the tops' heights the
       offset along the normal.
    2. Open3D point-to-point ICP refines that start in 3-D; its rotation is projected onto a turn
       about the normal (objects stay upright) and refined under that constraint. A round pair
       (`symmetry` 0: `fit_planar` read no turn) gets the shift refined alone.
    3. The refinement is kept only if it does not worsen the footprint agreement: visible surfaces
       differ between views (other sides show), so 3-D residuals alone can prefer a wrong pose.
    """
    src_pcd, dst_pcd = _cloud(real, voxel), _cloud(goal, voxel)
    src, dst = np.asarray(src_pcd.points), np.asarray(dst_pcd.points)
    n = plane.normal
    extent = float(np.linalg.norm(np.ptp(real, axis=0)))
    corr = max_corr if max_corr is not None else float(np.clip(0.2 * extent, 0.008, 0.03))
    if cell is None:
        cell = float(np.clip(extent / 100.0, 1e-3, 3e-3))
    cores = [
        real_core if real_core is not None else np.empty((0, 3)),
        goal_core if goal_core is not None else np.empty((0, 3)),
    ]
    fr = real if real_footprint is None else real_footprint
    fg = goal if goal_footprint is None else goal_footprint
    (m_r, m_g, c_r, c_g), lo, cell = _footprints([fr, fg, *cores], plane, cell)
    fit2 = fit_planar(describe("real", 0, m_r, c_r), describe("goal", 0, m_g, c_g), twin_share=twin_share,
                      symmetry=symmetry)
    r2 = fit2.rotation
    t2 = lo + fit2.translation * cell - r2 @ lo
    heights_r, heights_g = real @ n, goal @ n
    init_tab = np.eye(4)
    init_tab[:2, :2], init_tab[:2, 3] = r2, t2
    # Tops are visible from any view, unlike sides: their heights give the offset along the normal.
    init_tab[2, 3] = float(np.quantile(heights_g, TOP_QUANTILE) - np.quantile(heights_r, TOP_QUANTILE))
    init = plane.to_camera(init_tab)

    if fit2.turn_observed:
        method = o3d.pipelines.registration.TransformationEstimationPointToPoint()
        criteria = o3d.pipelines.registration.ICPConvergenceCriteria(1e-7, 1e-7, iterations)
        res = o3d.pipelines.registration.registration_icp(src_pcd, dst_pcd, corr, init, method, criteria)
        t = np.asarray(res.transformation).copy()
        cs = src.mean(axis=0)
        r_c = rotation_about(n, angle_about(t[:3, :3], n))
        t[:3, 3] = t[:3, :3] @ cs + t[:3, 3] - r_c @ cs
        t[:3, :3] = r_c
        t = _constrained_refine(src, dst, t, plane, corr)
    else:  # round footprints: 3-D ICP would pick a turn from noise, so only the shift is refined
        t = _constrained_refine(src, dst, init, plane, corr, turn=False)

    e1, e2 = plane.basis()
    src2, dst2 = np.stack([src @ e1, src @ e2], 1), np.stack([dst @ e1, dst @ e2], 1)

    def footprint_score(tr: np.ndarray) -> float:
        """How well the footprints agree under the planar part of `tr`."""
        tt = plane.to_table(tr)
        return chamfer(src2 @ tt[:2, :2].T + tt[:2, 3], dst2, corr)

    s_init = footprint_score(init)
    s_icp = footprint_score(t)
    best = t if s_icp <= s_init + 0.1 * cell else init
    score = min(s_icp, s_init) if best is t else s_init
    ev = o3d.pipelines.registration.evaluate_registration(src_pcd, dst_pcd, corr, best)
    return SpatialFit(best, angle_about(best[:3, :3], n), float(ev.fitness), float(ev.inlier_rmse), score, init)
