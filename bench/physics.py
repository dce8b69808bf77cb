"""The physics robot beside the toy world's own, on the same seeded tables, through the real stack.

1. Frames: the toy model (`POST /v1/invert`) on what the engine's camera sees against what the toy
   world's ray caster draws of the same tables, at the model's 64 px and through the wrist camera's
   848x480 frame (the model sees its centre square): region IoU with each renderer's true masks (the
   engine's segmentation, the ray caster's ids); in 6-DoF also goals (drawn from the frame's lines)
   against a colour segmentation, as bench/toy.py reports them.
2. Robots: `paca serve all` and one robot at a time over zenoh, task after task on the tables
   bench/toy.py uses: the teleporting robot (objects moved by the plans' transforms), and the xArm 6
   in pybullet with its suction cup and with its parallel gripper. Per robot and view: objects in
   place after 3 looks and at the bridge's limit (judged as bench/toy.py judges them: the plan entry
   whose pick is on the object), tasks DONE within 3 looks and within the limit, looks per DONE task,
   picks that took nothing or another word's object, drops and knocks (from the engine), and DONE
   tasks whose table is not sound: an object tipped over (more than 15 degrees), off the table, or on
   an object that is not a flat support (plate, book).

    python bench/physics.py                         # 30 tasks per view per robot, 50 scenes of frames
    python bench/physics.py --skip frames --tasks 10 --robots suction --modes 3dof
    python bench/physics.py --markdown              # also the tables for bench/RESULTS.md
    python bench/physics.py --skip frames --robots suction --clean-depth   # without the D405's depth noise
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import httpx
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from e2e import Server
from toy import UNSEEN, serve_all

from paca import codec
from paca.limits import MODES
from paca.models import ModelSpec
from paca.scenes.camera import widened
from paca.scenes.world import colour_segmentation, iou, world_prompt, world_scene
from services.attention.app import create_app as attention_app
from services.attention.settings import AttentionSettings
from services.common.engine import Engine
from services.generator.app import create_app as generator_app
from services.generator.settings import GeneratorSettings

ROBOTS = ("teleport", "suction", "gripper")
FRAME = (848, 480)
LOOKS = 3


def _frames(mode: str, seed: int):
    """(renderer, frame size) -> (rgb, {word: true mask}, seen columns) for one table."""
    from apps.sim.physics.world import PhysicsWorld

    scene = world_scene(None, mode, seed)
    out = {}
    with PhysicsWorld.from_scene(scene) as world:
        for size in ("64", "848x480"):
            cam = scene.camera if size == "64" else widened(scene.camera, *FRAME)
            toy = scene if size == "64" else world_scene(None, mode, seed, frame=FRAME)
            out[("toy", size)] = (toy.rgb, {w: np.any(toy.masks[w], axis=0) for w in scene.words})
            eng = world.render(cam)
            masks: dict[str, np.ndarray] = {}
            for k, obj in enumerate(scene.objects):
                masks[obj.word] = masks.get(obj.word, np.zeros(eng.body_ids.shape, bool)) | (
                    eng.body_ids == world.bodies[k])
            out[("engine", size)] = (eng.rgb, masks)
    return scene, out


def frames_part(invert_url: str, generate_url: str, n: int, goals: int, steps: int,
                modes: tuple[str, ...]) -> dict:
    results: dict = {}
    for mode in modes:
        ious: dict[tuple[str, str], list[float]] = {}
        pixel_diff: dict[str, list[float]] = {}  # engine vs ray caster, mean |colour difference| per channel
        mask_iou: dict[str, list[float]] = {}  # engine vs ray caster, each object's true mask
        goal_iou: dict[tuple[str, str], list[float]] = {}
        drawn: dict[tuple[str, str], list[float]] = {}
        for i in range(n):
            scene, frames = _frames(mode, UNSEEN + i)
            prompt = world_prompt(scene.words, mode)
            for size in ("64", "848x480"):
                (toy_rgb, toy_masks), (eng_rgb, eng_masks) = frames[("toy", size)], frames[("engine", size)]
                pixel_diff.setdefault(size, []).append(float(np.abs(toy_rgb.astype(int) - eng_rgb.astype(int)).mean()))
                mask_iou.setdefault(size, []).extend(iou(toy_masks[w], eng_masks[w]) for w in scene.words)
            for key, (rgb, truth) in frames.items():
                h, w = rgb.shape[:2]
                seen = slice((w - h) // 2, (w - h) // 2 + h) if w > h else slice(0, w)  # crop: the centre square
                body = dict(image=codec.encode_rgb(rgb), prompt=prompt, objects=scene.words, mode=mode, steps=steps)
                r = httpx.post(invert_url + "/v1/invert", json=body, timeout=600)
                r.raise_for_status()
                reps = r.json()["objects"]
                for word in scene.words:
                    region = codec.decode_mask(reps[word]["region"], "region")
                    ious.setdefault(key, []).append(iou(region[:, seen], truth[word][:, seen]))
                if mode == "6dof" and i < goals:
                    body = dict(prompt=prompt, objects=scene.words, seed=i, mode=mode, steps=steps,
                                image=codec.encode_rgb(rgb))
                    r = httpx.post(generate_url + "/v1/generate", json=body, timeout=600)
                    r.raise_for_status()
                    res = r.json()
                    image = codec.decode_rgb(res["image"], "image")
                    seg = colour_segmentation(image, scene.words)
                    for word in scene.words:
                        region = codec.decode_mask(res["objects"][word]["region"], "region")
                        goal_iou.setdefault(key, []).append(iou(region[:, seen], seg[word][:, seen]))
                        drawn.setdefault(key, []).append(float(seg[word][:, seen].sum() >= 4))
        results[mode] = {
            "pixel_diff": {k: statistics.fmean(v) for k, v in pixel_diff.items()},
            "mask_iou": {k: statistics.fmean(v) for k, v in mask_iou.items()},
            "invert_iou": {f"{r} {s}": statistics.fmean(v) for (r, s), v in ious.items()},
            "objects": {f"{r} {s}": len(v) for (r, s), v in ious.items()},
            "goal_iou": {f"{r} {s}": statistics.fmean(v) for (r, s), v in goal_iou.items()},
            "goal_drawn": {f"{r} {s}": statistics.fmean(v) for (r, s), v in drawn.items()},
        }
        print(f"frames {mode}: {results[mode]}", flush=True)
    return results


def _sound(body) -> list[str]:
    """What is wrong with a physics table: objects tipped over, off the table, or on a non-flat object."""
    problems = []
    tops = {(o.word, o.instance): o.top for o in body.world.objects}
    for s in body.world.states():
        if not s.upright:
            problems.append(f"{s.word}#{s.instance} tipped {s.tilt_deg:.0f} deg")
        if not s.on_table:
            problems.append(f"{s.word}#{s.instance} off the table")
        if s.resting_on is not None and tops[s.resting_on] > 0.03:
            problems.append(f"{s.word}#{s.instance} on {s.resting_on[0]}#{s.resting_on[1]}")
    return problems


def robots_part(tasks: int, steps: int, iterations: int, base_port: int, modes: tuple[str, ...],
                robots: tuple[str, ...], events: bool, only: set[int] | None = None,
                clean_depth: bool = False) -> dict:
    from apps.sim.physics.camera import WristCamera
    from apps.sim.physics.robot import PhysicsBody
    from apps.sim.robot import SimRobot

    out: dict = {}
    with serve_all(base_port, steps, iterations) as router:
        for mode in modes:
            for kind in robots:
                row = {"objects": 0, "in_place_3": 0, "in_place": 0, "done_3": 0, "done": 0, "plans": [],
                       "picks": 0, "took_nothing": 0, "took_wrong": 0, "dropped": 0, "knocked": 0, "unsound": 0,
                       "unsound_detail": [], "tasks": tasks}
                t0 = time.perf_counter()
                for i in range(tasks):
                    if only is not None and i not in only:
                        continue
                    scene = world_scene(None, mode, UNSEEN + 10_000 + i)
                    wrist = WristCamera(*FRAME, noise=None) if clean_depth else WristCamera(*FRAME)
                    body = None if kind == "teleport" else PhysicsBody(scene, mode, kind, seed=i, camera=wrist)
                    if kind == "teleport":  # the same table through the same 848x480 frame, drawn by the ray caster
                        scene = world_scene(None, mode, UNSEEN + 10_000 + i, frame=FRAME)
                    say = (lambda line: print("   ", line, flush=True)) if events else (lambda line: None)
                    robot = SimRobot(f"phys{i}", scene=scene, connect=router, mode=mode, seed=i, rate_hz=4.0,
                                     body=body, on_event=say, task_id=f"{kind}-{mode}-{i}")
                    result = robot.run(900)
                    if events:
                        for p in result.plans:
                            moving = [(o.word, o.instance, o.step, o.staged, round(o.dx, 3),
                                       round(o.dy, 3), round(o.theta, 2), o.disturbed, o.overlaps)
                                      for o in p.objects if not o.within_tolerance]
                            still = [(o.word, o.instance) for o in p.objects if o.within_tolerance]
                            print(f"    plan {p.iteration}: moves {moving}, in place {still}, unmatched "
                                  f"{[(u.word, u.instance, u.reason, u.detail) for u in p.unmatched]}", flush=True)
                    n = len(scene.objects)
                    at3 = min(LOOKS, len(result.plans) - 1)
                    ok3 = sum(result.objects_in_place(at3)) if result.plans else 0
                    ok = sum(result.objects_in_place()) if result.plans else 0
                    done_3 = result.done and len(result.plans) <= LOOKS + 1
                    row["objects"] += n
                    row["in_place_3"] += ok3
                    row["in_place"] += ok
                    row["done_3"] += int(done_3)
                    row["done"] += int(result.done)
                    if result.done:
                        row["plans"].append(len(result.plans))
                    c = robot.body.counts
                    for k in ("picks", "took_nothing", "took_wrong", "dropped", "knocked"):
                        row[k] += getattr(c, k)
                    problems = _sound(body) if body is not None and result.done else []
                    if problems:
                        row["unsound"] += 1
                        row["unsound_detail"].append(f"task {i}: {', '.join(problems)}")
                    print(f"  {kind} {mode} task {i}: {result.final_state}, {ok3}/{n} in place at {LOOKS} looks, "
                          f"{ok}/{n} at the end, {len(result.plans)} plans; picks {c.picks}, nothing "
                          f"{c.took_nothing}, wrong {c.took_wrong}, dropped {c.dropped}, knocked {c.knocked}"
                          f"{'; UNSOUND: ' + ', '.join(problems) if problems else ''}", flush=True)
                    robot.body.close()
                row["s_per_task"] = (time.perf_counter() - t0) / max(tasks, 1)
                row["looks_per_done"] = statistics.fmean(row["plans"]) - 1 if row["plans"] else 0.0
                out[(kind, mode)] = row
                print(f"robots {kind} {mode}: {row['in_place_3']}/{row['objects']} in place at {LOOKS} looks, "
                      f"{row['in_place']}/{row['objects']} at the limit, done {row['done_3']} / {row['done']} of "
                      f"{tasks}; {row}", flush=True)
    return out


def _pct(a: int, b: int) -> str:
    return f"{a / max(b, 1):.0%} ({a} of {b})"


def markdown(frames: dict | None, robots: dict | None, iterations: int) -> None:
    if frames:
        print("\n| view | frame | colour difference (levels) | mask IoU | invert IoU, toy renderer | invert IoU, "
              "engine | goal IoU, toy | goal IoU, engine |")
        print("|---|---|---|---|---|---|---|---|")
        for mode, r in frames.items():
            for size in ("64", "848x480"):
                inv, g = r["invert_iou"], r["goal_iou"]
                print(f"| {mode} | {size} | {r['pixel_diff'][size]:.2f} | {r['mask_iou'][size]:.3f} | "
                      f"{inv[f'toy {size}']:.3f} | {inv[f'engine {size}']:.3f}"
                      f" | {g.get(f'toy {size}', float('nan')):.3f} | {g.get(f'engine {size}', float('nan')):.3f} |")
    if robots:
        print(f"\n| view | robot | in place at {LOOKS} looks | in place at {iterations} | DONE within {LOOKS} looks | "
              f"DONE within {iterations} | looks per DONE | picks | took nothing | took the wrong object | dropped "
              "| knocked | unsound DONE tables | s per task |")
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for (kind, mode), r in robots.items():
            print(f"| {mode} | {kind} | {_pct(r['in_place_3'], r['objects'])} | {_pct(r['in_place'], r['objects'])} | "
                  f"{r['done_3']}/{r['tasks']} | {r['done']}/{r['tasks']} | {r['looks_per_done']:.2f} | {r['picks']} | "
                  f"{r['took_nothing']} | {r['took_wrong']} | {r['dropped']} | {r['knocked']} | {r['unsound']} | "
                  f"{r['s_per_task']:.0f} |")
        for (kind, mode), r in robots.items():
            for line in r["unsound_detail"]:
                print(f"- {kind} {mode} {line}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="toy")
    ap.add_argument("--scenes", type=int, default=50, help="tables per view for the frames part")
    ap.add_argument("--goals", type=int, default=30, help="6-DoF goals per renderer and frame")
    ap.add_argument("--tasks", type=int, default=30, help="tasks per view and robot")
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--iterations", type=int, default=10, help="the bridge's re-observation limit")
    ap.add_argument("--robots", default=",".join(ROBOTS))
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--skip", default="", help="comma-separated parts to skip: frames, robots")
    ap.add_argument("--events", action="store_true", help="print what each robot did, plan by plan")
    ap.add_argument("--only", default="", help="comma-separated task indices to run (default: all of --tasks)")
    ap.add_argument("--clean-depth", action="store_true", help="the wrist camera without the D405's depth noise "
                    "and dropout (what the noise costs)")
    ap.add_argument("--base-port", type=int, default=18600)
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args()
    modes = tuple(m for m in MODES if m in args.modes.split(","))
    robots = tuple(r for r in ROBOTS if r in args.robots.split(","))
    skip = set(filter(None, args.skip.split(",")))
    frames = robot_rows = None
    if "frames" not in skip:
        engine = Engine(ModelSpec(model=args.model, device="auto"), queue_size=4)
        with Server(attention_app(AttentionSettings(model=args.model), engine), args.base_port + 10) as a, \
                Server(generator_app(GeneratorSettings(model=args.model), engine), args.base_port + 11) as g:
            frames = frames_part(a.url, g.url, args.scenes, args.goals, args.steps, modes)
        engine.shutdown()
    if "robots" not in skip:
        os.environ["PACA_MODEL"] = args.model
        only = {int(i) for i in args.only.split(",") if i} or None
        robot_rows = robots_part(args.tasks, args.steps, args.iterations, args.base_port + 20, modes, robots,
                                 args.events, only, args.clean_depth)
    if args.markdown:
        markdown(frames, robot_rows, args.iterations)


if __name__ == "__main__":
    main()
