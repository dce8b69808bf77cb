"""Thread A: SD (3-DoF) or SD + line ControlNet (6-DoF) from seed s at CFG 7.5, with capture."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch
from PIL import Image

from paca.attention.representation import Representation
from paca.attention.tokens import map_words_to_tokens
from paca.batching import Program, run_program
from paca.denoise import CaptureOptions, denoise_program, frame_representations, pipeline_for
from paca.errors import InputError
from paca.framing import FIT, MIN_FRAME_SIDE, Framing
from paca.goal.lines import LineMap, framed_line_map
from paca.limits import check_mode, check_steps, check_work_size
from paca.models import Models, ensure_depth

GUIDANCE_SCALE = 7.5
STEPS = 50


@dataclass
class GoalResult:
    """Everything on the frame's pixels (see `paca.framing`); pixels the model did not see are 0 (NaN in depth)."""

    image: np.ndarray
    seed: int
    objects: dict[str, Representation]
    line_map: LineMap | None = None
    depth: np.ndarray | None = None  # relative depth in [0, 1] (Marigold), when asked
    framing: Framing | None = None
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


def goal_depth(models: Models, image: np.ndarray, seed: int) -> np.ndarray:
    """Marigold's affine-invariant depth of the goal, (H, W) float32 in [0, 1]."""
    pipe = ensure_depth(models)
    with torch.inference_mode():
        out = pipe(Image.fromarray(image), generator=torch.Generator("cpu").manual_seed(seed),
                           output_type="np")
    return np.clip(np.asarray(out.prediction, dtype=np.float32).reshape(image.shape[:2]), 0.0, 1.0)


def check_goal_args(models: Models, prompt: str, objects: list[str], mode: str, image: np.ndarray | None,
                    steps: int, guidance_scale: float, height: int | None, width: int | None, max_side: int,
                    work_size: int | None = None, fit: str = FIT) -> Framing:
    """Every argument check of `generate_goal`, cheap enough to run before a request is queued."""
    check_mode(mode)
    check_steps(steps)
    work = check_work_size(models, work_size, max_side)
    if guidance_scale < 0:
        raise InputError("guidance_scale", f"must be >= 0, got {guidance_scale}")
    if mode == "6dof" and image is None:
        raise InputError("image", "is required for mode '6dof' (the real RGB gives the line map)")
    if image is not None:
        for name, value, side in (("height", height, image.shape[0]), ("width", width, image.shape[1])):
            if value is not None and value != side:
                raise InputError(name, f"is {value}, but the image's {name} is {side}: leave it out")
        height, width = image.shape[:2]
    elif (height is None or width is None) and work < MIN_FRAME_SIDE:
        raise InputError("work_size", f"is {work}, and without an image, height and width the frame is work_size "
                                      f"square: a frame's sides are at least {MIN_FRAME_SIDE} pixels")
    framing = Framing.of(height or work, width or work, work, fit, field="image" if image is not None else None)
    map_words_to_tokens(pipeline_for(models, mode).tokenizer, prompt, objects)
    return framing


def goal_program(
    models: Models,
    prompt: str,
    objects: list[str],
    *,
    seed: int = 0,
    mode: str = "3dof",
    image: np.ndarray | None = None,
    steps: int = STEPS,
    guidance_scale: float = GUIDANCE_SCALE,
    height: int | None = None,
    width: int | None = None,
    depth: bool = False,
    capture: CaptureOptions | None = None,
    max_side: int = 1024,
    work_size: int | None = None,
    fit: str = FIT,
) -> Program[GoalResult]:
    """`generate_goal` as a program of the step scheduler: the services run many at once."""
    framing = check_goal_args(models, prompt, objects, mode, image, steps, guidance_scale, height, width, max_side,
                              work_size, fit)
    side = framing.work
    timings: dict[str, float] = {}
    warnings: list[str] = []
    line_map = None
    control = None
    if mode == "6dof":
        t0 = time.perf_counter()
        line_map = framed_line_map(framing.to_work(image), framing)
        timings["line_map"] = time.perf_counter() - t0
        if line_map.count == 0:
            warnings.append("no lines found in the real image: the line map is blank, so the goal's "
                            "perspective is not constrained by the camera")
        control = Image.fromarray(line_map.image)
    t0 = time.perf_counter()
    goal, reps = yield from denoise_program(models, mode, prompt, objects, steps=steps,
                                            guidance_scale=guidance_scale, height=side, width=side,
                                            control=control, generator=torch.Generator("cpu").manual_seed(seed),
                                            capture=capture, kind="generate")
    timings["generate"] = time.perf_counter() - t0
    depth_map = None
    if depth:
        t0 = time.perf_counter()
        depth_map = goal_depth(models, goal, seed)
        timings["depth"] = time.perf_counter() - t0
    if not framing.identity:
        goal = framing.to_frame(goal)
        reps = frame_representations(reps, framing, capture)
        line_map = line_map and line_map.to_frame(framing)
        depth_map = None if depth_map is None else framing.to_frame(depth_map, fill=np.nan)
    return GoalResult(image=goal, seed=seed, objects=reps, line_map=line_map, depth=depth_map, framing=framing,
                      timings=timings, warnings=warnings)


def generate_goal(models: Models, prompt: str, objects: list[str], **kwargs) -> GoalResult:
    """The goal for a frame of `height` x `width` (default: `image`'s size, else the working size).

    It is drawn at `work_size` (default: the model's native size) as the frame fitted by `fit`
    would be seen, and returned on the frame's pixels, so its masks and depth overlay the frame.
    Keywords are `goal_program`'s.
    """
    return run_program(models, goal_program(models, prompt, objects, **kwargs))
