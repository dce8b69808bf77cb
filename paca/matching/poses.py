"""Grasp frames, quaternions and table-frame moves for pick and place poses."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from paca.matching.spatial import angle_about, rotation_about

# A pixel plan's table frame: x right, y up the image, z towards the camera (the top-down view's), so
# pixel deltas are right-handed like metric ones; image points are [u, v, 0] with normal [0, 0, -1].
PIXEL_TABLE = np.diag([1.0, -1.0, -1.0])
PIXEL_NORMAL = np.array([0.0, 0.0, -1.0])


def quaternion_from_matrix(rotation: np.ndarray) -> np.ndarray:
    """[qx, qy, qz, qw] of a rotation matrix, qw >= 0 (one of the two quaternions of every rotation)."""
    return Rotation.from_matrix(np.asarray(rotation, dtype=np.float64)).as_quat(canonical=True)


def grasp_frame(normal: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Top-down grasp frame in the camera frame: z into the table (-normal), x along the object's axis.

    A vacuum gripper approaches along -normal; x carries the object's in-plane orientation, so the
    place orientation is this frame turned by the match's rotation about the normal.
    """
    z = -np.asarray(normal, dtype=np.float64)
    z /= np.linalg.norm(z)
    x = np.asarray(axis, dtype=np.float64) - (np.asarray(axis) @ z) * z
    if np.linalg.norm(x) < 1e-9:
        x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def table_delta(transform: np.ndarray, pick: np.ndarray, place: np.ndarray, normal: np.ndarray,
                rot_table: np.ndarray) -> dict[str, float]:
    """The pick point's move in the table frame (`rot_table`: table from camera) and the turn about `normal`."""
    d = np.asarray(rot_table) @ (np.asarray(place, dtype=np.float64) - pick)
    theta = angle_about(transform[:3, :3], normal)
    return {"x": float(d[0]), "y": float(d[1]), "z": float(d[2]), "theta": float(theta)}


def turn_and_shift(pick: np.ndarray, place: np.ndarray, theta: float, normal: np.ndarray) -> np.ndarray:
    """The 4x4 that turns by `theta` about `normal` through `pick` and takes `pick` to `place`."""
    out = np.eye(4)
    out[:3, :3] = rotation_about(normal, theta)
    out[:3, 3] = np.asarray(place, dtype=np.float64) - out[:3, :3] @ pick
    return out
