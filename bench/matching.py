"""Matching benchmark (PACA step 4): association accuracy and transform error on synthetic scene pairs.

Two settings, each over the paper's dining, fruit and office object sets (rotating by seed, with a
second fork / orange / pen in every other scene of a set, on top of the fruit set's two apples; same-word
instances differ in size by at least 15% so that ground-truth identity is observable):

    3-DoF  top-down camera, metric 3dof mode (real depth + intrinsics, so errors are in mm)
    6-DoF  oblique camera tilted 40-50 degrees, 6dof mode; the goal depth is the goal scene's metric
           depth put through a random affine map and normalised to [0, 1], as Marigold gives it
           (goal_depth_kind="relative"); the matcher has to recover scale and shift from the table

Level 0 feeds the matcher oracle representations (region = the true visible mask, core = the region
eroded by 3 px); levels 1-3 degrade both sides (smooth boundary noise, per-instance erosion or
dilation, spurious blobs, and in 6-DoF D405-like depth noise and holes on the real depth).

Metrics per setting and level:
    acc      matching accuracy as in the paper: per pair, the share of real instances whose assigned
             goal instance is the right one by ground truth (a lost or unmatched instance counts as
             wrong), averaged over pairs
    t        translation error (mm) of the recovered transform vs the true one, at the object's origin
             at half height, over correctly associated instances
    r        rotation error (degrees), same instances; round objects are excluded (their turn is not
             observable) and count as rotation-successes; objects whose silhouette is half-turn
             symmetric (book, pen, stapler) are scored modulo 180 degrees, the half-turn flips counted
    succ     share of all real instances associated correctly with t < 1 cm and r < 5 degrees
    unm      real instances that got no match at all

    python bench/matching.py                 # 200 pairs per setting, levels 0-3 (~15 min on 2 cores)
    python bench/matching.py --pairs 20      # quick run
    python bench/matching.py --markdown      # the table as markdown
"""

from __future__ import annotations

import argparse
import itertools
import math
import multiprocessing as mp
import os
import platform
import time
from dataclasses import dataclass

import cv2
import numpy as np

from paca.errors import InputError
from paca.limits import MODES
from paca.matching import MatchConfig, area_floor, match, split_instances, whole_moves
from paca.scenes import (
    SETS,
    DepthNoise,
    Scene,
    build_object,
    make_goal_pair,
    oblique_camera,
    render,
    top_down_camera,
)

SEED0 = 10_000
SET_CYCLE = ("dining", "fruit", "office")
DUPLICATE = {"dining": "fork", "fruit": "orange", "office": "pen"}
# Object sizes vary by +-20%, and same-word instances differ in size by at least 15%, so that which is which
# is observable from the masks: at 8% (the tests' gap) the side walls a top-down camera sees on tall objects
# away from the image centre change an instance's image area by more than its size does.
SIZE_JITTER = 0.2
MIN_SCALE_GAP = 0.15
MIN_VISIBLE = 0.9
CORE_ERODE_PX = 3
SETTINGS = MODES
TARGETS = {"acc": 0.99, "t_med_mm": 5.0, "r_med_deg": 2.0}


@dataclass(frozen=True)
class Level:
    """How far the representations (and, in 6-DoF, the real depth) are from the oracle."""

    jitter_px: float = 0.0  # amplitude (1 sigma) of smooth boundary noise
    grow_px: float = 0.0  # each instance eroded or dilated by a uniform amount in [-grow, grow]
    blob_rate: float = 0.0  # expected spurious blobs per word and side
    blob_radius_px: tuple[float, float] = (0.0, 0.0)
    depth: DepthNoise | None = None  # on the real depth, 6-DoF only

    def describe(self) -> str:
        if self == Level():
            return "oracle: region = true visible mask, core = region eroded 3 px; clean real depth"
        parts = [
            f"boundary noise {self.jitter_px:g} px (smooth, sigma 3 px)",
            f"erode/dilate up to {self.grow_px:g} px",
        ]
        if self.blob_rate:
            lo, hi = self.blob_radius_px
            parts.append(f"{self.blob_rate:g} spurious blobs/word/side (radius {lo:g}-{hi:g} px)")
        if self.depth is not None:
            d = self.depth
            parts.append(
                f"6-DoF real depth: DepthNoise(sigma={d.sigma_coeff:g}*z^2, edge dropout {d.edge_dropout:g}, "
                f"holes {d.spot_rate:g}/px)"
            )
        return "; ".join(parts)


LEVELS: tuple[Level, ...] = (
    Level(),
    Level(jitter_px=0.7, grow_px=1.0, depth=DepthNoise()),
    Level(
        jitter_px=1.2,
        grow_px=2.0,
        blob_rate=0.3,
        blob_radius_px=(2.0, 5.0),
        depth=DepthNoise(sigma_coeff=0.01, edge_dropout=0.8, spot_rate=2e-3),
    ),
    Level(
        jitter_px=2.0,
        grow_px=3.0,
        blob_rate=0.6,
        blob_radius_px=(3.0, 7.0),
        depth=DepthNoise(sigma_coeff=0.015, edge_dropout=0.9, spot_rate=5e-3),
    ),
)


# --- scenes ------------------------------------------------------------------------------------------------


def words_for(k: int) -> tuple[str, list[str]]:
    """Object set and word list of pair k: sets rotate, every other scene of a set has one word twice more."""
    name = SET_CYCLE[k % len(SET_CYCLE)]
    words = list(SETS[name])
    if (k // len(SET_CYCLE)) % 2 == 1:
        words.append(DUPLICATE[name])
    return name, words


def _scales_apart(scales: dict[str, list[float]]) -> bool:
    for vals in scales.values():
        vals = sorted(vals)
        if any(b - a < MIN_SCALE_GAP for a, b in itertools.pairwise(vals)):
            return False
    return True


def _predicted_scales(words: list[str], seed: int) -> dict[str, list[float]]:
    """The sizes make_scene will draw for `seed` (it builds the objects first, in word order)."""
    rng = np.random.default_rng(seed)
    out: dict[str, list[float]] = {}
    for w in words:
        out.setdefault(w, []).append(build_object(w, len(out.get(w, [])), rng, SIZE_JITTER).extra["scale"])
    return out


def camera_for(setting: str, seed: int, size: int):
    if setting == "3dof":
        return top_down_camera(size)
    tilt = float(np.random.default_rng([seed, 77]).uniform(40.0, 50.0))
    return oblique_camera(size, tilt_deg=tilt, distance=0.45)


def make_pair(setting: str, k: int, size: int) -> tuple[str, Scene, Scene, list]:
    """Seeded (set name, real, goal, truth); same-word instances at least MIN_SCALE_GAP apart in size."""
    name, words = words_for(k)
    for attempt in range(50):
        seed = SEED0 + k + 100_000 * attempt
        if not _scales_apart(_predicted_scales(words, seed)):
            continue
        try:
            real, goal, truth = make_goal_pair(
                words,
                camera=camera_for(setting, seed, size),
                seed=seed,
                size_jitter=SIZE_JITTER,
                min_visible=MIN_VISIBLE,
            )
        except ValueError:  # no layout at that seed
            continue
        actual: dict[str, list[float]] = {}
        for o in real.objects:
            actual.setdefault(o.word, []).append(o.extra["scale"])
        if _scales_apart(actual):
            return name, real, goal, truth
    raise RuntimeError(f"no usable scene for pair {k} ({setting})")


def half_turn_symmetric_kinds(words: set[str]) -> set[str]:
    """Kinds that are not round but whose top-down silhouette is the same after a half turn about its centroid.

    Oracle masks carry nothing else, so their turn is observable only modulo 180 degrees.
    """
    cam = top_down_camera(512, height=0.4)
    out = set()
    for w in sorted(words):
        obj = build_object(w, 0, np.random.default_rng(0), 0.0)
        if obj.symmetric:
            continue
        a = (render(cam, [obj]).ids == 0).astype(np.uint8)
        b = np.ascontiguousarray(a[::-1, ::-1])
        va, ua = np.nonzero(a)
        vb, ub = np.nonzero(b)
        shift = np.float32([[1, 0, ua.mean() - ub.mean()], [0, 1, va.mean() - vb.mean()]])
        b = cv2.warpAffine(b, shift, (a.shape[1], a.shape[0]), flags=cv2.INTER_NEAREST)
        if (a & b).sum() / (a | b).sum() >= 0.98:
            out.add(w)
    return out


# --- representations ---------------------------------------------------------------------------------------


def _smooth_noise(shape: tuple[int, int], rng: np.random.Generator, sigma: float = 3.0) -> np.ndarray:
    field = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), sigma)
    return field / max(float(field.std()), 1e-6)


def degrade_mask(mask: np.ndarray, level: Level, rng: np.random.Generator) -> np.ndarray:
    """Mask with a wobbly boundary and eroded or dilated, via a signed distance field plus smooth noise."""
    if level.jitter_px == 0 and level.grow_px == 0:
        return mask.copy()
    h, w = mask.shape
    vv, uu = np.nonzero(mask)
    pad = math.ceil(level.grow_px + 4 * level.jitter_px) + 4
    v0, v1 = max(vv.min() - pad, 0), min(vv.max() + pad + 1, h)
    u0, u1 = max(uu.min() - pad, 0), min(uu.max() + pad + 1, w)
    m = mask[v0:v1, u0:u1].astype(np.uint8)
    inside = cv2.distanceTransform(m, cv2.DIST_L2, 5)
    outside = cv2.distanceTransform(1 - m, cv2.DIST_L2, 5)
    sdf = np.where(m > 0, inside - 0.5, 0.5 - outside)
    grow = float(rng.uniform(-level.grow_px, level.grow_px))
    field = sdf + grow + level.jitter_px * _smooth_noise(m.shape, rng)
    out = np.zeros_like(mask)
    out[v0:v1, u0:u1] = field > 0
    return out


def representation(scene: Scene, level: Level, rng: np.random.Generator) -> dict[str, dict[str, np.ndarray]]:
    """R(w) per word: region = union of (degraded) instance masks plus spurious blobs, core = region eroded."""
    kernel = np.ones((2 * CORE_ERODE_PX + 1,) * 2, np.uint8)
    h, w = scene.depth.shape
    out = {}
    for word, masks in scene.masks.items():
        region = np.zeros((h, w), dtype=bool)
        for m in masks:
            if m.any():
                region |= degrade_mask(m, level, rng)
        if level.blob_rate > 0:
            canvas = region.astype(np.uint8)
            for _ in range(int(rng.poisson(level.blob_rate))):
                centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
                axes = tuple(round(rng.uniform(*level.blob_radius_px)) for _ in range(2))
                cv2.ellipse(canvas, centre, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
            region = canvas.astype(bool)
        core = cv2.erode(region.astype(np.uint8), kernel).astype(bool)
        out[word] = {"region": region, "core": core}
    return out


def relative_goal_depth(depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Goal metric depth -> random affine map -> normalised to [0, 1] (Marigold-like); no reading = far (1)."""
    valid = depth > 0
    d = float(rng.uniform(0.3, 3.0)) * depth.astype(np.float64) + float(rng.uniform(-1.0, 1.0))
    rel = (d - d[valid].min()) / np.ptp(d[valid])
    return np.where(valid, rel, 1.0)


def region_labels(scene: Scene, word: str, regions: list[np.ndarray]) -> list[tuple[int, int]]:
    """Per matcher instance region: (the true instance it overlaps most or -1, that overlap), from the true masks."""
    labels = []
    for region in regions:
        overlaps = [int((region & m).sum()) for m in scene.masks[word]]
        best = int(np.argmax(overlaps))
        labels.append((best if overlaps[best] > 0 else -1, overlaps[best]))
    return labels


def component_labels(scene: Scene, word: str, rep: dict[str, np.ndarray], min_area: int) -> list[tuple[int, int]]:
    """Labels of the instances `split_instances` finds, for a pair the matcher refused."""
    return region_labels(scene, word, [i.region for i in split_instances(word, rep["region"], rep["core"], min_area)])


# --- one pair ----------------------------------------------------------------------------------------------


def rotation_error_deg(a: np.ndarray, b: np.ndarray) -> float:
    r = a[:3, :3].T @ b[:3, :3]
    return math.degrees(math.acos(float(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))))


def evaluate(
    setting: str, real: Scene, goal: Scene, truth: list, level: Level, seed: int, li: int, half_turn: set[str]
) -> dict:
    """Run the matcher on one pair at one level; per real instance: correct, matched, errors."""
    cfg = MatchConfig()
    rep_r = representation(real, level, np.random.default_rng([seed, li, 1]))
    rep_g = representation(goal, level, np.random.default_rng([seed, li, 2]))
    depth = real.depth_clean
    if setting == "6dof" and level.depth is not None:
        depth = level.depth.apply(real.depth_clean, np.random.default_rng([seed, li, 3]))
    kwargs: dict = {"real_depth": depth, "intrinsics": real.intrinsics}
    if setting == "6dof":
        kwargs["goal_depth"] = relative_goal_depth(goal.depth_clean, np.random.default_rng([seed, 4]))
        kwargs["goal_depth_kind"] = "relative"
    error = ""
    try:
        res = match(rep_g, rep_r, mode=setting, config=cfg, **kwargs)
        objects = res.objects
        # Score the instances the matcher used (it may split touching objects), each named by the true masks.
        lab_r = {w: region_labels(real, w, res.instance_regions["real"].get(w, [])) for w in rep_r}
        lab_g = {w: region_labels(goal, w, res.instance_regions["goal"].get(w, [])) for w in rep_g}
    except InputError as exc:
        objects, error = [], str(exc)
        floor = area_floor(cfg, real.rgb.shape[:2])
        lab_r = {w: component_labels(real, w, rep, floor) for w, rep in rep_r.items()}
        lab_g = {w: component_labels(goal, w, rep, floor) for w, rep in rep_g.items()}
    by_real = {(m.word, m.instance): m for m in whole_moves(objects)}  # a swap's two moves as one
    rows = []
    for index, obj in enumerate(real.objects):
        w, i = obj.word, obj.instance
        # The matcher instances that are this object, largest overlap first; the largest matched one counts.
        comps = sorted((c for c, (lab, _) in enumerate(lab_r[w]) if lab == i), key=lambda c: -lab_r[w][c][1])
        matched = [by_real[(w, c)] for c in comps if (w, c) in by_real]
        row = {"word": w, "matched": bool(matched), "correct": False, "t_mm": None, "r_deg": None, "flip": False}
        if matched:
            m = matched[0]
            gl = lab_g[w]
            row["correct"] = m.goal_instance < len(gl) and gl[m.goal_instance][0] == i
            if row["correct"]:
                gt = truth[index].camera_transform
                centre = real.poses[w][i].camera_from_object @ np.array([0.0, 0.0, obj.top / 2.0, 1.0])
                row["t_mm"] = 1000.0 * float(np.linalg.norm((m.transform @ centre)[:3] - (gt @ centre)[:3]))
                if not obj.symmetric:
                    r = rotation_error_deg(m.transform, gt)
                    if w in half_turn:
                        row["flip"] = r > 90.0
                        r = min(r, 180.0 - r)
                    row["r_deg"] = r
        rows.append(row)
    return {"rows": rows, "error": error}


def run_pair(task: tuple[str, int, int, tuple[int, ...], frozenset]) -> tuple[str, int, str, list[dict]]:
    setting, k, size, level_ids, half_turn = task
    name, real, goal, truth = make_pair(setting, k, size)
    out = [evaluate(setting, real, goal, truth, LEVELS[li], real.seed, li, set(half_turn)) for li in level_ids]
    return setting, k, name, out


# --- aggregation and printing ------------------------------------------------------------------------------


def summarise(pairs: list[tuple[str, dict]]) -> dict:
    """pairs: (set name, evaluate() output) -> the table row's numbers."""
    per_pair = [sum(r["correct"] for r in ev["rows"]) / len(ev["rows"]) for _, ev in pairs]
    per_set: dict[str, list[float]] = {}
    for (name, _), a in zip(pairs, per_pair, strict=True):
        per_set.setdefault(name, []).append(a)
    rows = [r for _, ev in pairs for r in ev["rows"]]
    t = np.array([r["t_mm"] for r in rows if r["correct"]])
    rot = np.array([r["r_deg"] for r in rows if r["correct"] and r["r_deg"] is not None])
    succ = [r["correct"] and r["t_mm"] < 10.0 and (r["r_deg"] is None or r["r_deg"] < 5.0) for r in rows]
    return {
        "pairs": len(pairs),
        "objects": len(rows),
        "acc": float(np.mean(per_pair)),
        "acc_set": {n: float(np.mean(v)) for n, v in per_set.items()},
        "t_med": float(np.median(t)) if len(t) else float("nan"),
        "t_p95": float(np.percentile(t, 95)) if len(t) else float("nan"),
        "r_med": float(np.median(rot)) if len(rot) else float("nan"),
        "r_p95": float(np.percentile(rot, 95)) if len(rot) else float("nan"),
        "r_n": len(rot),
        "succ": float(np.mean(succ)),
        "unmatched": sum(not r["matched"] for r in rows),
        "flips": sum(r["flip"] for r in rows),
        "errors": sum(bool(ev["error"]) for _, ev in pairs),
    }


def targets(s: dict) -> str:
    checks = [
        ("acc>=99%", s["acc"] >= TARGETS["acc"]),
        ("t<5mm", s["t_med"] < TARGETS["t_med_mm"]),
        ("r<2°", s["r_med"] < TARGETS["r_med_deg"]),
    ]
    return ", ".join(f"{name} {'PASS' if ok else 'FAIL'}" for name, ok in checks)


HEADER = (
    "setting",
    "level",
    "pairs",
    "objects",
    "acc",
    "acc D/F/O",
    "t med mm",
    "t p95 mm",
    "r med °",
    "r p95 °",
    "succ 1cm/5°",
    "unmatched",
    "flips",
    "oracle targets",
)


def table_rows(results: dict[tuple[str, int], dict]) -> list[list[str]]:
    out = []
    for (setting, li), s in results.items():
        sets = "/".join(f"{100 * s['acc_set'].get(n, float('nan')):.1f}" for n in SET_CYCLE)
        out.append(
            [
                "3-DoF top-down" if setting == "3dof" else "6-DoF oblique",
                str(li),
                str(s["pairs"]),
                str(s["objects"]),
                f"{100 * s['acc']:.2f}%",
                sets,
                f"{s['t_med']:.2f}",
                f"{s['t_p95']:.2f}",
                f"{s['r_med']:.2f}",
                f"{s['r_p95']:.2f}",
                f"{100 * s['succ']:.1f}%",
                str(s["unmatched"]) + (f" ({s['errors']} err)" if s["errors"] else ""),
                str(s["flips"]),
                targets(s) if li == 0 else "",
            ]
        )
    return out


def format_table(rows: list[list[str]], markdown: bool) -> str:
    if markdown:
        lines = ["| " + " | ".join(HEADER) + " |", "|" + "|".join("---" for _ in HEADER) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines)
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(HEADER)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    lines = [fmt.format(*HEADER), fmt.format(*("-" * w for w in widths))]
    lines += [fmt.format(*r) for r in rows]
    return "\n".join(lines)


NOTES = (
    "acc: paper's matching accuracy (per pair, share of real instances assigned the right goal instance; lost or "
    "unmatched = wrong), mean over pairs; D/F/O = dining/fruit/office.",
    "t, r: errors of the recovered real->goal transform vs ground truth over correctly associated instances; t at "
    "the object's origin at half height.",
    "Round objects (plate, cup, bowl, apple, orange, lemon: the library's symmetric kinds) are excluded from r and "
    "count as rotation-successes; half-turn symmetric silhouettes ({half}) are scored modulo 180° ('flips' counts "
    "half turns).",
    "succ: share of all real instances associated correctly with t < 10 mm and r < 5°. unmatched: real instances "
    "with no match.",
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=200, help="scene pairs per setting (default 200)")
    ap.add_argument("--levels", default="0,1,2,3", help="comma-separated degradation levels (default 0,1,2,3)")
    ap.add_argument("--settings", default="3dof,6dof")
    ap.add_argument("--size", type=int, default=256, help="image side in pixels (default 256)")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--markdown", action="store_true", help="print the table as markdown")
    args = ap.parse_args()
    level_ids = tuple(int(v) for v in args.levels.split(","))
    settings = [s.strip() for s in args.settings.split(",")]
    if any(s not in SETTINGS for s in settings) or any(not 0 <= li < len(LEVELS) for li in level_ids):
        ap.error(f"settings from {SETTINGS}, levels from 0..{len(LEVELS) - 1}")

    all_words = {w for k in range(2 * len(SET_CYCLE)) for w in words_for(k)[1]}
    half_turn = frozenset(half_turn_symmetric_kinds(all_words))
    tasks = [(s, k, args.size, level_ids, half_turn) for s in settings for k in range(args.pairs)]
    t0 = time.perf_counter()
    if args.workers > 1:
        with mp.get_context("fork").Pool(args.workers) as pool:
            outs = list(pool.imap(run_pair, tasks, chunksize=2))
    else:
        outs = [run_pair(t) for t in tasks]
    wall = time.perf_counter() - t0

    results: dict[tuple[str, int], dict] = {}
    for setting in settings:
        for j, li in enumerate(level_ids):
            results[(setting, li)] = summarise([(name, evs[j]) for s, _, name, evs in outs if s == setting])

    print(
        f"Matching benchmark: {args.pairs} pairs per setting, {args.size}x{args.size} px, seeds from {SEED0}, "
        f"{args.workers} worker(s), {platform.machine()} {os.cpu_count()} CPU(s)"
    )
    print("3-DoF: top-down camera at 0.6 m, metric 3dof mode (real depth + intrinsics).")
    print(
        "6-DoF: oblique camera tilted 40-50° at 0.45 m, 6dof mode, goal depth relative (random affine, normalised "
        "to [0, 1])."
    )
    print("Levels (both sides' representations degraded alike):")
    for li in level_ids:
        print(f"  {li}: {LEVELS[li].describe()}")
    print()
    print(format_table(table_rows(results), args.markdown))
    print()
    for note in NOTES:
        print(("- " if args.markdown else "") + note.format(half=", ".join(sorted(half_turn)) or "none"))
    print(
        f"Targets on the oracle rows: acc >= {100 * TARGETS['acc']:.0f}%, median t < {TARGETS['t_med_mm']:g} mm, "
        f"median r < {TARGETS['r_med_deg']:g}°."
    )
    print(f"Wall time: {wall:.1f} s ({len(tasks)} pairs x {len(level_ids)} levels)")


if __name__ == "__main__":
    main()
