"""What the trained `toy` model does for the method, measured through the services.

1. Real side: unseen toy-world scenes through `POST /v1/invert` (DDIM inversion, reconstruction
   with capture); IoU of each word's region mask with the true mask (all its instances).
2. Goal side: goals from `POST /v1/generate`; IoU of the region masks with a colour segmentation
   of the generated image (every kind's colours are known in the toy world).
3. End to end: `paca serve all` and simulated robots over zenoh, task after task; the share of
   the table's objects that the last re-observation finds within tolerance of the imagined goal
   (each judged by the plan entry whose pick position is on it, so a spurious extra instance of a
   word neither counts nor hides an object).

    python bench/toy.py                     # 100 scenes and 50 goals per view, 30 tasks per view
    python bench/toy.py --iterations 3      # tasks end after 3 re-observations (the bridge allows 10)
    python bench/toy.py --policy pick-point # robots move whatever lies under the pick, as a gripper does
    python bench/toy.py --markdown          # also the table for bench/RESULTS.md

Scene seeds start at 2**31: training draws its layouts below that, so none of these were seen.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import httpx
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/ scripts share e2e's server
from e2e import Server

from paca import codec
from paca.limits import MODES
from paca.models import ModelSpec
from paca.scenes.world import colour_segmentation, iou, sample_words, world_prompt, world_scene
from services.attention.app import create_app as attention_app
from services.attention.settings import AttentionSettings
from services.common.engine import Engine
from services.generator.app import create_app as generator_app
from services.generator.settings import GeneratorSettings
from services.robot_bridge.settings import BridgeSettings

UNSEEN = 2**31


def _region(rep: dict) -> np.ndarray:
    return codec.decode_mask(rep["region"], "region")


def real_side(url: str, n: int, steps: int, modes: tuple[str, ...] = MODES) -> dict[str, dict]:
    out = {}
    for mode in modes:
        ious, seg, t0 = [], [], time.perf_counter()
        kinds: dict[str, list[float]] = {}
        for i in range(n):
            scene = world_scene(None, mode, UNSEEN + i)
            body = dict(image=codec.encode_rgb(scene.rgb), prompt=world_prompt(scene.words, mode),
                        objects=scene.words, mode=mode, steps=steps)
            r = httpx.post(url + "/v1/invert", json=body, timeout=600)
            r.raise_for_status()
            reps = r.json()["objects"]
            truth = {w: np.any(scene.masks[w], axis=0) for w in scene.words}
            for w in scene.words:
                ious.append(iou(_region(reps[w]), truth[w]))
                kinds.setdefault(w, []).append(ious[-1])
            found = colour_segmentation(scene.rgb, scene.words)
            seg += [iou(found[w], truth[w]) for w in scene.words]
        out[mode] = {"scenes": n, "objects": len(ious), "iou": statistics.fmean(ious),
                     "iou_median": statistics.median(ious), "share_over_0.5": float(np.mean(np.array(ious) > 0.5)),
                     "colour_seg_vs_truth": statistics.fmean(seg), "s_per_scene": (time.perf_counter() - t0) / n,
                     "by_kind": _by_kind(kinds)}
        print(f"invert {mode}: mean IoU {out[mode]['iou']:.3f} over {len(ious)} objects in {n} scenes "
              f"(colour segmentation vs truth on the same renders: {out[mode]['colour_seg_vs_truth']:.3f})\n"
              f"  by kind: {out[mode]['by_kind']}", flush=True)
    return out


def _by_kind(values: dict[str, list[float]]) -> dict[str, float]:
    return {w: round(statistics.fmean(v), 3) for w, v in sorted(values.items())}


def goal_side(url: str, n: int, steps: int, modes: tuple[str, ...] = MODES) -> dict[str, dict]:
    out = {}
    for mode in modes:
        ious, drawn = [], []
        kinds: dict[str, list[float]] = {}
        for i in range(n):
            words = sample_words(np.random.default_rng([UNSEEN + i, 9]))
            body = dict(prompt=world_prompt(words, mode), objects=list(dict.fromkeys(words)), seed=i, mode=mode,
                        steps=steps, height=64, width=64)
            if mode == "6dof":
                body["image"] = codec.encode_rgb(world_scene(words, mode, UNSEEN + i).rgb)
            r = httpx.post(url + "/v1/generate", json=body, timeout=600)
            r.raise_for_status()
            res = r.json()
            image = codec.decode_rgb(res["image"], "image")
            seg = colour_segmentation(image, body["objects"])
            for w in body["objects"]:
                ious.append(iou(_region(res["objects"][w]), seg[w]))
                drawn.append(bool(seg[w].sum() >= 4))
                kinds.setdefault(w, []).append(float(drawn[-1]))
        out[mode] = {"goals": n, "objects": len(ious), "iou": statistics.fmean(ious),
                     "drawn": float(np.mean(drawn)), "drawn_by_kind": _by_kind(kinds)}
        print(f"goal {mode}: mean IoU {out[mode]['iou']:.3f} against colour segmentation over {len(ious)} objects; "
              f"{out[mode]['drawn']:.0%} of prompted objects drawn\n  drawn by kind: {out[mode]['drawn_by_kind']}",
              flush=True)
    return out


@contextmanager
def serve_all(base_port: int, steps: int, iterations: int) -> Iterator[str]:
    """`paca serve all` on ports from `base_port` (model PACA_MODEL, default toy), ready; yields its router."""
    ports = {k: base_port + i for i, k in enumerate(("GENERATOR", "ATTENTION", "MATCHER", "ORCHESTRATOR", "BRIDGE"))}
    router = f"tcp/127.0.0.1:{base_port + 7}"
    env = os.environ | {f"PACA_{k}_PORT": str(v) for k, v in ports.items()} | {
        "PACA_ROUTER_LISTEN": router, "PACA_STEPS": str(steps), "PACA_MAX_ITERATIONS": str(iterations),
        "PACA_MODEL": os.environ.get("PACA_MODEL", "toy")}
    proc = subprocess.Popen([sys.executable, "-m", "apps.cli", "serve", "all", "--log-level", "warning"], env=env)
    try:
        deadline = time.monotonic() + 300
        while True:
            try:
                if httpx.get(f"http://127.0.0.1:{ports['BRIDGE']}/readyz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("paca serve all did not become ready")
            time.sleep(0.5)
        yield router
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()


def end_to_end(tasks: int, steps: int, iterations: int, base_port: int,
               modes: tuple[str, ...] = MODES, policy: str = "named", only: set[int] | None = None,
               events: bool = False) -> dict[str, dict]:
    from apps.sim.robot import SimRobot

    out: dict[str, dict] = {}
    with serve_all(base_port, steps, iterations) as router:
        for mode in modes:
            placed = total = done = 0
            done_plans: list[int] = []
            t0 = time.perf_counter()
            for i in range(tasks):
                if only is not None and i not in only:
                    continue
                scene = world_scene(None, mode, UNSEEN + 10_000 + i)
                robot = SimRobot(f"bench{i}", scene=scene, connect=router, mode=mode, seed=i, rate_hz=4.0,
                                 policy=policy, on_event=(lambda line: print("   ", line, flush=True)) if events
                                 else (lambda line: None))
                result = robot.run(600)
                n = len(scene.objects)
                ok = sum(result.objects_in_place())
                placed, total, done = placed + ok, total + n, done + int(result.done)
                if result.done:
                    done_plans.append(len(result.plans))
                print(f"  {mode} task {i}: {result.final_state}, {ok}/{n} within tolerance, "
                      f"{len(result.plans)} plans", flush=True)
            out[mode] = {"tasks": tasks, "objects": total, "within_tolerance": placed / max(total, 1),
                         "tasks_done": done, "plans_per_done_task": statistics.fmean(done_plans) if done_plans else 0.0,
                         "s_per_task": (time.perf_counter() - t0) / max(tasks, 1)}
            print(f"e2e {mode} ({policy} robot): {placed}/{total} objects within tolerance "
                  f"({placed / max(total, 1):.0%}), {done} tasks done, "
                  f"{out[mode]['plans_per_done_task']:.2f} plans per done task", flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="toy")
    ap.add_argument("--scenes", type=int, default=100, help="unseen scenes per view for the real side")
    ap.add_argument("--goals", type=int, default=50, help="generated goals per view")
    ap.add_argument("--tasks", type=int, default=30, help="end-to-end tasks per view")
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--iterations", type=int, default=BridgeSettings().max_iterations,
                    help="re-observations per task (default: the robot bridge's, PACA_MAX_ITERATIONS)")
    ap.add_argument("--policy", choices=("named", "pick-point"), default="named",
                    help="what the simulated robots' arms take: the named object at the pick, or whatever is under it")
    ap.add_argument("--only", default="", help="comma-separated task indices to run (default: all of --tasks)")
    ap.add_argument("--events", action="store_true", help="print what each simulated arm did, plan by plan")
    ap.add_argument("--base-port", type=int, default=18100)
    ap.add_argument("--skip", default="", help="comma-separated parts to skip: real, goal, e2e")
    ap.add_argument("--modes", default=",".join(MODES), help="comma-separated views to measure")
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args()
    modes = tuple(m for m in MODES if m in args.modes.split(","))
    skip = set(filter(None, args.skip.split(",")))
    results: dict[str, dict] = {}
    engine = Engine(ModelSpec(model=args.model, device="auto"), queue_size=4)
    with ExitStack() as stack:
        if "real" not in skip:
            app = attention_app(AttentionSettings(model=args.model), engine)
            a = stack.enter_context(Server(app, args.base_port + 10))
            results["real"] = real_side(a.url, args.scenes, args.steps, modes)
        if "goal" not in skip:
            app = generator_app(GeneratorSettings(model=args.model), engine)
            g = stack.enter_context(Server(app, args.base_port + 11))
            results["goal"] = goal_side(g.url, args.goals, args.steps, modes)
    if "e2e" not in skip:
        os.environ["PACA_MODEL"] = args.model
        only = {int(i) for i in args.only.split(",") if i} or None
        results["e2e"] = end_to_end(args.tasks, args.steps, args.iterations, args.base_port + 20, modes, args.policy,
                                    only, args.events)
    if args.markdown and len(modes) == len(MODES):
        print("\n| measure | 3-DoF (top-down) | 6-DoF (oblique) |\n|---|---|---|")
        if "real" in results:
            r = results["real"]
            print(f"| invert: mean region IoU ({r['3dof']['objects']} / {r['6dof']['objects']} objects, "
                  f"{args.scenes} scenes each) | {r['3dof']['iou']:.3f} | {r['6dof']['iou']:.3f} |")
            print(f"| invert: share of objects with IoU > 0.5 | {r['3dof']['share_over_0.5']:.0%} | "
                  f"{r['6dof']['share_over_0.5']:.0%} |")
        if "goal" in results:
            g = results["goal"]
            print(f"| goal: mean region IoU vs colour segmentation ({args.goals} goals each) | "
                  f"{g['3dof']['iou']:.3f} | {g['6dof']['iou']:.3f} |")
            print(f"| goal: prompted objects drawn | {g['3dof']['drawn']:.0%} | {g['6dof']['drawn']:.0%} |")
        if "e2e" in results:
            e = results["e2e"]
            print(f"| e2e: objects within tolerance ({e['3dof']['tasks']} + {e['6dof']['tasks']} tasks, "
                  f"{args.iterations} re-observations) | "
                  f"{e['3dof']['within_tolerance']:.0%} ({e['3dof']['objects']}) | "
                  f"{e['6dof']['within_tolerance']:.0%} ({e['6dof']['objects']}) |")
            print(f"| e2e: tasks done | {e['3dof']['tasks_done']}/{e['3dof']['tasks']} | "
                  f"{e['6dof']['tasks_done']}/{e['6dof']['tasks']} |")


if __name__ == "__main__":
    main()
