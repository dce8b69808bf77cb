"""The paper's three scenes as the toy world draws them, and a reading of a frame that needs no attention.

Scenes (from DALL-E-Bot, as the paper uses them), each with seeded random layouts:

- dining: a plate with two of fork, knife and spoon;
- fruit: a plate with two fruit, an apple and an orange or two apples;
- office: a mug with a keyboard and a mouse.

A scene holds three objects. At the toy world's 64 px the top-down camera (0.45 m up, 60 degrees) sees
0.52 m of table, 8 mm a pixel: the plate is 23 px across, a knife or fork 17 to 21 px long and under
2 px wide, the keyboard 37 x 14 px. Three objects and the plate fit a random layout with a pixel of
margin; a fourth piece of cutlery beside the plate often does not, and the `toy` model was trained on
one to three objects of the toy world's sets, so four would ask it for tables it has never drawn
(`paca.scenes.world.MAX_OBJECTS`). For the same reason fruit never has two oranges (its training set
has one). Keyboard and mouse are toy-world objects (shapes and colours) in none of the toy world's
sets: the toy model learns them from this office scene itself, a fourth set of its training
(`paca.train.data.TRAINING_SETS`), and the toy world's random tables stay as they were.

The reading (`read_instances`) is what an independent judge sees in an image: each pixel to the nearest
colour of the scene's palette (as `colour_segmentation`, but words whose shades overlap, the cutlery's
greys, are told apart by their components' lit tops: see `segment`), each word's mask kept to the pixels
that see the table (`sees_table`: an oblique camera also sees the room) and split into instances by
8-connected components; a blob's centre is its pixels' table points, each weighed by the table it covers.
It says where it is unsure instead of guessing (see `Reading`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from paca.matching.instances import describe, split_merged
from paca.scenes.camera import Camera
from paca.scenes.objects import COLOURS, SceneObject, build_object
from paca.scenes.render import BACKGROUND_COLOUR, TABLE_COLOUR
from paca.scenes.scene import Scene
from paca.scenes.world import world_scene

PAPER_SCENES: dict[str, tuple[tuple[str, ...], ...]] = {  # each scene's possible object lists
    "dining": (("plate", "fork", "knife"), ("plate", "fork", "spoon"), ("plate", "knife", "spoon")),
    "fruit": (("plate", "apple", "orange"), ("plate", "apple", "apple")),
    "office": (("mug", "keyboard", "mouse"),),
}
SCENE_SALT = 24  # the words' draw has its own stream: the layout's seed stays world_scene's
SPECKLE_PX = 3  # components smaller than this are noise, not objects
SOLID_SHARE = 0.35  # a component of at least this share of one instance's area is an instance
MERGED_SHARE = 1.6  # a component of this many instances' area may be two touching ones
ELONGATED = 1.5  # footprints whose principal spreads differ by this much have a readable turn
FLAT_M = 0.02  # objects lower than this show their top only
SHADES = {"flat": (0.85, 1.0), "tall": (0.6, 1.0)}
MAX_COLOUR_DISTANCE = 40.0  # as colour_segmentation's
ON_TABLE_SHARE = 0.2  # fewer of a component's pixels over the table top: the room (a mug, the tallest: 0.37 at least)
READ_HEIGHT = 0.65  # share of a word's height its pixels are read at: what an oblique view sees is mostly its top
TABLE_MARGIN_M = 0.01  # a pixel's reach at the oblique camera's far edge: a rim drawn a little wide still counts


def paper_words(name: str, seed: int) -> list[str]:
    """The objects of scene `name` for `seed`."""
    options = PAPER_SCENES[name]
    return list(options[int(np.random.default_rng([seed, SCENE_SALT]).integers(len(options)))])


def paper_scene(name: str, mode: str, seed: int, **kwargs) -> Scene:
    """A seeded random layout of scene `name` in the toy world (its camera, table and margins)."""
    return world_scene(paper_words(name, seed), mode, seed, **kwargs)


def sees_table(camera: Camera, table_size: tuple[float, float], top: float,
               margin: float = TABLE_MARGIN_M) -> np.ndarray:
    """(H, W) bool: pixels whose ray passes over the table between its surface and height `top`.

    An object on the table can only be drawn there; beyond it the oblique camera sees the room, whose
    colour lies near the keyboard's, so the reading of a word keeps to these pixels.
    """
    vs, us = np.mgrid[:camera.height, :camera.width]
    half = np.asarray(table_size, float) / 2 + margin
    out = np.zeros(us.shape, bool)
    for z in np.linspace(0.0, top, 4):
        out |= (np.abs(camera.table_points(us, vs, z)) <= half).all(-1)  # NaN compares False
    return out


def footprint(obj: SceneObject, step: float = 0.002) -> np.ndarray:
    """Its footprint on the table as sampled points, (N, 2) table-frame metres."""
    r = obj.radius + step
    g = np.arange(-r, r + step, step)
    xs, ys = np.meshgrid(g + obj.x, g + obj.y)
    pts = np.stack([xs.ravel(), ys.ravel()], 1)
    return pts[[obj.holds(float(x), float(y)) for x, y in pts]]


def planar_reading(points: np.ndarray, weights: np.ndarray | None = None) -> tuple[np.ndarray, float | None]:
    """(centre, axis angle mod pi or None when the spread is too round to say) of a set of table points."""
    centre = np.average(points, axis=0, weights=weights)
    if len(points) < 3:
        return centre, None
    evals, evecs = np.linalg.eigh(np.cov((points - centre).T, aweights=weights))
    if evals[0] <= 0 or math.sqrt(evals[1] / evals[0]) < ELONGATED:
        return centre, None
    major = evecs[:, 1]
    return centre, math.atan2(major[1], major[0]) % math.pi


@dataclass
class Blob:
    """One instance the reading found: its pixels and where they put it on the table."""

    word: str
    mask: np.ndarray
    area: int
    centre: np.ndarray  # table-frame metres, its pixels read at READ_HEIGHT of the word's height
    axis: float | None  # its long axis's turn mod pi; None for round footprints


@dataclass
class Reading:
    """Instances per word, and per word what the count says: 'ok', 'left out', 'drawn twice' or 'unsure'.

    Against the count that the scene implies: no solid component is 'left out'; more solid components
    than instances 'drawn twice'; fewer, with one the size of two instances, 'unsure' (touching ones
    read as one) unless it splits at a waist into two (`_split_touching`); fewer otherwise 'left out'.
    Words whose shades overlap (the cutlery's greys) with one 'left out' and another 'drawn twice' are
    'unsure': one piece read as the other's kind looks just so.
    A trial with any 'unsure' word is counted apart.
    """

    blobs: dict[str, list[Blob]] = field(default_factory=dict)
    verdict: dict[str, str] = field(default_factory=dict)

    @property
    def unsure(self) -> bool:
        return "unsure" in self.verdict.values()

    @property
    def counts_agree(self) -> bool:
        return all(v == "ok" for v in self.verdict.values())

    def labels(self) -> tuple[np.ndarray, list[Blob]]:
        """A label image (-1 none, k the k-th of the returned blobs)."""
        flat = [b for bs in self.blobs.values() for b in bs]
        out = np.full(flat[0].mask.shape if flat else (1, 1), -1, int)
        for k, b in enumerate(flat):
            out[b.mask] = k
        return out, flat


def _top(word: str) -> float:
    return build_object(word, 0, np.random.default_rng(0), size_jitter=0.0).top


def _palette(words: Sequence[str], narrow: bool) -> tuple[np.ndarray, np.ndarray]:
    colours, labels = [], []
    for k, w in enumerate(words):
        lo, hi = SHADES["flat" if narrow and _top(w) < FLAT_M else "tall"]
        for c in {p.colour for p in build_object(w, 0, np.random.default_rng(0)).primitives} | {COLOURS[w]}:
            colours += [np.asarray(c, float) * s for s in np.linspace(lo, hi, 5)]
            labels += [k] * 5
    colours += [TABLE_COLOUR * s for s in np.linspace(0.5, 1.1, 7)] + [BACKGROUND_COLOUR]
    return np.stack(colours), np.asarray(labels + [-1] * 8)


def _nearest(pixels: np.ndarray, words: Sequence[str], narrow: bool) -> np.ndarray:
    colours, labels = _palette(words, narrow)
    d = np.linalg.norm(pixels[..., None, :].astype(float) - colours, axis=-1)
    return np.where(d.min(-1) <= MAX_COLOUR_DISTANCE, labels[d.argmin(-1)], -1)


def _confusable(words: Sequence[str]) -> list[set[int]]:
    """Groups of words some shade of whose colours lie within the colour distance of another's."""
    colours, labels = _palette(words, narrow=False)
    groups = [{k} for k in range(len(words))]
    for i in range(len(words)):
        for j in range(i + 1, len(words)):
            a, b = colours[labels == i], colours[labels == j]
            if np.linalg.norm(a[:, None] - b[None], axis=-1).min() <= MAX_COLOUR_DISTANCE:
                gi = next(g for g in groups if i in g)
                gj = next(g for g in groups if j in g)
                if gi is not gj:
                    gi |= gj
                    groups.remove(gj)
    return [g for g in groups if len(g) > 1]


def segment(image: np.ndarray, words: Sequence[str]) -> dict[str, np.ndarray]:
    """A mask per word: each pixel to its nearest colour; where words' shades overlap, by component.

    The cutlery's greys overlap across shades (a knife's blade is a fork's side in shadow), so the
    pixels of confusable words are joined, split into 8-connected components, and each component goes
    to the word of its brightest half (the lit top), read at the top's shades only.
    """
    label = _nearest(image, words, narrow=False)
    lum = image.astype(float).mean(-1)
    for group in _confusable(words):
        comps, n = ndimage.label(np.isin(label, list(group)), structure=np.ones((3, 3), bool))
        for k in range(1, n + 1):
            where = comps == k
            bright = where & (lum >= np.median(lum[where]))
            votes = _nearest(image[bright], words, narrow=True)
            votes = votes[np.isin(votes, list(group))]
            label[where] = np.bincount(votes).argmax() if len(votes) else -1
    return {w: label == k for k, w in enumerate(words)}


def _pixel_area(camera: Camera, us: np.ndarray, vs: np.ndarray, z: float) -> np.ndarray:
    """The table area each pixel covers at height z: an oblique view's near pixels cover less, so an
    unweighted mean of its pixels' points sits nearer the camera than the object (2 cm for a keyboard)."""
    corners = [camera.table_points(us + du, vs + dv, z) for du, dv in ((-0.5, -0.5), (0.5, -0.5), (0.5, 0.5),
                                                                        (-0.5, 0.5))]
    x, y = np.stack([c[..., 0] for c in corners]), np.stack([c[..., 1] for c in corners])
    return 0.5 * np.abs((x * np.roll(y, -1, 0) - np.roll(x, -1, 0) * y).sum(0))


def _blob(word: str, mask: np.ndarray, camera: Camera) -> Blob:
    vs, us = np.nonzero(mask)
    z = READ_HEIGHT * _top(word)
    pts, area = camera.table_points(us, vs, z), _pixel_area(camera, us, vs, z)
    keep = np.isfinite(pts).all(-1) & np.isfinite(area)
    centre, axis = planar_reading(pts[keep], area[keep]) if keep.any() else (np.full(2, np.nan), None)
    return Blob(word, mask, int(mask.sum()), centre, axis)


def _split_touching(comp: np.ndarray, single: float) -> list[np.ndarray] | None:
    """A component of two touching instances, split at its waist, or None where it shows none.

    Two fruit drawn touching make one blob with a waist: eroded far enough (its distance transform cut
    ever higher) it falls into two cores, and each pixel goes to its nearest (`split_merged`, as the
    matcher splits touching regions). One blob drawn twice as large never falls apart, and stays unsure.
    """
    edt = ndimage.distance_transform_edt(comp)
    for depth in np.arange(1.0, float(edt.max()), 0.5):
        parts = split_merged([describe("", 0, comp, edt > depth)], 2, min_area=SPECKLE_PX)
        if len(parts) == 2:
            return [p.region for p in parts] if min(p.area for p in parts) >= SOLID_SHARE * single else None
    return None


def _verdict(areas: list[int], expected: int, single: float) -> str:
    solid = [a for a in areas if a >= SOLID_SHARE * single]
    if len(solid) == expected:
        return "ok"
    if len(solid) > expected:
        return "drawn twice"
    if solid and max(solid) >= MERGED_SHARE * single:
        return "unsure"
    return "left out"


def read_instances(image: np.ndarray, expected: dict[str, tuple[int, float]], camera: Camera,
                   table_size: tuple[float, float]) -> Reading:
    """The instances of each word in `image`: expected is word -> (instances, one instance's area in px).

    The oblique camera sees the room beyond the table, nine levels from the keyboard's colour: a word is
    read only where the camera sees the table up to the word's height (`sees_table`), and a component
    with under ON_TABLE_SHARE of its pixels over the table top (a rim of room over its far edge) is the room.
    """
    words = list(expected)
    masks = segment(image, words)
    top = sees_table(camera, table_size, 0.0, margin=0.0)
    out = Reading()
    for word in words:
        seen = masks[word] & sees_table(camera, table_size, _top(word))
        labels, n = ndimage.label(seen, structure=np.ones((3, 3), bool))
        comps = [labels == k for k in range(1, n + 1)]
        comps = [c for c in comps if c.sum() >= SPECKLE_PX and (c & top).sum() >= ON_TABLE_SHARE * c.sum()]
        count, single = expected[word]
        out.verdict[word] = _verdict([int(c.sum()) for c in comps], count, single)
        if out.verdict[word] == "unsure":  # one short, with a component the size of two: touching ones?
            comps.sort(key=lambda c: -int(c.sum()))
            parts = _split_touching(comps[0], single)
            if parts is not None:
                comps = parts + comps[1:]
                out.verdict[word] = _verdict([int(c.sum()) for c in comps], count, single)
        solid = sorted((c for c in comps if c.sum() >= SOLID_SHARE * single), key=lambda c: -int(c.sum()))
        out.blobs[word] = [_blob(word, c, camera) for c in solid]
    for group in _confusable(words):
        said = {out.verdict[words[k]] for k in group}
        if {"left out", "drawn twice"} <= said:
            out.verdict.update({words[k]: "unsure" for k in group if out.verdict[words[k]] != "ok"})
    return out


def expected_counts(scene: Scene) -> dict[str, tuple[int, float]]:
    """word -> (instances, their median visible area in px) in a scene: what a reading of its goal expects."""
    return {w: (len(ms), float(np.median([m.sum() for m in ms]))) for w, ms in scene.masks.items()}


def object_reading(obj: SceneObject) -> tuple[np.ndarray, float | None]:
    """(footprint centre, long axis mod pi) of an object where it stands: what a reading of it should give."""
    return planar_reading(footprint(obj))


def pair_up(a: Sequence[np.ndarray], b: Sequence[np.ndarray]) -> list[tuple[int, int]]:
    """The one-to-one pairing of two point lists with the least summed distance (Hungarian)."""
    from scipy.optimize import linear_sum_assignment

    if not len(a) or not len(b):
        return []
    cost = np.array([[float(np.linalg.norm(p - q)) for q in b] for p in a])
    rows, cols = linear_sum_assignment(cost)
    return list(zip(rows.tolist(), cols.tolist(), strict=True))
