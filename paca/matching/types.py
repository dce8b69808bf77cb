"""Result types of the matcher, with plain-JSON views for the HTTP adapter."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from paca.matching.instances import Instance

if TYPE_CHECKING:
    from paca.matching.track import Tracks

NO_GOAL_INSTANCE = "no_goal_instance"
NO_REAL_INSTANCE = "no_real_instance"
EMPTY_REPRESENTATION = "empty_representation"
DEPTH_MISSING = "depth_missing"
DEPTH_UNALIGNED = "depth_unaligned"  # the goal's depth fits the real table under no affine map
WORD_NOT_IN_GOAL = "word_not_in_goal"
WORD_NOT_IN_REAL = "word_not_in_real"
OFF_TABLE = "off_table"  # the goal puts the object where the real view shows nothing to rest it on
SHARED_PICK = "shared_pick"  # its pick is another entry's object: that entry moves it
TOO_MANY_INSTANCES = "too_many_instances"  # components of a word past MatchConfig.max_instances_per_word
SPLIT_INSTANCE = "split_instance"  # a re-observation's new piece of a region next to its word's instance in place
PLACE_TAKEN = "place_taken"  # its place lies on another object where that one will stand (paca.matching.order)
NOT_SEEN = "not_seen"  # a word of the task with no object of its own in view: every region of it is another's
REASONS: tuple[str, ...] = (
    NO_GOAL_INSTANCE,
    NO_REAL_INSTANCE,
    EMPTY_REPRESENTATION,
    DEPTH_MISSING,
    DEPTH_UNALIGNED,
    WORD_NOT_IN_GOAL,
    WORD_NOT_IN_REAL,
    OFF_TABLE,
    SHARED_PICK,
    TOO_MANY_INSTANCES,
    SPLIT_INSTANCE,
    PLACE_TAKEN,
    NOT_SEEN,
)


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
    `staged` that its place is a free spot on the way to its goal (a swap: the next look takes it on),
    `carries` the objects standing on it that ride along, `disturbed` why it is not in place whatever its
    pose (it tipped over, or rests on another object), and `height` its top above the table (metres, with
    depth): paca.matching.order.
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
        }


@dataclass
class Unmatched:
    """An instance (or a whole side's word, instance None) that gets no move, and why (one of REASONS).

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
