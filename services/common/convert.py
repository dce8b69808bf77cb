"""Where the HTTP models (`proto.http`) meet the library: requests decoded, results encoded.

The models are the contract and import none of the library's objects; the services' routes turn a
request's PNGs into arrays and its track into the library's `Tracks` here, each image's size checked
from its header before its pixels are decoded, and turn representations, framings and match results
into the models they answer with.
"""

from __future__ import annotations

import math

import numpy as np

from paca import codec
from paca.attention.representation import Representation
from paca.errors import InputError
from paca.framing import Framing
from paca.limits import MAX_FRAME_SIDE, MIN_FRAME_SIDE
from paca.matching.types import Tracks, check_moved
from paca.matching.types import check_words as check_words_of
from proto.http import (
    DepthAlignmentOut,
    FramingOut,
    Maps,
    MatchRequest,
    MatchResponse,
    ObjectMatchOut,
    ObjectRef,
    PoseOut,
    RepresentationIn,
    RepresentationOut,
    Track,
    UnmatchedOut,
)


def framing_out(framing: Framing | None) -> FramingOut | None:
    return None if framing is None else FramingOut(**framing.to_dict())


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
