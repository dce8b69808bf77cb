"""The matcher's types: its result, and a task's track (what a client sends back), with plain-JSON views.

Below every phase of the matcher: this module imports only `instances` and `symmetry` of it, so that
spatial, poses, track and match can all use these types without importing one another in a circle.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from dataclasses import asdict, dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from paca.errors import InputError
from paca.limits import MAX_TRACKS, MAX_VALUE
from paca.matching.instances import Instance
from paca.matching.symmetry import NONE, ORDERS


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels (OpenCV convention: pixel centres at integer coordinates)."""

    fx: float
    fy: float
    cx: float
    cy: float


@dataclass
class Pose:
    """Position (camera frame, metres; or [u, v, 0] pixels) and orientation quaternion [qx, qy, qz, qw]."""

    position: np.ndarray
    orientation: np.ndarray

    def to_dict(self) -> dict:
        """JSON-ready lists."""
        return {"position": [float(v) for v in self.position], "orientation": [float(v) for v in self.orientation]}


@dataclass
class ObjectMatch:
    """One real instance paired with a goal instance, and how the robot moves it.

    `transform` maps real points to goal points (camera frame, metres; in 3-DoF pixel mode it acts on
    [u, v, 0, 1]). `delta` is the pick point's displacement in the table frame (x along the camera's x
    projected on the table, z along the table normal towards the camera) and `theta` the turn about
    that normal, counter-clockwise seen from the camera side: right-handed (in pixel mode x is du and
    y is -dv, up the image, z towards the camera, as a top-down camera's metric frame). `rmse` is in
    the fit's space: pixels for 3-DoF, metres for 6-DoF; `fitness` is the share of real points with a
    goal point within tolerance.
    `pick_pixel` and `place_pixel` are the real and goal instance centroids [u, v], for drawing.
    `pick` is above the real footprint's centre at the object's top (with depth; the outline's centroid
    in pixels), its x axis along the footprint's principal axis; `place` is T x pick.
    `symmetry` is the pair's measured rotational symmetry order (paca.matching.symmetry): 0 round, no
    turn to make (theta 0); 2 twofold, theta the smaller of a turn and its half-turn twin; 1 none.
    `readings` is how many looks of a task the move averages (paca.matching.track): more than one while
    the object stood still between them.
    `step` is the move's place in the order an arm carries the plan out (1, 2, ...; 0 when it is in place),
    `staged` that its place is a free spot on the way to its goal (a swap: a later entry of the same object
    takes it on from there),
    `carries` the objects standing on it that ride along, `disturbed` why it is not in place whatever its
    pose (it tipped over, or rests on another object), `overlaps` that its place lies a little on another
    object and no shift within the tolerance clears it (the arm sets it down partly on it), and `height`
    its top above the table (metres, with depth): paca.matching.order.
    """

    word: str
    instance: int
    goal_instance: int
    pick: Pose
    place: Pose
    transform: np.ndarray
    delta: dict[str, float]
    fitness: float
    rmse: float
    cost: float
    units: str
    pick_pixel: tuple[float, float] = (0.0, 0.0)
    place_pixel: tuple[float, float] = (0.0, 0.0)
    symmetry: int = 1
    readings: int = 1
    step: int = 0
    staged: bool = False
    carries: list[tuple[str, int]] = field(default_factory=list)
    disturbed: str = ""
    overlaps: str = ""
    height: float | None = None

    def to_dict(self) -> dict:
        """JSON-ready view."""
        return {
            "word": self.word,
            "instance": self.instance,
            "goal_instance": self.goal_instance,
            "pick": self.pick.to_dict(),
            "place": self.place.to_dict(),
            "transform": [[float(v) for v in row] for row in self.transform],
            "delta": {k: float(v) for k, v in self.delta.items()},
            "fitness": float(self.fitness),
            "rmse": float(self.rmse),
            "cost": float(self.cost),
            "units": self.units,
            "pick_pixel": [float(v) for v in self.pick_pixel],
            "place_pixel": [float(v) for v in self.place_pixel],
            "symmetry": int(self.symmetry),
            "readings": int(self.readings),
            "step": int(self.step),
            "staged": bool(self.staged),
            "carries": [{"word": w, "instance": int(i)} for w, i in self.carries],
            "disturbed": self.disturbed,
            "overlaps": self.overlaps,
        }


@dataclass
class Unmatched:
    """An instance (or a whole side's word, instance None) that gets no move, and why (`paca.matching.reasons`).

    too_many_instances has instance None: one entry stands for all of a word's components past the cap.
    """

    word: str
    side: str
    instance: int | None
    reason: str
    detail: str = ""

    def to_dict(self) -> dict:
        """JSON-ready view."""
        return asdict(self)


@dataclass
class DepthAlignment:
    """Robust least-squares map real ~= scale * goal + shift, fitted on table pixels."""

    scale: float
    shift: float
    inliers: int
    total: int
    rmse: float

    def to_dict(self) -> dict:
        """JSON-ready view."""
        return asdict(self)


@dataclass
class MatchResult:
    """Everything the matcher found: matched objects, unmatched instances, and (6-DoF) the depth fit.

    `instances[side][word]` are the instances ("real" or "goal"), whose `index` is what `objects` and
    `unmatched` refer to: split_instances' components (at most max_instances_per_word), except where
    touching objects were split because the other side had more instances of the word; real ones are
    renumbered by the task's track when one is given (paca.matching.track). `instance_regions` has
    their masks on the whole frame, in the same order. Neither is in to_dict; `track` is what the
    next look of the task takes.
    """

    mode: str
    objects: list[ObjectMatch] = field(default_factory=list)
    unmatched: list[Unmatched] = field(default_factory=list)
    depth_alignment: DepthAlignment | None = None
    table_plane: tuple[np.ndarray, float] | None = None
    table_frame: Pose | None = None  # the frame of the deltas (docs/robots.md), with depth
    instances: dict[str, dict[str, list[Instance]]] = field(default_factory=dict)
    track: Tracks | None = None

    @cached_property
    def instance_regions(self) -> dict[str, dict[str, list[np.ndarray]]]:
        """Each instance's region on the whole frame (built when asked: frame-sized masks)."""
        return {side: {w: [i.region for i in v] for w, v in words.items()} for side, words in self.instances.items()}

    def to_dict(self) -> dict:
        """JSON-ready view."""
        plane = None
        if self.table_plane is not None:
            plane = {"normal": [float(v) for v in self.table_plane[0]], "offset": float(self.table_plane[1])}
        return {
            "mode": self.mode,
            "objects": [m.to_dict() for m in self.objects],
            "unmatched": [u.to_dict() for u in self.unmatched],
            "depth_alignment": None if self.depth_alignment is None else self.depth_alignment.to_dict(),
            "table_plane": plane,
        }


# -- a task's track: what carries from one look to the next (following it: paca.matching.track) ----------
MAX_ID = 2**20  # instance numbers and look counts a track may carry (new ones count on from them)


@dataclass
class Track:
    """One real instance as the latest look left it.

    `pixel` is its region's centroid; `goal_instance` and `place_pixel` its goal instance and that
    instance's centroid (None when unmatched); `in_place` whether the look found it within tolerance.
    `readings` looks are averaged into `pick` and `place` (camera frame, the plan's `units`) and `turn`
    (the mean of (cos k theta, sin k theta), k its symmetry order); `split_of` the id it split off.
    """

    word: str
    id: int
    pixel: tuple[float, float]
    seen: int
    goal_instance: int | None = None
    place_pixel: tuple[float, float] | None = None
    in_place: bool = False
    split_of: int | None = None
    readings: int = 0
    units: str | None = None
    symmetry: int = NONE
    pick: tuple[float, float, float] | None = None
    place: tuple[float, float, float] | None = None
    turn: tuple[float, float] | None = None
    height: float | None = None  # its top above the table when first seen (metres), to tell a toppled one


@dataclass
class Tracks:
    """The real instances of one task so far: `looks` looks, each instance's `Track`."""

    looks: int = 0
    objects: list[Track] = field(default_factory=list)

    def to_dict(self) -> dict:
        """JSON-ready view (what a client sends back with its next frame)."""
        return {"looks": self.looks, "objects": [asdict(t) for t in self.objects]}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "track") -> Tracks:
        """Read a track back, naming the field of anything that is not one."""
        if not isinstance(data, Mapping):
            raise InputError(where, f"expected an object, got {type(data).__name__}")
        looks = data.get("looks", 0)
        if isinstance(looks, bool) or not isinstance(looks, int) or not 1 <= looks <= MAX_ID:
            raise InputError(f"{where}.looks", f"must be an integer from 1 to {MAX_ID}, got {looks!r}")
        items = data.get("objects", [])
        if not isinstance(items, list) or len(items) > MAX_TRACKS:
            raise InputError(f"{where}.objects", f"expected a list of at most {MAX_TRACKS} tracks")
        out = cls(looks=looks)
        for i, item in enumerate(items):
            out.objects.append(_track(item, f"{where}.objects.{i}", looks))
        ids = [(t.word, t.id) for t in out.objects]
        if len(set(ids)) != len(ids):
            raise InputError(f"{where}.objects", "holds one word's id twice")
        return out


def _numbers(value: Any, n: int, field: str) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise InputError(field, f"expected {n} numbers, got {value!r}")
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise InputError(field, f"expected {n} numbers, got {value!r}") from None
    if not all(math.isfinite(v) for v in out):
        raise InputError(field, "contains NaN or infinity")
    if any(abs(v) > MAX_VALUE for v in out):
        raise InputError(field, f"values must be within +-{MAX_VALUE:g}")
    return out


def _track(item: Any, where: str, looks: int) -> Track:
    if not isinstance(item, Mapping):
        raise InputError(where, f"expected an object, got {type(item).__name__}")
    word = item.get("word")
    if not isinstance(word, str) or not word.strip():
        raise InputError(f"{where}.word", "must be a non-empty string")
    ints = {}
    for key, low, default in (("id", 0, None), ("seen", 1, None), ("goal_instance", 0, "none"),
                              ("split_of", 0, "none"), ("readings", 0, 0), ("symmetry", 0, NONE)):
        v = item.get(key, default)
        if v == "none" or (v is None and default == "none"):
            ints[key] = None
            continue
        if isinstance(v, bool) or not isinstance(v, int) or not low <= v <= MAX_ID:
            raise InputError(f"{where}.{key}", f"must be an integer from {low} to {MAX_ID}, got {v!r}")
        ints[key] = v
    if ints["seen"] > looks:
        raise InputError(f"{where}.seen", f"is {ints['seen']}, after the track's {looks} looks")
    if ints["symmetry"] not in ORDERS:
        raise InputError(f"{where}.symmetry", f"must be one of {sorted(ORDERS)}, got {ints['symmetry']}")
    units = item.get("units")
    if units not in (None, "m", "px"):
        raise InputError(f"{where}.units", f"must be 'm' or 'px', got {units!r}")
    opt = {k: None if item.get(k) is None else _numbers(item[k], n, f"{where}.{k}")
           for k, n in (("place_pixel", 2), ("pick", 3), ("place", 3), ("turn", 2))}
    if ints["readings"] and (units is None or opt["pick"] is None or opt["place"] is None or opt["turn"] is None):
        raise InputError(f"{where}.readings", "averaged readings need units, pick, place and turn")
    height = item.get("height")
    if height is not None:
        height = _numbers([height], 1, f"{where}.height")[0]
    return Track(word=word, pixel=_numbers(item.get("pixel"), 2, f"{where}.pixel"),  # type: ignore[arg-type]
                 in_place=bool(item.get("in_place", False)), units=units, height=height,
                 **ints, **opt)  # type: ignore[arg-type]


def check_moved(moved: Any, tracks: Tracks | None, field: str = "moved") -> set[tuple[str, int]] | None:
    """The (word, id) pairs a robot says it moved since the plan it executed; they must be that plan's."""
    if moved is None:
        return None
    if tracks is None:
        raise InputError(field, "needs the track of the plan it executed (send `track` back with it)")
    known = {(t.word, t.id) for t in tracks.objects}
    out = set()
    for i, ref in enumerate(moved):
        word, inst = (ref.get("word"), ref.get("instance")) if isinstance(ref, Mapping) else ref
        if (word, inst) not in known:
            raise InputError(f"{field}.{i}", f"{word}#{inst} is no instance of the track")
        out.add((word, inst))
    return out


def check_words(tracks: Tracks | None, words: Collection[str], field: str = "track") -> None:
    """A track belongs to the task's objects: a word it has not is another task's."""
    for i, t in enumerate(tracks.objects if tracks else []):
        if t.word not in words:
            raise InputError(f"{field}.objects.{i}.word", f"{t.word!r} is not one of the objects {sorted(words)}")
