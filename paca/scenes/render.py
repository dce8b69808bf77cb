"""Per-pixel ray casting against boxes, upright cylinders and the table plane, in numpy.

Each primitive is intersected only with the rays inside its projected bounding box, which keeps a
512x512 scene well under the time budget on two cores.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from paca.scenes.camera import Camera
from paca.scenes.objects import Primitive, SceneObject

TABLE_ID = -1
BACKGROUND_ID = -2
TABLE_COLOUR = np.array([150.0, 110.0, 70.0])
BACKGROUND_COLOUR = np.array([40.0, 42.0, 48.0])
LIGHT = np.array([0.3, -0.4, 1.0]) / np.linalg.norm([0.3, -0.4, 1.0])
AMBIENT, DIFFUSE = 0.6, 0.4  # shade = AMBIENT + DIFFUSE * max(n . LIGHT, 0)


@dataclass
class Render:
    """Raw render: colour, clean depth (0 = no surface), and per-pixel object index (or table/background)."""

    rgb: np.ndarray
    depth: np.ndarray
    ids: np.ndarray


def camera_rays(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Ray origin and per-pixel directions in the table frame, scaled so that t equals camera depth."""
    u = np.arange(camera.width, dtype=np.float64)
    v = np.arange(camera.height, dtype=np.float64)
    uu, vv = np.meshgrid(u, v)
    d_cam = np.stack([(uu - camera.cx) / camera.fx, (vv - camera.cy) / camera.fy, np.ones_like(uu)], axis=-1)
    rot = camera.table_from_camera[:3, :3]
    return camera.position, d_cam @ rot.T


def _pixel_box(camera: Camera, corners_table: np.ndarray) -> tuple[int, int, int, int] | None:
    proj = camera.project(corners_table)
    if np.any(proj[:, 2] <= 1e-6):
        return 0, camera.height, 0, camera.width
    u0 = max(int(np.floor(proj[:, 0].min())) - 1, 0)
    u1 = min(int(np.ceil(proj[:, 0].max())) + 2, camera.width)
    v0 = max(int(np.floor(proj[:, 1].min())) - 1, 0)
    v1 = min(int(np.ceil(proj[:, 1].max())) + 2, camera.height)
    if u0 >= u1 or v0 >= v1:
        return None
    return v0, v1, u0, u1


def _intersect_box(o: np.ndarray, d: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Slab test in the box frame; returns t (inf where missed) and the local normal."""
    safe = np.where(np.abs(d) < 1e-12, 1e-12, d)
    t1 = (-half - o) / safe
    t2 = (half - o) / safe
    tmin = np.minimum(t1, t2)
    tmax = np.maximum(t1, t2)
    tnear = tmin.max(axis=-1)
    tfar = tmax.min(axis=-1)
    hit = (tnear <= tfar) & (tnear > 0)
    t = np.where(hit, tnear, np.inf)
    axis = tmin.argmax(axis=-1)
    normal = np.zeros_like(d)
    sign = -np.sign(np.take_along_axis(d, axis[..., None], axis=-1))[..., 0]
    np.put_along_axis(normal, axis[..., None], sign[..., None], axis=-1)
    return t, normal


def _intersect_cylinder(o: np.ndarray, d: np.ndarray, radius: float, half_h: float):
    """Upright cylinder centred at the origin: side surface and both caps."""
    a = d[..., 0] ** 2 + d[..., 1] ** 2
    b = 2.0 * (o[..., 0] * d[..., 0] + o[..., 1] * d[..., 1])
    c = o[..., 0] ** 2 + o[..., 1] ** 2 - radius**2
    disc = b * b - 4.0 * a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * np.maximum(a, 1e-18))
    z_side = o[..., 2] + t_side * d[..., 2]
    side_ok = (disc >= 0) & (a > 1e-18) & (t_side > 0) & (np.abs(z_side) <= half_h)
    t_side = np.where(side_ok, t_side, np.inf)
    dz = np.where(np.abs(d[..., 2]) < 1e-12, 1e-12, d[..., 2])
    t_cap = np.full(a.shape, np.inf)
    cap_sign = np.zeros(a.shape)
    for zc, sgn in ((half_h, 1.0), (-half_h, -1.0)):
        tc = (zc - o[..., 2]) / dz
        px = o[..., 0] + tc * d[..., 0]
        py = o[..., 1] + tc * d[..., 1]
        ok = (tc > 0) & (px * px + py * py <= radius**2) & (tc < t_cap)
        t_cap = np.where(ok, tc, t_cap)
        cap_sign = np.where(ok, sgn, cap_sign)
    use_side = t_side < t_cap
    t = np.where(use_side, t_side, t_cap)
    p = o + t_side[..., None] * d
    normal = np.zeros_like(d)
    normal[..., 0] = np.where(use_side, p[..., 0] / radius, 0.0)
    normal[..., 1] = np.where(use_side, p[..., 1] / radius, 0.0)
    normal[..., 2] = np.where(use_side, 0.0, cap_sign)
    return t, normal


def _primitive_hit(prim: Primitive, pose: np.ndarray, origin: np.ndarray, dirs: np.ndarray):
    """t and table-frame normal of rays `dirs` (..., 3) from `origin` against one primitive."""
    c, s = np.cos(prim.yaw), np.sin(prim.yaw)
    local_rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    rot = pose[:3, :3] @ local_rot
    centre = pose[:3, :3] @ np.asarray(prim.centre) + pose[:3, 3]
    o = rot.T @ (origin - centre)
    d = dirs @ rot
    if prim.shape == "box":
        t, n = _intersect_box(np.broadcast_to(o, d.shape), d, np.asarray(prim.size) / 2.0)
    elif prim.shape == "cylinder":
        t, n = _intersect_cylinder(np.broadcast_to(o, d.shape), d, prim.size[0], prim.size[2] / 2.0)
    else:
        raise ValueError(f"unknown primitive shape {prim.shape!r}")
    return t, n @ rot.T


def table_texture(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Wood-like grain: smooth stripes along table x, so the table is textured but never object-coloured."""
    grain = 0.06 * np.sin(2 * np.pi * (y * 9.0 + 0.15 * np.sin(2 * np.pi * x * 2.0))) + 0.03 * np.sin(
        2 * np.pi * y * 41.0
    )
    return (1.0 + grain)[..., None] * TABLE_COLOUR


def render(camera: Camera, objects: list[SceneObject], table_size: tuple[float, float] = (1.6, 1.6)) -> Render:
    """Colour, z-buffered depth and object-index image of the objects on a finite table."""
    origin, dirs = camera_rays(camera)
    h, w = camera.height, camera.width
    depth = np.full((h, w), np.inf)
    ids = np.full((h, w), BACKGROUND_ID, dtype=np.int32)
    normals = np.zeros((h, w, 3))
    colours = np.zeros((h, w, 3))

    dz = dirs[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_table = np.where(dz < -1e-12, -origin[2] / dz, np.inf)
    px = origin[0] + t_table * dirs[..., 0]
    py = origin[1] + t_table * dirs[..., 1]
    on_table = np.isfinite(t_table) & (np.abs(px) <= table_size[0] / 2) & (np.abs(py) <= table_size[1] / 2)
    depth[on_table] = t_table[on_table]
    ids[on_table] = TABLE_ID
    normals[on_table] = (0.0, 0.0, 1.0)
    colours[on_table] = table_texture(px[on_table], py[on_table])

    for index, obj in enumerate(objects):
        pose = obj.table_from_object
        for prim in obj.primitives:
            corners = prim.corners() @ pose[:3, :3].T + pose[:3, 3]
            box = _pixel_box(camera, corners)
            if box is None:
                continue
            v0, v1, u0, u1 = box
            t, n = _primitive_hit(prim, pose, origin, dirs[v0:v1, u0:u1])
            sub = depth[v0:v1, u0:u1]
            closer = t < sub
            if not closer.any():
                continue
            sub[closer] = t[closer]
            ids[v0:v1, u0:u1][closer] = index
            normals[v0:v1, u0:u1][closer] = n[closer]
            colours[v0:v1, u0:u1][closer] = prim.colour

    shade = AMBIENT + DIFFUSE * np.clip(normals @ LIGHT, 0.0, 1.0)
    rgb = colours * shade[..., None]
    rgb[ids == BACKGROUND_ID] = BACKGROUND_COLOUR
    depth[~np.isfinite(depth)] = 0.0
    return Render(np.clip(np.rint(rgb), 0, 255).astype(np.uint8), depth.astype(np.float32), ids)
