"""A match's inputs, checked before any work: masks, one frame shape, depths, intrinsics, the mode's needs.

Bad input raises `paca.errors.InputError` naming the field (`real.objects.apple.region`, `goal.depth`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from paca.errors import InputError
from paca.limits import MAX_REGION_SCALE, MIN_REGION_SCALE, check_intrinsics, check_mode
from paca.matching.types import Intrinsics

Masks = dict[str, tuple[np.ndarray, np.ndarray]]  # word -> (region, core), HxW bool (core all False when absent)


@dataclass
class MatchInputs:
    """What `match` was given, checked: each side's masks per word, their one shape, depths and intrinsics."""

    mode: str
    real: Masks
    goal: Masks
    shape: tuple[int, int]
    intrinsics: Intrinsics | None
    real_depth: np.ndarray | None  # metres, 0 = no reading
    goal_depth: np.ndarray | None  # 6-DoF only: relative (NaN = no value) or metric, as `goal_depth_kind` says
    goal_depth_kind: str
    region_scale: float = 1.0  # the model's pixels per frame pixel the masks were drawn at


def read_inputs(goal: Any, real: Any, mode: str, real_depth: Any, goal_depth: Any, intrinsics: Any,
                goal_depth_kind: str, region_scale: Any = 1.0) -> MatchInputs:
    """Every argument of `match` checked, in the order a caller fixes them: mode, masks, intrinsics, depths."""
    check_mode(mode)
    if goal_depth_kind not in ("relative", "metric"):
        raise InputError("goal.depth_kind", f"expected 'relative' or 'metric', got {goal_depth_kind!r}")
    scale = _region_scale(region_scale)
    shapes: list[tuple[int, int]] = []
    real_masks = _side(real, "real", shapes)
    goal_masks = _side(goal, "goal", shapes)
    if not real_masks and not goal_masks:
        raise InputError("real.objects", "no object representations on either side")
    shape = shapes[0]
    k = None if intrinsics is None else parse_intrinsics(intrinsics)
    depth_real = None if real_depth is None else _depth(real_depth, "real.depth", shape, metric=True)
    depth_goal = None
    if mode == "6dof":
        if depth_real is None:
            raise InputError("real.depth", "required in 6dof mode")
        if goal_depth is None:
            raise InputError("goal.depth", "required in 6dof mode")
        if k is None:
            raise InputError("intrinsics", "required in 6dof mode")
        depth_goal = _depth(goal_depth, "goal.depth", shape, metric=goal_depth_kind == "metric")
    elif depth_real is not None and k is None:
        raise InputError("intrinsics", "required to turn real.depth into metres")
    return MatchInputs(mode, real_masks, goal_masks, shape, k, depth_real, depth_goal, goal_depth_kind, scale)


def _region_scale(value: Any) -> float:
    try:
        scale = float(value)
    except (TypeError, ValueError):
        raise InputError("region_scale", f"expected a number, got {type(value).__name__}") from None
    if not math.isfinite(scale) or not MIN_REGION_SCALE <= scale <= MAX_REGION_SCALE:
        raise InputError("region_scale", f"must be between {MIN_REGION_SCALE} and {MAX_REGION_SCALE} (model "
                                         f"pixels per frame pixel), got {value!r}")
    return scale


def parse_intrinsics(value: Any, field: str = "intrinsics") -> Intrinsics:
    """Accept Intrinsics, (fx, fy, cx, cy), a mapping or anything with those attributes; check them."""
    if isinstance(value, Intrinsics):
        k = value
    elif isinstance(value, Mapping):
        try:
            k = Intrinsics(*(float(value[n]) for n in ("fx", "fy", "cx", "cy")))
        except KeyError as exc:
            raise InputError(f"{field}.{exc.args[0]}", "missing") from None
    elif isinstance(value, (Sequence, np.ndarray)):
        if len(value) != 4:
            raise InputError(field, f"expected 4 values fx, fy, cx, cy, got {len(value)}")
        k = Intrinsics(*(float(v) for v in value))
    elif all(hasattr(value, n) for n in ("fx", "fy", "cx", "cy")):
        k = Intrinsics(float(value.fx), float(value.fy), float(value.cx), float(value.cy))
    else:
        raise InputError(field, f"expected fx, fy, cx, cy, got {type(value).__name__}")
    check_intrinsics(k.fx, k.fy, k.cx, k.cy, field)
    return k


def _mask(value: Any, field: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != 2 or arr.size == 0:
        raise InputError(field, f"expected a non-empty 2-D mask, got shape {arr.shape}")
    if arr.dtype == bool:
        return arr
    if not np.issubdtype(arr.dtype, np.number):
        raise InputError(field, f"expected a boolean or numeric mask, got dtype {arr.dtype}")
    if np.issubdtype(arr.dtype, np.floating) and not np.isfinite(arr).all():
        raise InputError(field, "contains NaN or infinity")
    return arr > 0.5 if np.issubdtype(arr.dtype, np.floating) else arr > 0


def _side(objects: Any, side: str, shape: list[tuple[int, int]]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    if objects is None:
        objects = {}
    if not isinstance(objects, Mapping):
        raise InputError(f"{side}.objects", f"expected a mapping word -> representation, got {type(objects).__name__}")
    out = {}
    for word, rep in objects.items():
        base = f"{side}.objects.{word}"
        if not isinstance(word, str) or not word.strip():
            raise InputError(f"{side}.objects", f"object words must be non-empty strings, got {word!r}")
        if not isinstance(rep, Mapping) or rep.get("region") is None:
            raise InputError(f"{base}.region", "missing")
        masks = []
        for key in ("region", "core"):
            if rep.get(key) is None:
                masks.append(None)
                continue
            m = _mask(rep[key], f"{base}.{key}")
            if not shape:
                shape.append(m.shape)
            elif m.shape != shape[0]:
                raise InputError(f"{base}.{key}", f"shape {m.shape} differs from the other masks' {shape[0]}")
            masks.append(m)
        region, core = masks
        out[word] = (region, np.zeros_like(region) if core is None else core)
    return out


def _depth(value: Any, field: str, shape: tuple[int, int], metric: bool) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise InputError(field, f"shape {arr.shape} differs from the masks' {shape}")
    if np.isinf(arr).any() or (metric and np.isnan(arr).any()):
        raise InputError(field, "contains NaN or infinity (use 0 for a missing reading)")
    if metric and (arr < 0).any():
        raise InputError(field, "negative depth")
    if metric and not (arr > 0).any():
        raise InputError(field, "all zero: no depth reading at all")
    # Relative depth is NaN where the goal has no value (frame pixels the model did not see).
    if not metric and (np.isnan(arr).all() or float(np.nanmax(arr) - np.nanmin(arr)) == 0.0):
        raise InputError(field, "constant: carries no relative depth")
    return arr


