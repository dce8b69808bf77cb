"""Instances of one word: connected components of its region, each with a shape descriptor."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np
from scipy import ndimage

from paca.matching.symmetry import symmetry_order


@dataclass
class Footprint:
    """Metric shape of an instance seen from above: its lifted points projected on the table plane.

    `shape` describes the footprint rasterised at `cell` metres per pixel (so its area, extents, moments
    and core are those of the object on the table, free of the camera's perspective); `height` is the
    object's top (95th percentile of the lifted points' heights above the table), metres. `origin` is
    where raster pixel (0, 0) lies on the table plane, in its in-plane axes (e1, e2), metres.
    """

    shape: Instance
    cell: float
    height: float
    origin: np.ndarray = field(default_factory=lambda: np.zeros(2))

    @property
    def centre(self) -> np.ndarray:
        """The footprint's centroid on the table plane, (e1, e2) metres."""
        return self.origin + self.shape.centroid * self.cell

    @property
    def area(self) -> float:
        """Footprint area, square metres."""
        return self.shape.area * self.cell**2

    @property
    def extent(self) -> np.ndarray:
        """Footprint extents along and across its principal axis, metres."""
        return self.shape.extent * self.cell


@dataclass
class Instance:
    """One connected component of a word's region, with its core and pose-free shape statistics.

    Pixel coordinates are (u, v) = (column, row). `angle` is the principal axis direction in the image,
    defined up to pi; `core_offset` is the core centroid in the principal frame over sqrt(area), in
    absolute values so that it does not depend on that pi ambiguity. `extent` is the length and width
    along and across the principal axis (exact for a uniform bar, see principal_extents), in pixels.
    `footprint` is the metric top view, when depth can give one (the matcher fills it in 6-DoF).
    `detail` is set by the matcher before `symmetry` is first read, from the request's `region_scale`.

    `mask` and `core_mask` cover the component's bounding box only, whose top-left pixel is `origin`
    (row, column) of a `frame` (height, width): an instance costs its box, not the frame. `region` and
    `core` are the masks on the whole frame; they allocate it, so the matcher never asks for them.
    """

    word: str
    index: int
    mask: np.ndarray
    core_mask: np.ndarray
    origin: tuple[int, int]
    frame: tuple[int, int]
    area: int
    centroid: np.ndarray
    covariance: np.ndarray
    angle: float
    elongation: float
    hu: np.ndarray
    core_fraction: float
    core_offset: np.ndarray
    extent: np.ndarray = field(default_factory=lambda: np.zeros(2))
    footprint: Footprint | None = None
    detail: float = 1.0  # the model's pixels per frame pixel the outline was drawn at (paca.matching.symmetry)

    @property
    def window(self) -> tuple[slice, slice]:
        """The bounding box as slices of a frame-sized array (a depth image)."""
        (v0, u0), (h, w) = self.origin, self.mask.shape
        return slice(v0, v0 + h), slice(u0, u0 + w)

    def _full(self, mask: np.ndarray) -> np.ndarray:
        out = np.zeros(self.frame, dtype=bool)
        out[self.window] = mask
        return out

    @property
    def region(self) -> np.ndarray:
        """The region on the whole frame (allocates it)."""
        return self._full(self.mask)

    @property
    def core(self) -> np.ndarray:
        """The core on the whole frame (allocates it)."""
        return self._full(self.core_mask)

    def _points(self, mask: np.ndarray) -> np.ndarray:
        vv, uu = np.nonzero(mask)
        return np.stack([uu + self.origin[1], vv + self.origin[0]], axis=1).astype(np.float64)

    @property
    def pixels(self) -> np.ndarray:
        """All region pixels as (N, 2) float [u, v] (frame pixels)."""
        return self._points(self.mask)

    @property
    def core_pixels(self) -> np.ndarray:
        """Core pixels as (N, 2) float [u, v] (frame pixels)."""
        return self._points(self.core_mask)

    @cached_property
    def symmetry(self) -> int:
        """Rotational symmetry order of the region's outline (paca.matching.symmetry), measured once."""
        return symmetry_order(self.mask, self.elongation, detail=self.detail)

    def contains(self, u: int, v: int) -> bool:
        """Whether frame pixel (u, v) is in the region."""
        (v0, u0), (h, w) = self.origin, self.mask.shape
        return v0 <= v < v0 + h and u0 <= u < u0 + w and bool(self.mask[v - v0, u - u0])

    def intersection(self, other: Instance) -> int:
        """Region pixels shared with another instance of the same frame, counted on the boxes' overlap."""
        (a0, b0), (c0, d0) = self.origin, other.origin
        v0, u0 = max(a0, c0), max(b0, d0)
        v1 = min(a0 + self.mask.shape[0], c0 + other.mask.shape[0])
        u1 = min(b0 + self.mask.shape[1], d0 + other.mask.shape[1])
        if v0 >= v1 or u0 >= u1:
            return 0
        return int(np.count_nonzero(self.mask[v0 - a0:v1 - a0, u0 - b0:u1 - b0]
                                    & other.mask[v0 - c0:v1 - c0, u0 - d0:u1 - d0]))


def principal_extents(cov: np.ndarray) -> np.ndarray:
    """Length and width along and across the principal axis of a raster of unit pixels.

    sqrt(12 * eigenvalue + 1): a bar of L x W pixels has centre variances (L^2 - 1) / 12 and (W^2 - 1) / 12.
    """
    evals = np.linalg.eigvalsh(cov)
    return np.sqrt(12.0 * np.clip(evals[::-1], 0.0, None) + 1.0)


def principal_axes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Centroid, covariance, principal angle (mod pi) and elongation sqrt(l2/l1) of a 2-D point set."""
    centroid = points.mean(axis=0)
    d = points - centroid
    cov = d.T @ d / max(len(points), 1)
    angle = 0.5 * math.atan2(2.0 * cov[0, 1], cov[0, 0] - cov[1, 1])
    evals = np.linalg.eigvalsh(cov)
    elongation = math.sqrt(max(evals[0], 0.0) / evals[1]) if evals[1] > 1e-12 else 1.0
    return centroid, cov, angle, elongation


def _log_hu(mask: np.ndarray) -> np.ndarray:
    hu = cv2.HuMoments(cv2.moments(mask.astype(np.uint8), binaryImage=True)).ravel()
    return -np.sign(hu) * np.log10(np.abs(hu) + 1e-30)


def describe(
    word: str,
    index: int,
    region: np.ndarray,
    core: np.ndarray,
    origin: tuple[int, int] = (0, 0),
    frame: tuple[int, int] | None = None,
) -> Instance:
    """Build an Instance from one component's region and core masks.

    The masks may be a window of the frame starting at `origin` (row, column) of a `frame` (height,
    width; default: the masks' own shape); the instance keeps the region's bounding box only.
    """
    region = np.asarray(region, dtype=bool)
    frame = tuple(region.shape) if frame is None else tuple(frame)
    rows, cols = np.flatnonzero(region.any(axis=1)), np.flatnonzero(region.any(axis=0))
    r0, r1 = (int(rows[0]), int(rows[-1]) + 1) if len(rows) else (0, 0)
    c0, c1 = (int(cols[0]), int(cols[-1]) + 1) if len(cols) else (0, 0)
    box = (slice(r0, r1), slice(c0, c1))
    region = region[box].copy()  # a copy: a view would keep the caller's frame alive
    core = np.asarray(core, dtype=bool)[box] & region
    v0, u0 = origin[0] + r0, origin[1] + c0
    vv, uu = np.nonzero(region)
    pts = np.stack([uu + u0, vv + v0], axis=1).astype(np.float64)
    centroid, cov, angle, elongation = principal_axes(pts)
    core_area = int(core.sum())
    offset = np.zeros(2)
    if core_area:
        cv_, cu = np.nonzero(core)
        rel = np.array([(cu + u0).mean(), (cv_ + v0).mean()]) - centroid
        c, s = math.cos(angle), math.sin(angle)
        offset = np.abs(np.array([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]])) / math.sqrt(len(pts))
    return Instance(
        word=word,
        index=index,
        mask=region,
        core_mask=core,
        origin=(v0, u0),
        frame=frame,
        area=len(pts),
        centroid=centroid,
        covariance=cov,
        angle=angle,
        elongation=elongation,
        hu=_log_hu(region),
        core_fraction=core_area / len(pts),
        core_offset=offset,
        extent=principal_extents(cov),
    )


def split_instances(
    word: str, region: np.ndarray, core: np.ndarray | None, min_area: int = 20, max_instances: int | None = None
) -> list[Instance]:
    """Connected components (8-connected) of `region` at least `min_area` pixels, in raster order.

    Specks smaller than min_area are attention noise, not objects; they are dropped. With
    `max_instances`, only that many of the largest are kept (see capped_instances).
    """
    return capped_instances(word, region, core, min_area, max_instances)[0]


def capped_instances(
    word: str, region: np.ndarray, core: np.ndarray | None, min_area: int = 20, max_instances: int | None = None
) -> tuple[list[Instance], list[int]]:
    """split_instances, and the areas of the components past `max_instances` (largest first).

    A hostile mask can hold thousands of components; only the `max_instances` largest (ties: raster
    order) are described, in raster order, each on its bounding box, so the work is one labelling of
    the frame plus the kept objects' boxes.
    """
    region = np.asarray(region, dtype=bool)
    core = None if core is None else np.asarray(core, dtype=bool)
    _, labels, stats, _ = cv2.connectedComponentsWithStats(region.astype(np.uint8), connectivity=8)
    areas = stats[:, cv2.CC_STAT_AREA]
    big = [label for label in range(1, len(stats)) if areas[label] >= min_area]
    kept, past = big, []
    if max_instances is not None and len(big) > max_instances:
        by_size = sorted(big, key=lambda label: -areas[label])  # stable: equal areas keep raster order
        kept, past = sorted(by_size[:max_instances]), by_size[max_instances:]
    out: list[Instance] = []
    for label in kept:
        x, y, w, h = (int(v) for v in stats[label, :4])
        comp = labels[y:y + h, x:x + w] == label
        comp_core = np.zeros_like(comp) if core is None else core[y:y + h, x:x + w] & comp
        out.append(describe(word, len(out), comp, comp_core, (y, x), region.shape))
    return out, [int(areas[label]) for label in past]


def _pieces(mask: np.ndarray, min_area: int, share: float) -> np.ndarray | None:
    """4-connected pieces of `mask` of at least max(min_area, share x the largest), labelled 1..n; None if < 2."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=4)
    if count < 3:
        return None
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = [i + 1 for i in np.argsort(-areas) if areas[i] >= max(min_area, share * areas.max())]
    if len(keep) < 2:
        return None
    out = np.zeros(labels.shape, np.int32)
    for new, old in enumerate(keep, start=1):
        out[labels == old] = new
    return out


def depth_pieces(region: np.ndarray, depth: np.ndarray, jump: float) -> np.ndarray:
    """Region pixels with depth whose 8 neighbours in the region are all within `jump` of them.

    Where one object hides part of another the depth steps by centimetres, while a single object's
    surface is continuous, so removing the step pixels leaves one piece per object.
    """
    valid = region & np.isfinite(depth) & (depth > 0)
    z = np.where(valid, depth, 0.0)
    h, w = z.shape
    edge = np.zeros_like(valid)
    for dv, du in ((1, 0), (0, 1), (1, 1), (1, -1)):
        a = (slice(0, h - dv), slice(max(0, -du), w - max(0, du)))
        b = (slice(dv, h), slice(max(0, du), w - max(0, -du)))
        step = valid[a] & valid[b] & (np.abs(z[a] - z[b]) > jump)
        edge[a] |= step
        edge[b] |= step
    return valid & ~edge


def merged_seeds(
    inst: Instance, depth: np.ndarray | None, min_area: int = 20, jump: float = 0.01, share: float = 0.2
) -> np.ndarray | None:
    """Seeds (labels 1..n, on the instance's box) of n >= 2 objects merged into one component, or None.

    First the core: it is the eroded centre of each object, so two touching objects usually have two
    cores. Then, with metric `depth`, the pieces left after cutting at depth steps above `jump` (one
    object in front of another). A piece counts when it is at least `share` of the largest, so a
    mug handle or a speck does not make an object.
    """
    seeds = _pieces(inst.core_mask, min_area, share)
    if seeds is None and depth is not None:
        seeds = _pieces(depth_pieces(inst.mask, depth[inst.window], jump), min_area, share)
    return seeds


def split_merged(
    instances: list[Instance],
    wanted: int,
    depth: np.ndarray | None = None,
    min_area: int = 20,
    jump: float = 0.01,
) -> list[Instance]:
    """Split components that hold several touching objects until there are `wanted` instances (if possible).

    Used when the other side shows more instances of the word than this one: same-word objects that
    touch in the image form one connected component. The largest splittable component goes first; its
    pixels go to the nearest seed (merged_seeds). Indices stay split_instances': a split component's
    largest part keeps its index, the other parts are appended after the last instance.
    """
    out = list(instances)
    tried: set[int] = set()
    while len(out) < wanted:
        candidates = [(inst.area, i) for i, inst in enumerate(out) if id(inst) not in tried]
        if not candidates:
            break
        _, i = max(candidates)
        inst = out[i]
        tried.add(id(inst))
        seeds = merged_seeds(inst, depth, min_area, jump)
        if seeds is None:
            continue
        n = min(int(seeds.max()), wanted - len(out) + 1)
        seeds[seeds > n] = 0
        _, (iv, iu) = ndimage.distance_transform_edt(seeds == 0, return_indices=True)
        owner = seeds[iv, iu]
        parts = [inst.mask & (owner == s) for s in range(1, n + 1)]
        if any(p.sum() < min_area for p in parts):
            continue
        parts.sort(key=lambda p: -int(p.sum()))
        at = (inst.origin, inst.frame)
        out[i] = describe(inst.word, inst.index, parts[0], inst.core_mask & parts[0], *at)
        out += [describe(inst.word, len(out) + k, p, inst.core_mask & p, *at) for k, p in enumerate(parts[1:])]
    return out
