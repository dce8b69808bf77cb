"""Training data for the toy model: rendered toy-world pairs, their masks, depth and line maps.

Every scene is a (real, goal) pair of the same objects in two layouts under one camera, so the
same render serves all four trainings: both images train the VAE, the UNet and the depth model;
the pair trains the line ControlNet to take the view from the real image's lines and the layout
from the noise, as the 6-DoF goal needs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from paca.goal.lines import hough_line_map
from paca.scenes.objects import SETS
from paca.scenes.paper import PAPER_SCENES
from paca.scenes.world import MAX_OBJECTS, SIZE, TILT_DEG, VIEW_WORDS, sample_words, world_pair

OBLIQUE_SHARE = 0.5
TILT_JITTER_DEG = 10.0  # the ControlNet learns the view from lines, not one fixed tilt
# Every top-down caption names its view, as every 3-DoF prompt does (`world_prompt`), so a caption
# without it means the oblique view; the line ControlNet then sets the tilt and the table's edges.
VIEW_WORD_SHARE = 1.0
EMPTY_CAPTION_SHARE = 0.1  # the unconditional branch of classifier-free guidance
# The toy world's sets, and the paper's office scene (mug, keyboard, mouse) beside them: its keyboard and
# mouse are in no toy-world set, and the toy world's random tables stay as they were.
TRAINING_SETS: dict[str, tuple[str, ...]] = {**SETS, "paper office": PAPER_SCENES["office"][0]}


@dataclass
class ToyData:
    """N pairs; images are (N, 2, H, W, 3) uint8 with index 1 = the goal layout."""

    images: np.ndarray
    masks: np.ndarray  # (N, 2, K, H, W) bool, one union mask per word, K = max words
    depth: np.ndarray  # (N, 2, H, W) float32 metres, 0 = no surface
    lines: np.ndarray  # (N, H, W, 3) uint8, Hough lines of the real image
    words: list[list[str]]  # per pair, the distinct words in scene order
    oblique: np.ndarray  # (N,) bool

    def __len__(self) -> int:
        return len(self.words)


def build_data(n: int, seed: int, size: int = SIZE, max_words: int = MAX_OBJECTS, progress: bool = True) -> ToyData:
    rng = np.random.default_rng([seed, 11])
    images = np.zeros((n, 2, size, size, 3), np.uint8)
    masks = np.zeros((n, 2, max_words, size, size), bool)
    depth = np.zeros((n, 2, size, size), np.float32)
    lines = np.zeros((n, size, size, 3), np.uint8)
    words: list[list[str]] = []
    oblique = rng.random(n) < OBLIQUE_SHARE
    for i in tqdm(range(n), desc="rendering toy scenes", disable=not progress, leave=False):
        mode = "6dof" if oblique[i] else "3dof"
        tilt = TILT_DEG + float(rng.uniform(-TILT_JITTER_DEG, TILT_JITTER_DEG)) if oblique[i] else TILT_DEG
        for attempt in range(20):
            objects = sample_words(rng, sets=TRAINING_SETS)
            try:
                real, goal = world_pair(objects, mode, seed=int(rng.integers(2**31)), size=size, tilt_deg=tilt)
                break
            except ValueError:  # no layout without overlap: draw other objects
                if attempt == 19:
                    raise
        distinct = real.words
        words.append(distinct)
        for j, scene in enumerate((real, goal)):
            images[i, j] = scene.rgb
            d = np.nan_to_num(scene.depth_clean, nan=0.0, posinf=0.0)
            depth[i, j] = d
            for k, w in enumerate(distinct):
                masks[i, j, k] = np.any(scene.masks[w], axis=0)
        lines[i] = hough_line_map(real.rgb, size, size).image
    return ToyData(images, masks, depth, lines, words, oblique)


def caption(words: list[str], oblique: bool, rng: np.random.Generator, dropout: bool = True) -> str:
    """A categorical caption in random order; sometimes empty, sometimes naming the top-down view."""
    if dropout and rng.random() < EMPTY_CAPTION_SHARE:
        return ""
    order = [words[i] for i in rng.permutation(len(words))]
    text = ", ".join(order)
    if not oblique and rng.random() < VIEW_WORD_SHARE:
        text += f", {VIEW_WORDS}"
    return text


def relative_depth(depth: np.ndarray) -> np.ndarray:
    """Marigold's target: depth mapped affinely to [-1, 1] between its 2nd and 98th percentiles."""
    valid = depth > 0
    if not valid.any():
        return np.zeros_like(depth)
    lo, hi = np.percentile(depth[valid], [2, 98])
    out = (np.clip(depth, lo, hi) - lo) / max(hi - lo, 1e-6)
    out[~valid] = 1.0  # nothing seen: as far as the farthest table
    return (out * 2.0 - 1.0).astype(np.float32)
