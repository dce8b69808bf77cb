"""Grasp frames and quaternions for pick and place poses."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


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
