"""The paper's two tables, matching and execution, rerun on the toy world's physics arm, beside the paper's.

0. Judge: the reading that scores both tables (`paca.scenes.paper.read_instances`: colour and connected
   components, no attention) on engine renders of seeded layouts, against the engine's segmentation:
   objects found (IoU >= 0.5 with their body's mask), centre and axis error, counts it read wrong or
   was unsure of.
1. Matching: `paca serve all`, and per scene N real frames (engine renders of seeded layouts, 64 px,
   the model's own size) through `POST /v1/rearrange`: per pair the share of the table's objects whose
   plan entry picks on that object (the engine's segmentation at the pick's pixel) and places on a
   goal instance of its word (the reading of the goal at the place's pixel), each real and each goal
   instance used once (any one-to-one pairing of same-word instances counts); the mean over pairs, as
   the paper averages.
2. Execution: the xArm 6 with its suction cup over zenoh, one task per random layout and view. The one
   pass is the table after the first plan's execution (one goal, one plan, one execution, as in the
   paper); the closed loop is the table at the third look (the bridge limit is 3, so the first pass is
   read at look 1 of the same run: the first plan is the same plan either way). Success: 3-DoF every
   object's footprint centre within `POSITION_M` of its goal instance's and its long axis within
   `ROTATION_DEG` (mod 180 degrees, round footprints excepted); 6-DoF every object's offset to its goal
   instance within `RELATIVE_M` of the objects' mean offset (positions relative to each other agree).
   Goal instances are paired with the objects by least total distance per word. Objects tipped over or
   off the table fail the trial.

Trials whose goal the reading is unsure of are counted apart. Failures are sorted by cause. Each of our
rows comes twice: over every pair or trial, and over those whose goal the reading finds whole (every
object of the scene drawn once), the paper's matching condition: its pairs were goals "containing the same
objects". `--goal-attempts N` lets PACA generate up to N goals per plan and keep the best by its own
reading (`paca.rearrange.GoalSearch`, the services' default is 3); the paper, and the default here, is one.
The mean column is the scenes' mean, as the paper's average is, with its interval at the count the mean is
worth (`scenes_mean`), then every pair or trial pooled: they differ where scenes have different counts (pairs
the judge is unsure of are left out).

    python bench/paper.py                           # 150 pairs per scene, 10 layouts per scene and view
    python bench/paper.py --pairs 5 --trials 2 --steps 8 --skip judge
    python bench/paper.py --markdown                # also the tables for bench/RESULTS.md
"""

from __future__ import annotations

import argparse
import io
import math
import os
import statistics
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np
from PIL import Image
from scipy.stats import norm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from toy import UNSEEN, serve_all

from paca import codec
from paca.limits import MODES
from paca.matching.spatial import project
from paca.matching.symmetry import TWOFOLD, fold_turn
from paca.scenes.camera import Camera
from paca.scenes.paper import (
    PAPER_SCENES,
    Reading,
    expected_counts,
    object_reading,
    pair_up,
    paper_scene,
    read_instances,
)
from paca.scenes.world import iou, world_prompt

SCENES = tuple(PAPER_SCENES)
PAPER = {  # per scene and mean, percent
    "matching, DALL-E-Bot": (42.83, 42.57, 68.66, 51.35),
    "matching, PACA": (83.75, 88.63, 87.78, 86.72),
    "execution 3-DoF": (61.93, 64.61, 79.67, 68.73),
    "execution 6-DoF": (56.67, 66.67, 73.33, 65.56),
}
POSITION_M = 0.03  # 3-DoF: a centre this close to its goal's is in place (under 4 px at 64 px)
ROTATION_DEG = 20.0
RELATIVE_M = 0.05  # 6-DoF: set when the reading erred up to 4 cm obliquely (now 1.7), kept to compare runs
LOOKS = 3
SEEDS = {"judge": UNSEEN + 50_000, "matching": UNSEEN + 20_000, "execution": UNSEEN + 30_000}
DEPTH_REASONS = ("depth_missing", "depth_unaligned")


Z95 = float(norm.ppf(0.975))


def wilson(k: float, n: float) -> tuple[float, float]:
    """95% Wilson score interval of k successes in n (nan for none).

    The closed form, so that k and n may be effective counts, not whole ones (`scenes_mean`).
    """
    if n <= 0:
        return math.nan, math.nan
    p, z2 = k / n, Z95 ** 2
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = Z95 / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def scenes_mean(per_scene: list[tuple[float, int] | None]) -> tuple[float, float, float, int] | None:
    """The scenes' mean share, as the paper averages its columns, its 95% interval, and the scenes counted.

    `per_scene` holds each scene's (share, count), None for a scene with nothing counted. The interval is
    Wilson's at Kish's effective count for equal weights, k^2 / sum(1 / n_i): a mean that weighs a scene of
    few trials as much as one of many is known no better than a single count of that size.
    """
    counted = [x for x in per_scene if x is not None]
    if not counted:
        return None
    mean = statistics.fmean(share for share, _ in counted)
    n_eff = len(counted) ** 2 / sum(1 / n for _, n in counted)
    lo, hi = wilson(mean * n_eff, n_eff)
    return mean, lo, hi, len(counted)


def _engine_frame(scene):
    from apps.sim.physics.world import PhysicsWorld

    with PhysicsWorld.from_scene(scene) as world:
        frame = world.render(scene.camera)
        return frame, list(world.bodies)


# -- 0. the judge -------------------------------------------------------------------------------------
def judge_part(n: int, modes: tuple[str, ...], scenes: tuple[str, ...] = SCENES) -> dict:
    """The reading on engine renders against the engine's own segmentation."""
    out: dict = {}
    for mode in modes:
        for name in scenes:
            row = {"objects": 0, "found": 0, "centre_mm": [], "axis_deg": [], "verdicts": Counter()}
            for i in range(n):
                scene = paper_scene(name, mode, SEEDS["judge"] + i)
                frame, bodies = _engine_frame(scene)
                reading = read_instances(frame.rgb, expected_counts(scene), scene.camera, scene.table_size)
                row["verdicts"].update(reading.verdict.values())
                for k, obj in enumerate(scene.objects):
                    row["objects"] += 1
                    truth = frame.body_ids == bodies[k]
                    best = max(reading.blobs[obj.word], key=lambda b: iou(b.mask, truth), default=None)
                    if best is None or iou(best.mask, truth) < 0.5:
                        continue
                    row["found"] += 1
                    centre, axis = object_reading(obj)
                    row["centre_mm"].append(float(np.linalg.norm(best.centre - centre)) * 1000)
                    if axis is not None and best.axis is not None:
                        row["axis_deg"].append(math.degrees(abs(fold_turn(axis - best.axis, TWOFOLD))))
            out[(mode, name)] = row
            print(f"judge {mode} {name}: {_judge_line(row)}", flush=True)
    return out


def _judge_line(r: dict) -> str:
    c, a = r["centre_mm"] or [math.nan], r["axis_deg"] or [math.nan]
    return (f"{_pct(r['found'], r['objects'])} found; centre error median {statistics.median(c):.1f} mm, "
            f"max {max(c):.1f}; axis error median {statistics.median(a):.1f} deg, max {max(a):.1f}; "
            f"counts {dict(r['verdicts'])}")


# -- 1. matching --------------------------------------------------------------------------------------
def _pixel(camera: Camera, p: list[float]) -> tuple[int, int] | None:
    if p[2] <= 0:
        return None
    u, v = project(np.array([p], float), camera)
    return round(float(u[0])), round(float(v[0]))


def _label_at(labels: np.ndarray, uv: tuple[int, int] | None, reach: int = 1) -> int:
    """The most common label >= 0 within `reach` px of (u, v); -1 if none."""
    if uv is None:
        return -1
    u, v = uv
    h, w = labels.shape
    window = labels[max(v - reach, 0):min(v + reach + 1, h), max(u - reach, 0):min(u + reach + 1, w)]
    found = window[window >= 0]
    return int(np.bincount(found).argmax()) if found.size else -1


def _goal_cause(reading: Reading, word: str) -> str | None:
    v = reading.verdict.get(word, "ok")
    return {"left out": "goal left an object out", "drawn twice": "goal drew an object twice"}.get(v)


def score_pair(scene, body_ids: np.ndarray, bodies: list[int], goal_rgb: np.ndarray, resp: dict) -> dict:
    """One pair: objects matched right, and a cause for each one that was not (None when unsure)."""
    reading = read_instances(goal_rgb, expected_counts(scene), scene.camera, scene.table_size)
    if reading.unsure:
        return {"unsure": True, "whole": False, "objects": len(scene.objects), "right": 0, "causes": []}
    real = np.full(body_ids.shape, -1, int)
    for k, b in enumerate(bodies):
        real[body_ids == b] = k
    goal, blobs = reading.labels()
    right: set[int] = set()
    used_goal: set[int] = set()
    why: dict[int, str] = {}
    picks: dict[tuple[str, int], list[float]] = {}  # a swap's object: staged, then on from its free spot
    for entry in sorted(resp["objects"], key=lambda e: e["step"]):
        pick = picks.setdefault((entry["word"], entry["instance"]), entry["pick"]["position"])
        if entry["staged"]:
            continue  # its place is a free spot: the move on from there says where it goes
        k = _label_at(real, _pixel(scene.camera, pick))
        g = _label_at(goal, _pixel(scene.camera, entry["place"]["position"]))
        if k < 0 or scene.objects[k].word != entry["word"]:
            continue  # the pick is on no object of its word: the object it meant gets its cause below
        if g < 0 or blobs[g].word != entry["word"] or g in used_goal or k in right:
            why.setdefault(k, "region on the wrong object")
            continue
        right.add(k)
        used_goal.add(g)
    unmatched = {(u["word"], u["reason"]) for u in resp["unmatched"]}
    causes = []
    for k, obj in enumerate(scene.objects):
        if k in right:
            continue
        depth = any(w == obj.word and r in DEPTH_REASONS for w, r in unmatched)
        fallback = "depth" if depth else why.get(k, "region on the wrong object")
        causes.append(_goal_cause(reading, obj.word) or fallback)
    return {"unsure": False, "whole": reading.counts_agree, "objects": len(scene.objects), "right": len(right),
            "causes": causes}


def matching_part(url: str, n: int, steps: int, modes: tuple[str, ...], goal_attempts: int,
                  scenes: tuple[str, ...] = SCENES) -> dict:
    out: dict = {}
    for mode in modes:
        for name in scenes:
            row = {"pairs": 0, "unsure": 0, "shares": [], "whole": [], "objects": 0, "right": 0, "causes": Counter()}
            for i in range(n):
                scene = paper_scene(name, mode, SEEDS["matching"] + i)
                frame, bodies = _engine_frame(scene)
                fx, fy, cx, cy = scene.intrinsics
                words = list(dict.fromkeys(scene.words))
                body = dict(prompt=world_prompt(words, mode), objects=words, mode=mode, steps=steps, seed=i,
                            goal_attempts=goal_attempts,
                            frame=dict(color=codec.encode_rgb(frame.rgb), depth=codec.encode_depth_mm(frame.depth),
                                       intrinsics=dict(fx=fx, fy=fy, cx=cx, cy=cy)))
                r = httpx.post(url + "/v1/rearrange", json=body, timeout=900)
                r.raise_for_status()
                resp = r.json()
                goal_rgb = codec.decode_rgb(resp["goal"]["image"], "image")
                s = score_pair(scene, frame.body_ids, bodies, goal_rgb, resp)
                row["pairs"] += 1
                if s["unsure"]:
                    row["unsure"] += 1
                    continue
                row["shares"].append(s["right"] / s["objects"])
                if s["whole"]:
                    row["whole"].append((s["right"], s["objects"]))
                row["objects"] += s["objects"]
                row["right"] += s["right"]
                row["causes"].update(s["causes"])
            out[(mode, name)] = row
            whole = _share([k / n for k, n in row["whole"]])
            print(f"matching {mode} {name}: {_share(row['shares'])} of objects matched right over "
                  f"{len(row['shares'])} pairs ({row['unsure']} unsure), {whole} over the {len(row['whole'])} "
                  f"whole goals; causes {dict(row['causes'])}", flush=True)
    return out


def _share(shares: list[float]) -> str:
    return f"{statistics.fmean(shares):.1%}" if shares else "n/a"


# -- 2. execution -------------------------------------------------------------------------------------
@dataclass
class Look:
    """The table when the robot looked: objects where they stand, bodies' states, and the arm's counts."""

    camera: Camera
    objects: list
    states: list
    counts: dict = field(default_factory=dict)


def _placements(look: Look, reading: Reading) -> list[tuple[str, np.ndarray, float | None]]:
    """(word, goal centre - executed centre, turn off in degrees or None) of each object paired to its goal."""
    out = []
    for word, blobs in reading.blobs.items():
        objs = [o for o in look.objects if o.word == word]
        readings = [object_reading(o) for o in objs]
        for i, j in pair_up([r[0] for r in readings], [b.centre for b in blobs]):
            turn = None
            if readings[i][1] is not None and blobs[j].axis is not None:
                turn = math.degrees(abs(fold_turn(readings[i][1] - blobs[j].axis, TWOFOLD)))
            out.append((word, blobs[j].centre - readings[i][0], turn))
    return out


def _misses(placements: list[tuple[str, np.ndarray, float | None]], mode: str) -> list[tuple[str, float]]:
    """(word, metres) each object is off its goal by the mode's measure: absolute in 3-DoF, relative in 6-DoF."""
    if not placements:
        return []
    ref = np.zeros(2) if mode == "3dof" else np.mean([d for _, d, _ in placements], axis=0)
    return [(w, float(np.linalg.norm(d - ref))) for w, d, _ in placements]


def judge_table(look: Look, reading: Reading, mode: str) -> tuple[bool, str | None]:
    """(success, cause) of one table against the goal's reading, by the paper's criteria."""
    for w in reading.verdict:
        if cause := _goal_cause(reading, w):
            return False, cause
    if any(not s.upright or not s.on_table for s in look.states):
        return False, "object dropped or knocked"
    placements = _placements(look, reading)
    limit = POSITION_M if mode == "3dof" else RELATIVE_M
    if not all(off <= limit for _, off in _misses(placements, mode)):
        return False, "placed off its goal"
    # every centre in place: in 3-DoF the turn alone failed it (a mouse's, say, that its outline reads round)
    if mode == "3dof" and not all(t <= ROTATION_DEG for _, _, t in placements if t is not None):
        return False, "turned off its goal"
    return True, None


def _cause(look: Look, before: dict, resp_unmatched: list, fallback: str | None) -> str | None:
    """The engine's account of a failed pass: what the arm's counts say happened since `before`."""
    d = {k: look.counts[k] - before.get(k, 0) for k in look.counts}
    if fallback and fallback.startswith("goal"):
        return fallback
    if d["took_nothing"] or d["unreachable"]:
        return "pick missed"
    if d["dropped"] or d["knocked"]:
        return "object dropped or knocked"
    if d["took_wrong"]:
        return "region on the wrong object"
    if any(u.reason in DEPTH_REASONS for u in resp_unmatched):
        return "depth"
    return fallback


COUNTS = ("picks", "took_nothing", "took_wrong", "dropped", "knocked", "unreachable")


def execution_part(trials: int, steps: int, base_port: int, modes: tuple[str, ...], events: bool,
                   scenes: tuple[str, ...] = SCENES) -> dict:
    from apps.sim.physics.camera import WristCamera
    from apps.sim.physics.robot import PhysicsBody
    from apps.sim.robot import SimRobot

    out: dict = {}
    with serve_all(base_port, steps, LOOKS) as router:
        for mode in modes:
            for name in scenes:
                row = {"trials": 0, "unsure": 0, "whole": 0, "one": 0, "loop": 0, "one_causes": Counter(),
                       "loop_causes": Counter(), "s": 0.0}
                t0 = time.perf_counter()
                for i in range(trials):
                    scene = paper_scene(name, mode, SEEDS["execution"] + i)
                    body = PhysicsBody(scene, mode, "suction", seed=i, camera=WristCamera(scene.camera.width,
                                                                                         scene.camera.height))
                    looks: list[Look] = []
                    body.on_look.append(lambda rgb, cam, b=body, ls=looks: ls.append(Look(
                        cam, b.world.scene_objects(), b.world.states(),
                        {k: getattr(b.counts, k) for k in COUNTS})))
                    say = (lambda line: print("   ", line, flush=True)) if events else (lambda line: None)
                    robot = SimRobot(f"paper{i}", scene=scene, connect=router, mode=mode, seed=i, rate_hz=4.0,
                                     body=body, on_event=say, task_id=f"paper-{name}-{mode}-{i}")
                    result = robot.run(900)
                    body.close()
                    row["trials"] += 1
                    plans = [p for p in result.plans if p.task_id == robot.task.task_id]
                    if not plans or not plans[0].goal_image.data or len(looks) < 1:
                        row["one_causes"]["no plan"] += 1
                        row["loop_causes"]["no plan"] += 1
                        continue
                    goal_rgb = np.asarray(Image.open(io.BytesIO(plans[0].goal_image.data)).convert("RGB"))
                    reading = read_instances(goal_rgb, expected_counts(scene), looks[0].camera, scene.table_size)
                    if reading.unsure:
                        row["unsure"] += 1
                        continue
                    row["whole"] += int(reading.counts_agree)  # only these can succeed (judge_table)
                    for key, at in (("one", 1), ("loop", LOOKS)):
                        look = looks[min(at, len(looks) - 1)]
                        ok, why = judge_table(look, reading, mode)
                        row[key] += int(ok)
                        if not ok:
                            unmatched = [u for p in plans[:at] for u in p.unmatched]
                            row[f"{key}_causes"][_cause(look, looks[0].counts, unmatched, why)] += 1
                    worst = max(_misses(_placements(looks[min(LOOKS, len(looks) - 1)], reading), mode),
                                key=lambda m: m[1], default=("-", math.nan))
                    print(f"  execution {mode} {name} {i}: {result.final_state}, {len(plans)} plans, "
                          f"{len(looks)} looks; last look's worst {worst[0]} {worst[1] * 100:.1f} cm off", flush=True)
                row["s"] = (time.perf_counter() - t0) / max(trials, 1)
                out[(mode, name)] = row
                sure = row["trials"] - row["unsure"]
                print(f"execution {mode} {name}: one pass {_pct(row['one'], sure)}, within {LOOKS} looks "
                      f"{_pct(row['loop'], sure)} ({row['unsure']} unsure); causes one pass "
                      f"{dict(row['one_causes'])}, loop {dict(row['loop_causes'])}", flush=True)
    return out


# -- tables -------------------------------------------------------------------------------------------
def _pct(k: int, n: int) -> str:
    lo, hi = wilson(k, n)
    return f"{k / n:.1%} [{lo:.0%}, {hi:.0%}] ({k}/{n})" if n else "n/a (0)"


def tables(judge: dict | None, matching: dict | None, execution: dict | None, modes: tuple[str, ...],
           goals: int = 1, scenes: tuple[str, ...] = SCENES) -> list[str]:
    """The comparison as markdown lines: the paper's rows, then ours with interval and count.

    Beside each of our rows, the same figure over the goals the judge reads whole (every object of the
    scene drawn once): the paper's matching pairs were goals "containing the same objects", so that row
    is its condition, and it tells the matcher's and the arm's share of a failure from the generator's.
    `goals` is how many goals PACA generated per plan to choose from (`--goal-attempts`); `scenes` the
    columns (`--scenes`), the paper's rows and means cut to them.
    """
    lines: list[str] = []
    head = "| row | " + " | ".join(scenes) + " | mean |"
    sep = "|---" * (len(scenes) + 2) + "|"
    if judge:
        lines += ["", "| judge on engine renders | view | objects found | centre error, median / max (mm) | "
                  "axis error, median / max (deg) | counts read |", "|---|---|---|---|---|---|"]
        for (mode, name), r in judge.items():
            c, a = r["centre_mm"] or [math.nan], r["axis_deg"] or [math.nan]
            lines.append(f"| {name} | {mode} | {_pct(r['found'], r['objects'])} | {statistics.median(c):.1f} / "
                         f"{max(c):.1f} | {statistics.median(a):.1f} / {max(a):.1f} | {dict(r['verdicts'])} |")
    if matching:
        lines += ["", head, sep]
        for label in ("matching, DALL-E-Bot", "matching, PACA"):
            lines.append(f"| paper: {label} | " + _paper_cells(label, scenes) + " |")
        for mode in modes:
            rows = [matching[(mode, s)] for s in scenes]
            cells = [_matching_cell(r) for r in rows]
            mean = _shares_mean([(r["shares"], r["right"], r["objects"]) for r in rows])
            lines.append(f"| ours, toy on the physics arm, {mode}, {_goals(goals)} | " + " | ".join(cells)
                         + f" | {mean} |")
            cells = [_whole_cell(r["whole"]) for r in rows]
            mean = _shares_mean([_whole(r["whole"]) for r in rows])
            lines.append(f"| ours, {mode}, goals read whole | " + " | ".join(cells) + f" | {mean} |")
    if execution:
        lines += ["", head, sep]
        for mode in modes:
            lines.append(f"| paper: {mode} | " + _paper_cells(f"execution {mode[0]}-DoF", scenes) + " |")
            rows = [execution[(mode, s)] for s in scenes]
            for key, label in (("one", "one pass"), ("loop", f"within {LOOKS} looks")):
                sure = [r["trials"] - r["unsure"] for r in rows]
                for what, ns in ((_goals(goals), sure), ("goals read whole", [r["whole"] for r in rows])):
                    cells = [_pct(r[key], n) for r, n in zip(rows, ns, strict=True)]
                    means = [(r[key] / n, n) if n else None for r, n in zip(rows, ns, strict=True)]
                    mean = _mean_cell(means, _pct(sum(r[key] for r in rows), sum(ns)))
                    lines.append(f"| ours, {mode}, {label}, {what} | " + " | ".join(cells) + f" | {mean} |")
    causes = Counter()
    for part in (matching or {}), (execution or {}):
        for key, r in part.items():
            for c_key in ("causes", "one_causes", "loop_causes"):
                for cause, count in r.get(c_key, {}).items():
                    causes[(c_key.replace("_causes", "").replace("causes", "matching"), key[0], cause)] += count
    if causes:
        lines += ["", "| table | view | cause | count |", "|---|---|---|---|"]
        for (table, mode, cause), count in sorted(causes.items(), key=lambda kv: (kv[0][0], kv[0][1], -kv[1])):
            lines.append(f"| {table} | {mode} | {cause} | {count} |")
    return lines


def _paper_cells(label: str, scenes: tuple[str, ...]) -> str:
    """The paper's figures for `scenes` and their mean (the paper's own where all three are shown)."""
    values = [PAPER[label][SCENES.index(s)] for s in scenes]
    mean = PAPER[label][-1] if len(scenes) == len(SCENES) else statistics.fmean(values)
    return " | ".join(f"{v:.2f}%" for v in [*values, mean])


def _mean_cell(per_scene: list[tuple[float, int] | None], pooled: str) -> str:
    """The scenes' mean with its interval (`scenes_mean`), then `pooled`: every pair or trial as one."""
    m = scenes_mean(per_scene)
    if m is None:
        return "n/a"
    mean, lo, hi, k = m
    some = "" if k == len(per_scene) else f" ({k} scenes)"
    return f"{mean:.1%} [{lo:.0%}, {hi:.0%}]{some}; pooled {pooled}"


def _shares_mean(per_scene: list[tuple[list[float], int, int]]) -> str:
    """The mean cell of a matching row from each scene's (per-pair shares, objects right, objects)."""
    pooled = [x for shares, _, _ in per_scene for x in shares]
    right, objects = sum(r for _, r, _ in per_scene), sum(n for _, _, n in per_scene)
    return _mean_cell([(statistics.fmean(shares), n) if shares else None for shares, _, n in per_scene],
                      _share_cell(pooled, right, objects, f"{len(pooled)} pairs"))


def _goals(n: int) -> str:
    return "1 goal per plan" if n == 1 else f"best of {n} goals per plan"


def _share_cell(shares: list[float], right: int, objects: int, counted: str) -> str:
    """A mean share per pair, the Wilson interval of its objects, and what was counted."""
    lo, hi = wilson(right, objects)
    return f"{_share(shares)} [{lo:.0%}, {hi:.0%}] ({counted})"


def _whole(pairs: list[tuple[int, int]]) -> tuple[list[float], int, int]:
    """The (objects right, objects) of the pairs whose goal was read whole as per-pair shares, right, objects."""
    return [k / n for k, n in pairs], sum(k for k, _ in pairs), sum(n for _, n in pairs)


def _whole_cell(pairs: list[tuple[int, int]]) -> str:
    if not pairs:
        return "n/a (0 pairs)"
    return _share_cell(*_whole(pairs), f"{len(pairs)} pairs")


def _matching_cell(r: dict) -> str:
    if not r["shares"]:
        return f"n/a ({r['unsure']} unsure)"
    return _share_cell(r["shares"], r["right"], r["objects"], f"{len(r['shares'])} pairs, {r['unsure']} unsure")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="toy")
    ap.add_argument("--pairs", type=int, default=150, help="matching pairs per scene and view")
    ap.add_argument("--trials", type=int, default=10, help="execution layouts per scene and view")
    ap.add_argument("--judge-scenes", type=int, default=30, help="engine renders per scene and view for the judge")
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--goal-attempts", type=int, default=1,
                    help="goals PACA generates per plan, keeping the best by its own reading (the paper: one)")
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--scenes", default=",".join(SCENES), help="comma-separated paper scenes")
    ap.add_argument("--skip", default="", help="comma-separated parts to skip: judge, matching, execution")
    ap.add_argument("--events", action="store_true")
    ap.add_argument("--base-port", type=int, default=18800)
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args()
    modes = tuple(m for m in MODES if m in args.modes.split(","))
    scenes = tuple(s for s in SCENES if s in args.scenes.split(","))
    if not scenes:
        ap.error(f"--scenes names none of {', '.join(SCENES)}")
    skip = set(filter(None, args.skip.split(",")))
    os.environ["PACA_MODEL"] = args.model
    os.environ["PACA_GOAL_ATTEMPTS"] = str(args.goal_attempts)  # the robots' plans too: one setting for both
    judge = judge_part(args.judge_scenes, modes, scenes) if "judge" not in skip else None
    matching = execution = None
    if "matching" not in skip:
        with serve_all(args.base_port, args.steps, 0):
            matching = matching_part(f"http://127.0.0.1:{args.base_port + 3}", args.pairs, args.steps, modes,
                                     args.goal_attempts, scenes)
    if "execution" not in skip:
        execution = execution_part(args.trials, args.steps, args.base_port + 20, modes, args.events, scenes)
    lines = tables(judge, matching, execution, modes, args.goal_attempts, scenes)
    print("\n".join(lines) if args.markdown else "\n".join(x for x in lines if not x.startswith("|---")))


if __name__ == "__main__":
    main()
