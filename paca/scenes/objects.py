"""Object kinds built from boxes and vertical cylinders, with one known colour per kind."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np


@dataclass(frozen=True)
class Primitive:
    """A box or an upright cylinder in the object frame (z up, base on the table at z = 0).

    Box: `centre` is its centre, `size` its full extents (sx, sy, sz), `yaw` its turn about z.
    Cylinder: `centre` is its axis point at mid height, `size` = (radius, radius, height).
    Only these two shapes are needed: a ray cast against them is analytic and fast.
    """

    shape: str
    centre: tuple[float, float, float]
    size: tuple[float, float, float]
    colour: tuple[int, int, int]
    yaw: float = 0.0

    def corners(self) -> np.ndarray:
        """Eight corners of the primitive's bounding box in the object frame, shape (8, 3)."""
        sx, sy, sz = self.size
        if self.shape == "cylinder":
            sx = sy = 2.0 * self.size[0]
            sz = self.size[2]
        signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=np.float64)
        local = signs * np.array([sx, sy, sz]) / 2.0
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return local @ rot.T + np.asarray(self.centre)

    def holds(self, x: float, y: float, reach: float = 0.0) -> bool:
        """Whether object-frame point (x, y) is on this primitive's footprint, or within `reach` of it."""
        dx, dy = x - self.centre[0], y - self.centre[1]
        if self.shape == "cylinder":
            return math.hypot(dx, dy) <= self.size[0] + reach
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        along, across = c * dx + s * dy, -s * dx + c * dy
        return abs(along) <= self.size[0] / 2 + reach and abs(across) <= self.size[1] / 2 + reach


@dataclass
class SceneObject:
    """One object instance standing on the table at planar pose (x, y, theta) in the table frame."""

    word: str
    instance: int
    x: float
    y: float
    theta: float
    primitives: tuple[Primitive, ...]
    colour: tuple[int, int, int]
    symmetric: bool = False  # round: every turn about z looks the same (a box that repeats after half a turn is not)
    extra: dict = field(default_factory=dict)

    @property
    def table_from_object(self) -> np.ndarray:
        """4x4 pose of the object frame in the table frame."""
        return planar_matrix(self.x, self.y, self.theta)

    @property
    def radius(self) -> float:
        """Footprint radius about the object origin, used to keep objects apart."""
        return _outline(self.primitives)[1]

    def footprint_corners(self) -> np.ndarray:
        """Its primitives' footprint corners on the table, (N, 2) table-frame metres."""
        pts = _outline(self.primitives)[0][:, :2]
        c, s = math.cos(self.theta), math.sin(self.theta)
        return pts @ np.array([[c, s], [-s, c]]) + [self.x, self.y]

    def holds(self, x: float, y: float, reach: float = 0.0) -> bool:
        """Whether table point (x, y) is on its footprint (or within `reach` of it): where a gripper takes it."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        dx, dy = x - self.x, y - self.y
        return any(p.holds(c * dx + s * dy, -s * dx + c * dy, reach) for p in self.primitives)

    @property
    def top(self) -> float:
        """Height of the highest point."""
        return float(max(p.centre[2] + p.size[2] / 2.0 for p in self.primitives))

    def moved(self, x: float, y: float, theta: float) -> SceneObject:
        """A copy at another planar pose; shape and colour are kept."""
        return SceneObject(
            self.word,
            self.instance,
            x,
            y,
            theta,
            self.primitives,
            self.colour,
            self.symmetric,
            dict(self.extra),
        )


@lru_cache(maxsize=4096)
def _outline(primitives: tuple[Primitive, ...]) -> tuple[np.ndarray, float]:
    """The primitives' corners in the object frame (read-only) and the footprint radius about its origin.

    A random layout tries thousands of poses of one shape (`moved` keeps its primitives), and each try
    asked for both afresh: a crowded dining table spent seconds on them.
    """
    pts = np.concatenate([p.corners() for p in primitives])
    pts.setflags(write=False)
    return pts, float(np.max(np.hypot(pts[:, 0], pts[:, 1])))


def planar_matrix(x: float, y: float, theta: float) -> np.ndarray:
    """4x4 rotation about table z by theta followed by translation (x, y, 0)."""
    c, s = math.cos(theta), math.sin(theta)
    out = np.eye(4)
    out[:2, :2] = [[c, -s], [s, c]]
    out[0, 3], out[1, 3] = x, y
    return out


# One colour per kind, all far from the table's wood colour and from each other.
COLOURS: dict[str, tuple[int, int, int]] = {
    "plate": (235, 235, 240),
    "fork": (150, 160, 175),
    "knife": (110, 115, 135),
    "spoon": (190, 195, 215),
    "cup": (40, 110, 200),
    "bowl": (210, 80, 60),
    "apple": (200, 25, 35),
    "orange": (250, 140, 20),
    "banana": (245, 220, 50),
    "lemon": (230, 240, 90),
    "book": (30, 140, 80),
    "pen": (25, 25, 30),
    "mug": (150, 40, 160),
    "stapler": (60, 60, 65),
    "keyboard": (45, 45, 55),
    "mouse": (200, 200, 205),
}

SETS: dict[str, tuple[str, ...]] = {
    "dining": ("plate", "fork", "knife", "spoon", "cup"),
    "fruit": ("apple", "apple", "orange", "banana", "plate"),
    "office": ("book", "pen", "mug", "stapler"),
}


def _box(centre: tuple[float, float, float], size: tuple[float, float, float], colour, yaw: float = 0.0):
    return Primitive("box", centre, size, colour, yaw)


def _cyl(xy: tuple[float, float], radius: float, height: float, colour, z0: float = 0.0):
    return Primitive("cylinder", (xy[0], xy[1], z0 + height / 2.0), (radius, radius, height), colour)


def _shade(colour: tuple[int, int, int], factor: float) -> tuple[int, int, int]:
    return tuple(int(min(255, max(0, round(c * factor)))) for c in colour)  # type: ignore[return-value]


def _plate(c, j):
    r = 0.095 * j
    return (_cyl((0, 0), r, 0.012, c), _cyl((0, 0), 0.62 * r, 0.013, _shade(c, 0.93))), True


def _fork(c, j):
    return (
        _box((0.0, 0.0, 0.005), (0.13 * j, 0.012, 0.01), c),
        _box((0.085 * j, 0.0, 0.005), (0.05 * j, 0.028, 0.01), c),
    ), False


def _knife(c, j):
    return (
        _box((-0.035 * j, 0.0, 0.006), (0.09 * j, 0.014, 0.012), _shade(c, 0.8)),
        _box((0.055 * j, 0.0, 0.004), (0.09 * j, 0.02, 0.008), c),
    ), False


def _spoon(c, j):
    return (
        _box((-0.02 * j, 0.0, 0.005), (0.12 * j, 0.012, 0.01), c),
        _cyl((0.06 * j, 0.0), 0.022 * j, 0.012, c),
    ), False


def _round(radius: float, height: float):
    def build(c, j):
        return (_cyl((0, 0), radius * j, height * j, c),), True

    return build


def _banana(c, j):
    parts = []
    for k, ang in enumerate((-0.5, 0.0, 0.5)):
        x = 0.055 * j * math.sin(ang)
        y = 0.055 * j * (1 - math.cos(ang)) - 0.01
        parts.append(_box((x, y, 0.015), (0.06 * j, 0.03 * j, 0.03), _shade(c, 1.0 - 0.05 * k), yaw=ang))
    return tuple(parts), False


def _mug(c, j):
    return (_cyl((0, 0), 0.04 * j, 0.09, c), _box((0.05 * j, 0.0, 0.045), (0.025, 0.012, 0.06), c)), False


def _cup(c, j):
    return (_cyl((0, 0), 0.037 * j, 0.08, c), _cyl((0, 0), 0.03 * j, 0.081, _shade(c, 0.6))), True


def _bowl(c, j):
    return (_cyl((0, 0), 0.07 * j, 0.06, c), _cyl((0, 0), 0.055 * j, 0.061, _shade(c, 0.75))), True


def _book(c, j):
    return (
        _box((0, 0, 0.015), (0.2 * j, 0.14 * j, 0.03), c),
        _box((-0.095 * j, 0, 0.0155), (0.012, 0.14 * j, 0.031), _shade(c, 0.7)),
    ), False


def _pen(c, j):
    return (
        _box((0, 0, 0.005), (0.14 * j, 0.01, 0.01), c),
        _box((0.065 * j, 0, 0.0055), (0.02, 0.011, 0.011), (220, 30, 30)),
    ), False


def _stapler(c, j):
    return (
        _box((0, 0, 0.015), (0.15 * j, 0.04, 0.03), c),
        _box((0.02 * j, 0, 0.035), (0.11 * j, 0.03, 0.01), (180, 30, 30)),
    ), False


def _keyboard(c, j):
    return (_box((0, 0, 0.012), (0.3 * j, 0.11 * j, 0.024), c),), False


def _mouse(c, j):
    return (
        _box((0, 0, 0.016), (0.1 * j, 0.06 * j, 0.032), c),
        _box((0.035 * j, 0, 0.0325), (0.02, 0.05 * j, 0.002), _shade(c, 0.6)),
    ), False


BUILDERS: dict[str, Callable] = {
    "plate": _plate,
    "fork": _fork,
    "knife": _knife,
    "spoon": _spoon,
    "cup": _cup,
    "bowl": _bowl,
    "apple": _round(0.04, 0.06),
    "orange": _round(0.037, 0.055),
    "lemon": _round(0.03, 0.045),
    "banana": _banana,
    "book": _book,
    "pen": _pen,
    "mug": _mug,
    "stapler": _stapler,
    "keyboard": _keyboard,
    "mouse": _mouse,
}
KINDS: tuple[str, ...] = tuple(BUILDERS)


def build_object(
    word: str,
    instance: int,
    rng: np.random.Generator,
    size_jitter: float = 0.12,
    x: float = 0.0,
    y: float = 0.0,
    theta: float = 0.0,
) -> SceneObject:
    """An instance of `word` with a size drawn within +-size_jitter, so two apples differ slightly."""
    if word not in BUILDERS:
        raise ValueError(f"unknown object word {word!r}; known: {', '.join(KINDS)}")
    scale = 1.0 + float(rng.uniform(-size_jitter, size_jitter)) if size_jitter > 0 else 1.0
    colour = COLOURS[word]
    prims, symmetric = BUILDERS[word](colour, scale)
    return SceneObject(word, instance, x, y, theta, tuple(prims), colour, symmetric, {"scale": scale})
