"""The toy world: the camera, object sets and prompts that the `toy` model was trained on.

The `toy` model draws 64 px tables, so its cameras stand closer than the matcher benchmark's
(0.45 m instead of 0.6 m) to keep a fork more than one pixel wide, and a scene holds at most three
objects so that a random layout fits. The oblique camera looks at a small table whose far edge and
corners are in view: those are the lines the 6-DoF line ControlNet takes the perspective from (a
table wider than the view leaves it only object outlines, which move between layouts). The
simulated robot and the toy benchmarks use the same functions, so what the robot shows is what the
model saw in training.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from paca.scenes.camera import Camera, oblique_camera, top_down_camera, widened
from paca.scenes.objects import COLOURS, SETS, build_object
from paca.scenes.render import BACKGROUND_COLOUR, TABLE_COLOUR
from paca.scenes.scene import Scene, make_goal_pair, make_scene, prompt_for, render_scene

SIZE = 64
DISTANCE_M = 0.45
TILT_DEG = 45.0
MAX_OBJECTS = 3
MARGIN_PX = 1.0
TABLE_M = {"3dof": (1.6, 1.6), "6dof": (0.6, 0.5)}  # the top-down camera sees table only
LAYOUT_ATTEMPTS = 20
LAYOUT_STRIDE = 7919  # a prime: the retried seeds of one scene do not land on a neighbour's
VIEW_WORDS = "top-down"  # the paper's 3-DoF prompts end so; the toy model learned it means "seen from above"


def world_camera(mode: str, size: int = SIZE, tilt_deg: float = TILT_DEG) -> Camera:
    return oblique_camera(size, tilt_deg=tilt_deg, distance=DISTANCE_M) if mode == "6dof" else \
        top_down_camera(size, height=DISTANCE_M)


def world_table(mode: str) -> tuple[float, float]:
    """The table's (x, y) size in metres under the mode's camera."""
    return TABLE_M["6dof" if mode == "6dof" else "3dof"]


def world_prompt(words: Sequence[str], mode: str) -> str:
    """A categorical prompt; 3-DoF asks for the top-down view the plain model is not tied to."""
    prompt = prompt_for(words)
    return f"{prompt}, {VIEW_WORDS}" if mode == "3dof" else prompt


def sample_words(rng: np.random.Generator, max_objects: int = MAX_OBJECTS,
                 sets: Mapping[str, Sequence[str]] = SETS) -> list[str]:
    """1..max_objects objects from one of `sets` (the fruit set's two apples may both come)."""
    members = list(sets[str(rng.choice(sorted(sets)))])
    k = int(rng.integers(1, min(max_objects, len(members)) + 1))
    picked = sorted(rng.choice(len(members), size=k, replace=False))
    return [members[i] for i in picked]


def world_scene(objects: str | Sequence[str] | None, mode: str, seed: int, size: int = SIZE,
                frame: tuple[int, int] | None = None, **kwargs) -> Scene:
    """A scene of the toy world; `objects` None draws them from the seed (others if they do not fit).

    `frame` (width, height) renders the same table through a real camera's frame around the square
    view (see `widened`): the layout is the square view's, so every object is in the centre square.

    Named objects that the seed's layout cannot fit in view are laid out from the next seeds (seed +
    k * LAYOUT_STRIDE): a robot or demo asked for "apple, orange, plate" gets a table, not an error.
    """
    if frame is not None:
        square = world_scene(objects, mode, seed, size, **kwargs)
        return render_scene(square.objects, widened(square.camera, *frame), seed=square.seed, noise=square.noise,
                            table_size=square.table_size)
    camera = world_camera(mode, size)
    kwargs.setdefault("table_size", world_table(mode))
    rng = np.random.default_rng([seed, 5])
    for attempt in range(LAYOUT_ATTEMPTS):
        try:
            if objects is not None:
                return make_scene(objects, camera=camera, seed=seed + attempt * LAYOUT_STRIDE, margin_px=MARGIN_PX,
                                  **kwargs)
            return make_scene(sample_words(rng), camera=camera, seed=seed, margin_px=MARGIN_PX, **kwargs)
        except ValueError:
            if attempt == LAYOUT_ATTEMPTS - 1:
                raise
    raise AssertionError("unreachable")


def world_pair(objects: Sequence[str], mode: str, seed: int, size: int = SIZE,
               tilt_deg: float = TILT_DEG) -> tuple[Scene, Scene]:
    """(real, goal): the same objects in two random layouts, seen by the same camera."""
    real, goal, _ = make_goal_pair(list(objects), camera=world_camera(mode, size, tilt_deg), seed=seed,
                                   margin_px=MARGIN_PX, table_size=world_table(mode))
    return real, goal


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two masks; two empty masks agree."""
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


def _palette(words: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Every colour a word's parts can show under the renderer's shading (0.6..1.0), plus table and background."""
    colours, labels = [], []
    shades = np.linspace(0.6, 1.0, 5)
    for k, w in enumerate(words):
        parts = {p.colour for p in build_object(w, 0, np.random.default_rng(0)).primitives} | {COLOURS[w]}
        for c in parts:
            colours += [np.asarray(c, float) * s for s in shades]
            labels += [k] * len(shades)
    for s in np.linspace(0.5, 1.1, 7):
        colours.append(TABLE_COLOUR * s)
        labels.append(-1)
    colours.append(BACKGROUND_COLOUR)
    labels.append(-1)
    return np.stack(colours), np.asarray(labels)


def colour_segmentation(image: np.ndarray, words: list[str], max_distance: float = 40.0) -> dict[str, np.ndarray]:
    """Each pixel to its nearest known colour; a word's mask is where that colour is one of its own."""
    colours, labels = _palette(words)
    d = np.linalg.norm(image[..., None, :].astype(float) - colours, axis=-1)
    nearest = d.argmin(-1)
    label = np.where(d.min(-1) <= max_distance, labels[nearest], -1)
    return {w: label == k for k, w in enumerate(words)}
