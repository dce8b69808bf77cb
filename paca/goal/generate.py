"""Thread A: SD (3-DoF) or SD + line ControlNet (6-DoF) from seed s at CFG 7.5, with capture."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch
from PIL import Image

from paca.attention.representation import Representation
from paca.attention.tokens import map_words_to_tokens
from paca.denoise import CaptureOptions, denoise_with_capture, pipeline_for
from paca.errors import InputError
from paca.goal.lines import LineMap, hough_line_map
from paca.limits import check_mode, check_side, check_steps
from paca.models import Models, ensure_depth

GUIDANCE_SCALE = 7.5
STEPS = 50


@dataclass
class GoalResult:
    image: np.ndarray
    seed: int
    objects: dict[str, Representation]
    line_map: LineMap | None = None
    depth: np.ndarray | None = None  # relative depth in [0, 1] (Marigold), when asked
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
                    steps: int, guidance_scale: float, height: int, width: int, max_side: int) -> None:
    """Every argument check of `generate_goal`, cheap enough to run before a request is queued."""
    check_mode(mode)
    check_steps(steps)
    check_side(height, "height", models.vae_scale_factor, max_side)
    check_side(width, "width", models.vae_scale_factor, max_side)
    if guidance_scale < 0:
        raise InputError("guidance_scale", f"must be >= 0, got {guidance_scale}")
    if mode == "6dof" and image is None:
        raise InputError("image", "is required for mode '6dof' (the real RGB gives the line map)")
    map_words_to_tokens(pipeline_for(models, mode).tokenizer, prompt, objects)


def generate_goal(
    models: Models,
    prompt: str,
    objects: list[str],
    *,
    seed: int = 0,
    mode: str = "3dof",
    image: np.ndarray | None = None,
    steps: int = STEPS,
    guidance_scale: float = GUIDANCE_SCALE,
    height: int = 512,
    width: int = 512,
    depth: bool = False,
    capture: CaptureOptions | None = None,
    max_side: int = 1024,
) -> GoalResult:
    check_goal_args(models, prompt, objects, mode, image, steps, guidance_scale, height, width, max_side)
    timings: dict[str, float] = {}
    warnings: list[str] = []
    line_map = None
    control = None
    if mode == "6dof":
        t0 = time.perf_counter()
        line_map = hough_line_map(image, height, width)
        timings["line_map"] = time.perf_counter() - t0
        if line_map.count == 0:
            warnings.append("no lines found in the real image: the line map is blank, so the goal's "
                            "perspective is not constrained by the camera")
        control = Image.fromarray(line_map.image)
    t0 = time.perf_counter()
    goal, reps = denoise_with_capture(models, mode, prompt, objects, steps=steps,
                                      guidance_scale=guidance_scale, height=height, width=width,
                                      control=control, generator=torch.Generator("cpu").manual_seed(seed),
                                      capture=capture)
    timings["generate"] = time.perf_counter() - t0
    result = GoalResult(image=goal, seed=seed, objects=reps, line_map=line_map, timings=timings,
                        warnings=warnings)
    if depth:
        t0 = time.perf_counter()
        result.depth = goal_depth(models, goal, seed)
        timings["depth"] = time.perf_counter() - t0
    return result
