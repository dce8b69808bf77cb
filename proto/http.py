"""Pydantic models of the HTTP APIs: the JSON side of the contract, needing pydantic and `paca.limits` only.

How a service turns them into the library's arrays and objects, and results back into them, is
`services.common.convert`.

Images are base64 PNG; a representation is two 8-bit PNG masks (255 inside) and, when asked,
the [0, 1] maps as 16-bit PNG (value / 65535). See `paca.codec` for every encoding.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, Field

from paca.limits import (
    GOAL_ATTEMPTS,
    MAX_FOCAL_PX,
    MAX_FRAME_SIDE,
    MAX_GOAL_ATTEMPTS,
    MAX_PRINCIPAL_PX,
    MAX_REGION_SCALE,
    MAX_STEPS,
    MAX_TRACKS,
    MAX_VALUE,
    MIN_FOCAL_PX,
    MIN_FRAME_SIDE,
    MIN_REGION_SCALE,
    MIN_STEPS,
    TAU_CORE,
    TAU_REGION,
)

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
    """One real instance as the latest look left it (paca.matching.types.Track)."""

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
    region_scale: float = Field(1.0, ge=MIN_REGION_SCALE, le=MAX_REGION_SCALE, description=(
        "the model's working pixels per frame pixel the masks were drawn at (the attention response's "
        "`framing.scale`): outlines are judged for symmetry at that detail, not the frame's"))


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
        "its place is a free spot on the way to its goal, not the goal (two objects swap places): a later entry "
        "of the same word and instance, its pick where this one puts it down, takes it on to its goal (without "
        "one, the next look does)"))
    carries: list[ObjectRef] = Field(default_factory=list, description=(
        "objects standing on this one that stay there and ride along when it moves (fruit on a plate)"))
    disturbed: str = Field("", description=(
        "why it is not in place whatever its pose: it tipped over or rests on another object since the task's "
        "first look (empty: nothing)"))
    overlaps: str = Field("", description=(
        "its place lies a little on another object (more than 2% and at most 15% of the smaller footprint) and "
        "no shift within the tolerance clears it: the arm sets it down partly on that object (empty: nothing)"))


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
