"""Pydantic models of the HTTP APIs, and the one place results become wire JSON.

Images are base64 PNG; a representation is two 8-bit PNG masks (255 inside) and, when asked,
the [0, 1] maps as 16-bit PNG (value / 65535). See `paca.codec` for every encoding.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, Field

from paca import codec
from paca.attention.representation import Representation
from paca.errors import InputError
from paca.framing import Framing
from paca.limits import (
    GOAL_ATTEMPTS,
    MAX_FOCAL_PX,
    MAX_FRAME_SIDE,
    MAX_GOAL_ATTEMPTS,
    MAX_PRINCIPAL_PX,
    MAX_STEPS,
    MAX_TRACKS,
    MAX_VALUE,
    MIN_FOCAL_PX,
    MIN_FRAME_SIDE,
    MIN_STEPS,
    TAU_CORE,
    TAU_REGION,
)
from paca.matching.types import Tracks, check_moved
from paca.matching.types import check_words as check_words_of

Mode = Literal["3dof", "6dof"]
MAX_PROMPT_CHARS = 1000  # far above 77 CLIP tokens; keeps tokenising a hostile prompt cheap


class Maps(BaseModel):
    mid: str = Field(description="M(w, T/2) as a 16-bit PNG, value / 65535 in [0, 1]")
    final: str = Field(description="M(w, 1) as a 16-bit PNG, value / 65535 in [0, 1]")


class RepresentationOut(BaseModel):
    region: str = Field(description="Step(M(w, T/2), tau_region) as an 8-bit PNG mask, 255 inside")
    core: str = Field(description="Step(M(w, 1), tau_core) as an 8-bit PNG mask, 255 inside")
    maps: Maps | None = None


Fit = Literal["crop", "pad"]


class WorkFields(BaseModel):
    """How a frame of any size meets the model (see `paca.framing`)."""

    work_size: int | None = Field(None, gt=0, description=(
        "side of the square the model runs at; default: the service's PACA_WORK_SIZE, else the model's native "
        "size (512 for SD 1.5, 64 for toy)"))
    fit: Fit | None = Field(None, description=(
        "how the frame becomes that square: 'crop' (its centre square) or 'pad' (all of it, with bars); "
        "default: the service's PACA_FIT, else 'crop'"))


class FramingOut(BaseModel):
    """Which part of the frame the model saw, and at what size. Every mask, map, depth and image of the
    response is on the frame's own pixels; pixels outside `seen` were not seen (masks 0, depth no value)."""

    frame: list[int] = Field(min_length=2, max_length=2, description="[width, height] of the frame")
    work: list[int] = Field(min_length=2, max_length=2, description="[width, height] the model ran at")
    fit: Fit
    seen: list[int] = Field(min_length=4, max_length=4, description=(
        "[x0, y0, x1, y1] of the frame pixels the model saw (x1, y1 exclusive)"))
    scale: float = Field(description="working pixels per frame pixel")


def framing_out(framing: Framing | None) -> FramingOut | None:
    return None if framing is None else FramingOut(**framing.to_dict())


class CaptureFields(WorkFields):
    steps: int = Field(50, ge=MIN_STEPS, le=MAX_STEPS, description="DDIM steps T")
    return_maps: bool = False
    tau_region: float = Field(TAU_REGION, ge=0.0, le=1.0)
    tau_core: float = Field(TAU_CORE, ge=0.0, le=1.0)


class GenerateRequest(CaptureFields):
    prompt: str = Field(min_length=1, max_length=MAX_PROMPT_CHARS, examples=["apple, orange, plate"])
    objects: list[str] | None = Field(None, description="object words; default: the prompt's comma-separated words")
    seed: int = Field(0, ge=0, le=2**63 - 1)
    mode: Mode = "3dof"
    image: str | None = Field(None, description="real RGB as base64 PNG or JPEG, any size; required for 6dof")
    guidance_scale: float = Field(7.5, ge=0.0, le=50.0)
    height: int | None = Field(None, ge=MIN_FRAME_SIDE, le=MAX_FRAME_SIDE, description=(
        "height of the frame the goal is for; default: the image's, else the working size"))
    width: int | None = Field(None, ge=MIN_FRAME_SIDE, le=MAX_FRAME_SIDE, description=(
        "width of the frame the goal is for; default: the image's, else the working size"))
    return_depth: bool = False


class GenerateResponse(BaseModel):
    image: str
    seed: int
    line_map: str | None
    objects: dict[str, RepresentationOut]
    depth: str | None = Field(None, description=(
        "goal depth, relative [0, 1] as a 16-bit PNG (value / 65535; 0 = no value, outside `framing.seen`)"))
    framing: FramingOut | None = None
    timings: dict[str, float]
    warnings: list[str] = []


class InvertRequest(CaptureFields):
    image: str = Field(description="real RGB as base64 PNG or JPEG, any size from 16 to 4096 px a side")
    prompt: str = Field(min_length=1, max_length=MAX_PROMPT_CHARS)
    objects: list[str] | None = None
    mode: Mode = "3dof"


class InvertResponse(BaseModel):
    reconstruction: str
    objects: dict[str, RepresentationOut]
    psnr: float | None = Field(description="reconstruction against what the model saw, dB; null if identical")
    line_map: str | None = None
    framing: FramingOut | None = None
    timings: dict[str, float]
    warnings: list[str] = []


def representation_out(rep: Representation, maps: bool) -> RepresentationOut:
    return RepresentationOut(
        region=codec.encode_mask(rep.region),
        core=codec.encode_mask(rep.core),
        maps=Maps(mid=codec.encode_map(rep.mid), final=codec.encode_map(rep.final)) if maps else None,
    )


def representations_out(reps: dict[str, Representation], maps: bool) -> dict[str, RepresentationOut]:
    return {word: representation_out(rep, maps) for word, rep in reps.items()}


def finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


# -- matcher ---------------------------------------------------------------------------------------
class RepresentationIn(BaseModel):
    region: str = Field(description="8-bit PNG mask, 255 inside (as generator and attention return it)")
    core: str | None = Field(None, description="8-bit PNG mask, 255 inside; optional")


class Intrinsics(BaseModel):
    fx: float = Field(ge=MIN_FOCAL_PX, le=MAX_FOCAL_PX, description="focal length in pixels")
    fy: float = Field(ge=MIN_FOCAL_PX, le=MAX_FOCAL_PX, description="focal length in pixels")
    cx: float = Field(ge=-MAX_PRINCIPAL_PX, le=MAX_PRINCIPAL_PX, description="principal point in pixels")
    cy: float = Field(ge=-MAX_PRINCIPAL_PX, le=MAX_PRINCIPAL_PX, description="principal point in pixels")


class RealSide(BaseModel):
    objects: dict[str, RepresentationIn]
    depth: str | None = Field(None, description="16-bit PNG in millimetres, 0 = no reading")


class GoalSide(BaseModel):
    objects: dict[str, RepresentationIn]
    depth: str | None = Field(None, description=(
        "16-bit PNG: relative [0, 1] as value / 65535 (0 = no value), or millimetres (0 = no reading)"))
    depth_kind: Literal["relative", "metric"] = "relative"


class Tolerance(BaseModel):
    """When a re-observed object counts as at its goal."""

    translation_m: float = Field(0.02, gt=0, description="metres on the table (not along its normal), with depth")
    translation_px: float = Field(6.0, gt=0, description="pixels, 3dof without depth")
    rotation_deg: float = Field(10.0, gt=0)


FiniteFloat = Annotated[float, Field(allow_inf_nan=False, ge=-MAX_VALUE, le=MAX_VALUE)]


class TrackedInstance(BaseModel):
    """One real instance as the latest look left it (paca.matching.track.Track)."""

    word: str = Field(min_length=1, max_length=MAX_PROMPT_CHARS)
    id: int = Field(ge=0, le=2**31 - 1, description="the instance number plans give it, kept across looks")
    pixel: list[FiniteFloat] = Field(min_length=2, max_length=2, description="its region's centroid [u, v]")
    seen: int = Field(ge=1, le=2**31 - 1, description="the look it was last seen in")
    goal_instance: int | None = Field(None, ge=0)
    place_pixel: list[FiniteFloat] | None = Field(None, min_length=2, max_length=2)
    in_place: bool = False
    split_of: int | None = Field(None, ge=0, description="the id of the instance in place it is a piece of")
    readings: int = Field(0, ge=0, le=2**31 - 1, description="looks averaged into pick, place and turn")
    units: Literal["m", "px"] | None = None
    symmetry: int = Field(1, ge=0, le=2)
    pick: list[FiniteFloat] | None = Field(None, min_length=3, max_length=3)
    place: list[FiniteFloat] | None = Field(None, min_length=3, max_length=3)
    turn: list[FiniteFloat] | None = Field(None, min_length=2, max_length=2)
    height: FiniteFloat | None = Field(None, description="its top above the table when first seen, metres")


class Track(BaseModel):
    """A task's real instances so far: send the latest plan's back with the next frame (as the goal)."""

    looks: int = Field(ge=1, le=2**31 - 1)
    objects: list[TrackedInstance] = Field(max_length=MAX_TRACKS)


class ObjectRef(BaseModel):
    word: str = Field(min_length=1, max_length=MAX_PROMPT_CHARS)
    instance: int = Field(ge=0, le=2**31 - 1)


class MatchRequest(BaseModel):
    mode: Mode = "3dof"
    objects: list[str] | None = Field(None, description=(
        "the task's object words (a kept goal's `objects`): when given, every representation of either side "
        "must be of one of them"))
    intrinsics: Intrinsics | None = Field(None, description="required for 6dof and for metres in 3dof")
    real: RealSide
    goal: GoalSide
    track: Track | None = Field(None, description=(
        "the previous look's `track` when re-observing a task: real instances keep their ids, pieces split off "
        "an instance in place are reported, still objects' readings are averaged"))
    moved: list[ObjectRef] | None = Field(None, max_length=MAX_TRACKS, description=(
        "the instances of the previous plan the robot moved since (null: it does not say)"))
    tolerance: Tolerance = Tolerance()


class PoseOut(BaseModel):
    position: list[float] = Field(description="[x, y, z]: metres in the camera frame (pixels [u, v, 0] in 3dof "
                                              "without depth)")
    orientation: list[float] = Field(description="quaternion [qx, qy, qz, qw] in the camera frame")


class ObjectMatchOut(BaseModel):
    word: str
    instance: int
    goal_instance: int
    pick: PoseOut
    place: PoseOut
    transform: list[list[float]] = Field(description="4x4, maps real points to goal points")
    delta: dict[str, float] = Field(description="x, y, z in the table frame and theta about its normal (rad)")
    fitness: float
    rmse: float | None = Field(description="residual of the matched points; null when no point had a close match")
    units: str
    pick_pixel: list[float]
    place_pixel: list[float]
    symmetry: int = Field(1, description=(
        "the pair's measured rotational symmetry: 0 round (no turn to make, theta 0), 2 twofold (theta the "
        "smaller of a turn and its half-turn twin), 1 none; within_tolerance judges the turn by it"))
    readings: int = Field(1, description=(
        "looks of the task this move averages: more than one while the object stood still between them"))
    step: int = Field(0, description=(
        "the move's place in the order an arm must carry the plan out, 1, 2, ... (objects are listed so); 0 when "
        "it is in place. A move whose place is on an object still to move comes after it; an object standing on "
        "one that moves comes first"))
    staged: bool = Field(False, description=(
        "its place is a free spot on the way to its goal, not the goal (two objects swap places): the next look "
        "takes it on"))
    carries: list[ObjectRef] = Field(default_factory=list, description=(
        "objects standing on this one that stay there and ride along when it moves (fruit on a plate)"))
    disturbed: str = Field("", description=(
        "why it is not in place whatever its pose: it tipped over or rests on another object since the task's "
        "first look (empty: nothing)"))


class UnmatchedOut(BaseModel):
    word: str
    side: str
    instance: int | None
    reason: str
    detail: str = ""


class DepthAlignmentOut(BaseModel):
    scale: float
    shift: float
    inliers: int


class MatchResponse(BaseModel):
    mode: Mode
    objects: list[ObjectMatchOut]
    unmatched: list[UnmatchedOut]
    depth_alignment: DepthAlignmentOut | None = None
    table_frame: PoseOut | None = Field(None, description=(
        "the table frame the deltas are in, in the camera frame: origin where the optical axis meets the table, "
        "x the camera's x on the table, z its normal towards the camera (with depth; null in pixels)"))
    track: Track | None = Field(None, description="send it back with the task's next look")
    timings: dict[str, float] = {}


class FrameSize:
    """The frame every mask and depth of a match must match, read from the first one's PNG header; each
    later image's header is checked against it before its pixels are decoded (a 64 px frame's request
    cannot make the matcher decode 4096 px masks)."""

    def __init__(self) -> None:
        self.size: tuple[int, int] | None = None
        self.source = ""

    def check(self, data: str, field: str) -> str:
        w, h = codec.image_size(data, field)
        if self.size is None:
            if not (MIN_FRAME_SIDE <= w <= MAX_FRAME_SIDE and MIN_FRAME_SIDE <= h <= MAX_FRAME_SIDE):
                raise InputError(field, f"is {w}x{h} pixels; a frame's sides are {MIN_FRAME_SIDE} to "
                                        f"{MAX_FRAME_SIDE} pixels")
            self.size, self.source = (w, h), field
        elif (w, h) != self.size:
            raise InputError(field, f"is {w}x{h} pixels, not the frame's {self.size[0]}x{self.size[1]} "
                                    f"(the size of {self.source})")
        return data


def check_words(req: MatchRequest) -> None:
    """With `objects`, a representation of any other word is refused, before anything is decoded."""
    if req.objects is None:
        return
    named = set(req.objects)
    shown = ", ".join(repr(w) for w in req.objects[:8]) + (", ..." if len(req.objects) > 8 else "")
    for side, reps in (("real", req.real.objects), ("goal", req.goal.objects)):
        for word in reps:
            if word not in named:
                raise InputError(f"{side}.objects.{word}", f"{word!r} is not one of the request's objects [{shown}]")


def decode_side(objects: dict[str, RepresentationIn], side: str,
                frame: FrameSize | None = None) -> dict[str, dict[str, np.ndarray | None]]:
    frame = frame or FrameSize()
    out: dict[str, dict[str, np.ndarray | None]] = {}
    for word, rep in objects.items():
        base = f"{side}.objects.{word}"
        out[word] = {"region": codec.decode_mask(frame.check(rep.region, f"{base}.region"), f"{base}.region"),
                     "core": codec.decode_mask(frame.check(rep.core, f"{base}.core"), f"{base}.core")
                     if rep.core else None}
    return out


def decode_goal_depth(data: str, kind: str, frame: FrameSize | None = None) -> np.ndarray:
    if frame is not None:
        frame.check(data, "goal.depth")
    if kind == "relative":
        return codec.decode_relative_depth(data, "goal.depth")
    return codec.decode_depth_mm(data, "goal.depth")


def decode_match(req: MatchRequest) -> tuple[dict, dict, np.ndarray | None, np.ndarray | None]:
    """Real and goal representations, real and goal depth: words checked first, then every image's size
    from its header against the frame's (real.depth's, else the first mask's), each before it is decoded."""
    check_words(req)
    frame = FrameSize()
    real_depth = None
    if req.real.depth:
        real_depth = codec.decode_depth_mm(frame.check(req.real.depth, "real.depth"), "real.depth")
    real = decode_side(req.real.objects, "real", frame)
    goal = decode_side(req.goal.objects, "goal", frame)
    goal_depth = decode_goal_depth(req.goal.depth, req.goal.depth_kind, frame) if req.goal.depth else None
    return real, goal, real_depth, goal_depth


def match_response(result, timings: dict[str, float]) -> MatchResponse:
    d = result.depth_alignment
    return MatchResponse(
        mode=result.mode,
        objects=[ObjectMatchOut(**{k: v for k, v in m.to_dict().items() if k != "cost"}
                                | {"rmse": finite_or_none(m.rmse)}) for m in result.objects],
        unmatched=[UnmatchedOut(**u.to_dict()) for u in result.unmatched],
        depth_alignment=DepthAlignmentOut(scale=d.scale, shift=d.shift, inliers=d.inliers) if d else None,
        table_frame=None if result.table_frame is None else PoseOut(**result.table_frame.to_dict()),
        track=None if result.track is None else Track.model_validate(result.track.to_dict()),
        timings=timings,
    )


def decode_track(track: Track | None, moved: list[ObjectRef] | None, words: list[str] | None = None,
                 field: str = "track") -> tuple[Tracks | None, set[tuple[str, int]] | None]:
    """The library's track and moved set from the wire, checked against each other and the task's words."""
    tracks = None if track is None else Tracks.from_dict(track.model_dump(), field)
    if tracks is not None and words is not None:
        check_words_of(tracks, words, field)
    return tracks, check_moved(None if moved is None else [m.model_dump() for m in moved], tracks)


# -- orchestrator ------------------------------------------------------------------------------------
class Frame(BaseModel):
    """One RGBD frame: the real scene the plan is for."""

    color: str = Field(description="base64 PNG or JPEG RGB, any size from 16 to 4096 px a side")
    depth: str | None = Field(None, description="16-bit PNG in millimetres, 0 = no reading; required for 6dof")
    intrinsics: Intrinsics | None = Field(None, description="required for 6dof and for metres in 3dof")


class Goal(BaseModel):
    """What a re-observation needs of the goal, returned by the first call and sent back unchanged."""

    prompt: str = Field(min_length=1, max_length=MAX_PROMPT_CHARS)
    objects: list[str] = Field(min_length=1)
    mode: Mode
    seed: int
    image: str = Field(description="the generated goal, base64 PNG")
    representations: dict[str, RepresentationIn]
    depth: str | None = Field(None, description="relative goal depth, 16-bit PNG (value / 65535, 0 = no value)")
    line_map: str | None = None
    framing: FramingOut | None = Field(None, description="how the goal was drawn for the frame")


class RearrangeRequest(WorkFields):
    prompt: str = Field(min_length=1, max_length=MAX_PROMPT_CHARS, examples=["apple, orange, plate"])
    objects: list[str] | None = None
    mode: Mode = "3dof"
    seed: int = Field(0, ge=0, le=2**63 - 1)
    steps: int = Field(50, ge=MIN_STEPS, le=MAX_STEPS)
    frame: Frame
    goal: Goal | None = Field(None, description="re-observe against this kept goal instead of generating one")
    track: Track | None = Field(None, description=(
        "with `goal`: the previous plan's `track`, so real instances keep their ids across looks (see MatchRequest)"))
    moved: list[ObjectRef] | None = Field(None, max_length=MAX_TRACKS, description=(
        "with `track`: the instances of the previous plan the robot moved since it (null: it does not say)"))
    goal_attempts: int = Field(GOAL_ATTEMPTS, ge=1, le=MAX_GOAL_ATTEMPTS, description=(
        "goals generated from seed, seed + 1, ... until one gives every real object a place on the table; "
        "the best is kept (1: the first goal, whatever it draws)"))
    tolerance: Tolerance = Tolerance()


class ObjectPlanOut(ObjectMatchOut):
    within_tolerance: bool


class RearrangeResponse(BaseModel):
    objects: list[ObjectPlanOut]
    unmatched: list[UnmatchedOut]
    done: bool = Field(description="every object was found and is within tolerance of its goal")
    goal: Goal
    goals_generated: int = Field(0, description="goals generated for this plan (0 when re-observing a kept goal)")
    real_representations: dict[str, RepresentationIn] = Field(
        default_factory=dict, description="the real frame's representation per object (as the goal's)")
    reconstruction: str | None = None
    psnr: float | None = None
    depth_alignment: DepthAlignmentOut | None = None
    table_frame: PoseOut | None = Field(None, description="the frame of the deltas (see MatchResponse)")
    track: Track | None = Field(None, description="send it back with `goal` when re-observing the task")
    framing: FramingOut | None = Field(None, description="which part of the frame the model saw, at what size")
    timings: dict[str, float] = Field(description="seconds per stage: generate, invert, match, total")
    warnings: list[str] = []
