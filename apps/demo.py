"""The method in-process on a synthetic scene: goal, real-scene inversion, representations, pictures.

This is what `make demo` runs until the orchestrator and robot bridge carry it over zenoh.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from paca.attention.representation import Representation
from paca.errors import InputError
from paca.goal import generate_goal
from paca.limits import MODES
from paca.matching import match
from paca.models import Models, ModelSpec, load_models
from paca.pictures import outline
from paca.real import invert_real
from paca.scenes.world import SIZE, world_prompt, world_scene

OBJECTS = ["apple", "orange", "plate"]
REAL_WEIGHTS = ("For Stable Diffusion set PACA_MODEL to an SD 1.5 folder or hub id (e.g. "
                "PACA_MODEL=stable-diffusion-v1-5/stable-diffusion-v1-5), with PACA_CONTROLNET_MODEL and "
                "PACA_DEPTH_MODEL for 6-DoF.")
PRESET_NOTE = (
    "The '{model}' preset has random weights: its goal and reconstruction pictures are noise and its "
    "attention maps carry no meaning; the pictures show the pipeline runs end to end. " + REAL_WEIGHTS
)
TOY_NOTE = (
    "The 'toy' model was trained by PACA on synthetic 64 px tables with supervised cross-attention: it "
    "shows the pipeline working end to end, not how Stable Diffusion's attention behaves. " + REAL_WEIGHTS
)


def model_note(model: str) -> str:
    """What the pictures of `model` mean; empty for real weights."""
    if model in ("tiny", "sd15-random"):
        return PRESET_NOTE.format(model=model)
    return TOY_NOTE if model == "toy" else ""


def overlay(rgb: np.ndarray, rep: Representation) -> np.ndarray:
    """The T/2 map as a heat map over the image, region outlined in white, core in green."""
    heat = cv2.cvtColor(cv2.applyColorMap((rep.mid * 255).astype(np.uint8), cv2.COLORMAP_JET), cv2.COLOR_BGR2RGB)
    return outline((0.5 * rgb + 0.5 * heat).astype(np.uint8), rep.region, rep.core)


PICTURE_SIDE = 512  # the demo's pictures are at least this big on their shorter side, so a person can read them


def enlargement(shape: tuple[int, ...], min_side: int = PICTURE_SIDE) -> int:
    """The whole factor that brings the shorter side of `shape` to at least `min_side`."""
    return max(1, -(-min_side // min(shape[:2])))


def enlarge(image: np.ndarray, factor: int) -> np.ndarray:
    """Pixels repeated `factor` times each way: a model's 64 px picture stays crisp at 512 px."""
    if factor == 1:
        return image
    out = cv2.resize(image.astype(np.uint8), None, fx=factor, fy=factor, interpolation=cv2.INTER_NEAREST)
    return out.astype(bool) if image.dtype == np.bool_ else out


def label(image: np.ndarray, text: str, origin: tuple[int, int], scale: float = 0.6) -> np.ndarray:
    """White text with a dark outline: legible on any picture."""
    stroke = max(1, round(scale * 2.2))
    for colour, width in (((0, 0, 0), stroke + 3), ((255, 255, 255), stroke)):
        cv2.putText(image, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, width, cv2.LINE_AA)
    return image


def arrows(rgb: np.ndarray, moves: list[tuple[str, tuple[float, float], tuple[float, float]]],
           factor: int = 1) -> np.ndarray:
    """Pick (dot) to place (arrow head) for every (word, pick pixel, place pixel), on `rgb` enlarged by `factor`."""
    out = np.ascontiguousarray(enlarge(rgb, factor))
    big = factor > 1 or min(rgb.shape[:2]) >= PICTURE_SIDE
    k = max(1.0, max(out.shape[:2]) / 512)  # a camera-sized frame is shrunk onto the sheet: draw to survive it
    for word, pick, place in moves:
        p = tuple(round((float(v) + 0.5) * factor - 0.5) for v in pick)
        q = tuple(round((float(v) + 0.5) * factor - 0.5) for v in place)
        cv2.circle(out, p, round(6 * k) if big else 3, (255, 255, 0), -1)
        cv2.arrowedLine(out, p, q, (255, 255, 0), round(2 * k) if big else 1, cv2.LINE_AA, tipLength=0.15)
        if big:
            label(out, word, (p[0] + round(10 * k), p[1] - round(10 * k)), 0.9 * k)
        else:
            cv2.putText(out, word, (p[0] + 4, p[1] - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1)
    return out


def sheet(rows: list[list[tuple[str, np.ndarray]]], side: int = 320) -> np.ndarray:
    """Captioned panels in rows, each scaled to `side` px on its longer side: the whole task in one picture."""
    band, gap = 28, 6
    cells = []
    for row in rows:
        for caption, image in row:
            h, w = image.shape[:2]
            k = side / max(h, w)
            how = cv2.INTER_NEAREST if k >= 1 else cv2.INTER_AREA  # crisp model pixels; no aliasing when shrinking
            cells.append((caption, cv2.resize(image, (round(w * k), round(h * k)), interpolation=how)))
    cell_h = max(c[1].shape[0] for c in cells) + band
    cols = max(len(r) for r in rows)
    out = np.full((len(rows) * (cell_h + gap) + gap, cols * (side + gap) + gap, 3), 24, np.uint8)
    i = 0
    for r, row in enumerate(rows):
        for c in range(len(row)):
            caption, image = cells[i]
            i += 1
            y, x = gap + r * (cell_h + gap), gap + c * (side + gap)
            out[y + band:y + band + image.shape[0], x:x + image.shape[1]] = image
            label(out, caption, (x + 2, y + band - 8), 0.55)
    return out


def plan(goal, real, scene, mode: str):
    """Step 4 and 5 on the two representations; None with the reason when matching refuses them."""
    reps = {side: {w: {"region": r.region, "core": r.core} for w, r in res.objects.items()}
            for side, res in (("goal", goal), ("real", real))}
    try:
        return match(reps["goal"], reps["real"], mode=mode, real_depth=scene.depth,
                     goal_depth=goal.depth if mode == "6dof" else None, intrinsics=scene.intrinsics,
                     region_scale=real.framing.scale if real.framing else 1.0), None
    except InputError as exc:
        return None, str(exc)


def _save(path: Path, rgb: np.ndarray) -> None:
    Image.fromarray(rgb).save(path)


def run_mode(models: Models, mode: str, out: Path, size: int, steps: int, seed: int) -> dict:
    scene = world_scene(OBJECTS, mode, seed, size)
    prompt = world_prompt(OBJECTS, mode)
    goal = generate_goal(models, prompt, OBJECTS, seed=seed, mode=mode, image=scene.rgb, steps=steps,
                         height=size, width=size, depth=mode == "6dof")
    real = invert_real(models, scene.rgb, prompt, OBJECTS, mode=mode, steps=steps)
    t0 = time.perf_counter()
    result, refused = plan(goal, real, scene, mode)
    match_s = time.perf_counter() - t0
    d = out / mode
    d.mkdir(parents=True, exist_ok=True)
    plan_json = result.to_dict() if result is not None else {"error": refused}
    (d / "plan.json").write_text(json.dumps(plan_json, indent=2))
    k = enlargement(scene.rgb.shape)
    if result is not None:
        _save(d / "pick_place.png", arrows(scene.rgb, [(m.word, m.pick_pixel, m.place_pixel) for m in result.objects],
                                           k))
    _save(d / "real.png", enlarge(scene.rgb, k))
    _save(d / "goal.png", enlarge(goal.image, k))
    _save(d / "reconstruction.png", enlarge(real.reconstruction, k))
    if goal.line_map is not None:
        _save(d / "line_map.png", enlarge(goal.line_map.image, k))
    if goal.depth is not None:
        _save(d / "goal_depth.png", enlarge((np.nan_to_num(goal.depth) * 255).astype(np.uint8), k))
    for word in OBJECTS:
        _save(d / f"attention_goal_{word}.png", enlarge(overlay(goal.image, goal.objects[word]), k))
        _save(d / f"attention_real_{word}.png", enlarge(overlay(scene.rgb, real.objects[word]), k))
    return {
        "prompt": prompt,
        "psnr": real.psnr,
        "line_segments": goal.line_map.count if goal.line_map is not None else None,
        "timings": {"goal": goal.timings, "real": real.timings, "match": match_s},
        "matched": len(result.objects) if result is not None else 0,
        "unmatched": [u.reason for u in result.unmatched] if result is not None else [],
        "match_error": refused,
        "warnings": goal.warnings + real.warnings,
        "region_fraction": {
            side: {w: float(r.objects[w].region.mean()) for w in OBJECTS} for side, r in (("goal", goal),
                                                                                        ("real", real))
        },
    }


def run_demo(out_dir: str | Path, spec: ModelSpec | None = None, size: int = SIZE, steps: int = 50,
             seed: int = 0) -> dict:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    spec = spec or ModelSpec()
    t0 = time.perf_counter()
    models = load_models(spec)
    summary = {"model": models.info, "size": size, "steps": steps, "seed": seed,
               "load_s": time.perf_counter() - t0, "modes": {}}
    for mode in MODES:
        summary["modes"][mode] = run_mode(models, mode, out, size, steps, seed)
        m = summary["modes"][mode]
        print(f"{mode}: reconstruction PSNR {m['psnr']:.1f} dB, {m['matched']} instances matched, "
              f"{len(m['unmatched'])} unmatched{' (' + m['match_error'] + ')' if m['match_error'] else ''}",
              flush=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"pictures and summary.json written to {out.resolve()}")
    print(model_note(spec.model))
    return summary
