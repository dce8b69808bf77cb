"""The matcher's tunables: one frozen `MatchConfig`, read by every phase of `paca.matching.match`.

Each field says in one line what it sets; why the defaults are what they are (the benchmark figures
behind them) is in bench/RESULTS.md, "Matcher settings: why these values".
"""

from __future__ import annotations

from dataclasses import dataclass

from paca.limits import MAX_INSTANCES_PER_WORD
from paca.matching.order import OrderConfig
from paca.matching.track import TrackConfig


@dataclass(frozen=True)
class MatchConfig:
    """Tunables of the matcher; the defaults suit 128-512 px images of a table seen from ~0.3-1 m."""

    min_area: int | None = None  # a fixed smallest component in pixels, instead of the share and floor below
    min_area_share: float = 0.001  # smallest component, as a share of the frame's short side squared
    min_area_floor: int = 20  # smallest component in pixels, whatever the share gives
    max_instances_per_word: int | None = MAX_INSTANCES_PER_WORD  # past this many, a word's smallest are too many
    shared_pick_m: float = 0.01  # two entries' picks closer than this (metres) are one object's
    grip_clearance_m: float = 0.012  # a pick this close to another object's footprint moves away along its own
    travel_weight: float = 0.05  # assignment cost per frame diagonal of travel (paca.matching.assign)
    core_weight: float = 0.5  # weight of the cores' residual beside the outlines' in a planar fit
    pixel_tolerance: float = 2.0  # pixels within which a planar fit counts a point as matched (its fitness)
    size_ratio: float = 1.5  # 3-DoF: outline areas further apart than this fit centroid on centroid (fit_planar)
    max_points: int = 2000  # outline points a planar fit uses at most
    table_margin_px: int = 3  # table pixels keep this far from every region (soft mask edges)
    depth_threshold: float = 0.005  # metres: a table pixel within this of the aligned goal depth fits it
    min_table_fit: float = 0.2  # share of table pixels the aligned goal depth must fit within depth_threshold
    plane_threshold: float = 0.004  # metres: RANSAC inlier distance of the table plane
    min_depth_points: int = 30  # depth readings an instance needs for a metric fit ...
    min_depth_share: float = 0.5  # ... or this share of its pixels if that is fewer ...
    min_depth_floor: int = 8  # ... but never fewer than this
    voxel: float = 0.002  # metres: ICP's voxel down-sampling of the point clouds (6-DoF)
    footprint_cell: float = 0.0015  # metres: side of a footprint's cell on the table plane
    split_jump: float = 0.01  # metres: a depth step this large splits touching instances of one word
    twin_share: float = 0.1  # 6-DoF: fits within this share of the best residual are one reading (smallest turn)
    neighbour_rise: float = 1.5  # 6-DoF: goal points over this many times the real top are a neighbour's ...
    neighbour_margin_m: float = 0.02  # ... and over the real top by at least this (metres; spatial.stand_scale)
    max_stand_rescale: float = 0.3  # 6-DoF: a goal instance slides along its rays at most this share to stand as tall
    stand_top_ratio: float = 1.5  # ... and only where its top and the real one's are within this ratio
    support_share: float = 0.5  # a goal instance is placeable with real table under this share of its footprint
    support_drop: float = 0.03  # metres below the table plane that still count as table (or an object on it)
    seed: int = 0  # RANSAC's seed (table plane, depth alignment): the same input gives the same plan
    track: TrackConfig = TrackConfig()  # following instances across looks (paca.matching.track)
    order: OrderConfig = OrderConfig()  # places, order and steps of the plan (paca.matching.order)


def area_floor(cfg: MatchConfig, shape: tuple[int, int], detail: float = 1.0) -> int:
    """The smallest component, in pixels, that counts as an instance in a frame of `shape` (see MatchConfig).

    The floor counts the model's pixels: masks drawn at `detail` model pixels per frame pixel (below 1:
    a 64 px model's regions on an 848x480 frame) need `min_area_floor` of those, as a speck the model
    draws is as large as its pixels, not the camera's.
    """
    if cfg.min_area is not None:
        return cfg.min_area
    floor = cfg.min_area_floor / min(1.0, detail) ** 2
    return max(round(floor), round(cfg.min_area_share * min(shape) ** 2))
