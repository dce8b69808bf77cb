"""Bounds, defaults and argument checks shared by the library and the contract, raised up front like diffusers.

The contract (`proto/`) reads its bounds and defaults here, so this module imports nothing but
`paca.errors`: a robot-side install needs no model stack for them.
"""

from __future__ import annotations

import math

from paca.errors import InputError

MODES = ("3dof", "6dof")
MIN_STEPS, MAX_STEPS = 2, 200
MAX_SIDE = 1024  # default; services may lower it
GOAL_ATTEMPTS, MAX_GOAL_ATTEMPTS = 3, 8  # goals generated (seeds s, s+1, ...) until one places every object
MAX_COST = 1000.0  # megapixel-steps one request may ask for (see check_cost)
# A pinhole camera's intrinsics in pixels. Past these there is no lens, only overflow: a focal length of
# 1e-300 px sends every pixel to infinity.
MIN_FOCAL_PX, MAX_FOCAL_PX = 1.0, 1e6
MAX_PRINCIPAL_PX = 16384.0  # |cx|, |cy|: four of the largest frames away from the image
MAX_INSTANCES_PER_WORD = 16  # connected components of one word the matcher fits; the smallest past it are reported
MIN_FRAME_SIDE = 16  # below this a frame holds no object worth planning for
MAX_FRAME_SIDE = 4096  # 4K and a little more; decoding checks the pixel count on its own
# A model's working pixels per frame pixel (paca.framing.Framing.scale): from the smallest model on the largest
# frame to the largest on the smallest, with room for sizes no model has yet.
MIN_REGION_SCALE, MAX_REGION_SCALE = 1.0 / MAX_FRAME_SIDE, float(MAX_FRAME_SIDE)
TAU_REGION, TAU_CORE = 0.3, 0.9  # R(w) = Step(M(w, T/2), tau_region) + Step(M(w, 1), tau_core), the paper's
MAX_TRACKS = 256  # a track is a few numbers per object; more than this is no table
MAX_VALUE = 1e6  # pixels or metres: far past any frame or table, and sums of them stay finite


def check_mode(mode: str) -> None:
    if mode not in MODES:
        raise InputError("mode", f"must be one of {MODES}, got {mode!r}")


def check_steps(steps: int, field: str = "steps") -> None:
    if not MIN_STEPS <= steps <= MAX_STEPS:
        raise InputError(field, f"must be between {MIN_STEPS} and {MAX_STEPS}, got {steps}")


def check_side(value: int, field: str, multiple: int = 8, max_side: int = MAX_SIDE) -> None:
    if value <= 0 or value % multiple:
        raise InputError(field, f"must be a positive multiple of {multiple}, got {value}")
    if value > max_side:
        raise InputError(field, f"must be at most {max_side}, got {value}")


def check_work_size(models, work_size: int | None, max_side: int = MAX_SIDE) -> int:
    """The side the model runs at: `work_size`, or the model's native size when None."""
    if work_size is None:
        return models.native_size
    multiple = math.lcm(8, models.vae_scale_factor)  # diffusers' pipelines ask for multiples of 8 on top
    check_side(work_size, "work_size", multiple, max_side)
    return work_size


def check_intrinsics(fx: float, fy: float, cx: float, cy: float, field: str = "intrinsics") -> None:
    for name, v, lo, hi in (("fx", fx, MIN_FOCAL_PX, MAX_FOCAL_PX), ("fy", fy, MIN_FOCAL_PX, MAX_FOCAL_PX),
                            ("cx", cx, -MAX_PRINCIPAL_PX, MAX_PRINCIPAL_PX),
                            ("cy", cy, -MAX_PRINCIPAL_PX, MAX_PRINCIPAL_PX)):
        if not lo <= v <= hi:  # NaN too
            raise InputError(f"{field}.{name}", f"must be between {lo:g} and {hi:g} pixels, got {v}")


def check_record_steps(record_steps: tuple[int, ...], steps: int) -> None:
    bad = [s for s in record_steps if not 0 <= s < steps]
    if bad or len(record_steps) != 2:
        raise InputError("record_steps", f"must be two loop indices in [0, {steps}), got {record_steps}")


def request_cost(steps: int, work_side: int, passes: int = 1) -> float:
    """Megapixel-steps: `passes` denoising passes of `steps` steps at `work_side`^2 (a plan's first look:
    goal attempts + inversion + reconstruction)."""
    return passes * steps * work_side * work_side / 1e6


def check_cost(steps: int, work_side: int, passes: int, budget: float, fields: str) -> None:
    """Refuse work no single request should buy (e.g. 8 goals x 200 steps at 1024^2), naming what sets it."""
    cost = request_cost(steps, work_side, passes)
    if cost > budget:
        shown = f"{cost:.0f}" if cost >= 1 else f"{cost:.2g}"  # not "0 over a budget of 0.05"
        raise InputError("steps", f"{fields} = {passes} x {steps} x {work_side}^2 = {shown} megapixel-steps, "
                                  f"over this service's budget of {budget:g} (PACA_MAX_COST): ask for fewer "
                                  "steps or goal_attempts, or a smaller work_size")
