"""Thread B: encode the real RGB, DDIM-invert it to z_T, reconstruct it with guidance off.

Inversion and reconstruction use the conditional branch only (one UNet pass per step), with the
same line-map ControlNet condition in 6-DoF, so the reconstruction retraces the inversion.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch
from PIL import Image

from paca.attention.representation import Representation
from paca.attention.tokens import map_words_to_tokens
from paca.batching import DenoiseJob, Program, inverse_schedule, run_program
from paca.denoise import (
    CaptureOptions,
    control_tensor,
    denoise_program,
    frame_representations,
    pipeline_for,
    text_embeds,
)
from paca.framing import FIT, Framing
from paca.goal.lines import LineMap, framed_line_map
from paca.limits import check_mode, check_steps, check_work_size
from paca.models import Models

GUIDANCE_OFF = 1.0  # diffusers skips classifier-free guidance at scale <= 1: conditional branch only


@dataclass
class RealResult:
    """Everything on the frame's pixels; `psnr` compares the reconstruction with what the model saw."""

    reconstruction: np.ndarray
    objects: dict[str, Representation]
    psnr: float
    line_map: LineMap | None = None
    framing: Framing | None = None
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


def encode_image(models: Models, rgb: np.ndarray) -> torch.Tensor:
    """z_0 = E(x) * scaling_factor, the latent distribution's mean (deterministic)."""
    pipe = models.sd
    x = pipe.image_processor.preprocess(Image.fromarray(rgb)).to(models.device, models.dtype)
    return pipe.vae.encode(x).latent_dist.mean * pipe.vae.config.scaling_factor


def inversion_job(models: Models, mode: str, latents: torch.Tensor, prompt_embeds: torch.Tensor, steps: int,
                  control: torch.Tensor | None = None) -> DenoiseJob:
    """z_0 -> z_T along the mirrored timesteps, eps from the conditional branch only."""
    pipe = pipeline_for(models, mode)
    return DenoiseJob(latents=latents, schedule=inverse_schedule(pipe.scheduler.config, steps), embeds=prompt_embeds,
                      guidance_scale=GUIDANCE_OFF, control=control, kind="invert")


def ddim_invert(models: Models, mode: str, latents: torch.Tensor, prompt_embeds: torch.Tensor,
                steps: int, control: torch.Tensor | None = None) -> torch.Tensor:
    """`inversion_job` run alone."""
    def program() -> Program[torch.Tensor]:
        job = yield inversion_job(models, mode, latents, prompt_embeds, steps, control)
        return job.latents

    return run_program(models, program())


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else float(10.0 * np.log10(255.0**2 / mse))


def check_invert_args(models: Models, image: np.ndarray, prompt: str, objects: list[str], mode: str,
                      steps: int, max_side: int, work_size: int | None = None, fit: str = FIT) -> Framing:
    """Every argument check of `invert_real`, cheap enough to run before a request is queued."""
    check_mode(mode)
    check_steps(steps)
    work = check_work_size(models, work_size, max_side)
    framing = Framing.of(image.shape[0], image.shape[1], work, fit, field="image")
    map_words_to_tokens(pipeline_for(models, mode).tokenizer, prompt, objects)
    return framing


def real_program(
    models: Models,
    image: np.ndarray,
    prompt: str,
    objects: list[str],
    *,
    mode: str = "3dof",
    steps: int = 50,
    capture: CaptureOptions | None = None,
    max_side: int = 1024,
    work_size: int | None = None,
    fit: str = FIT,
) -> Program[RealResult]:
    """`invert_real` as a program of the step scheduler: inversion, then reconstruction, two jobs."""
    framing = check_invert_args(models, image, prompt, objects, mode, steps, max_side, work_size, fit)
    frame, image = image, framing.to_work(image)
    height = width = framing.work
    timings: dict[str, float] = {}
    warnings: list[str] = []
    line_map = None
    control_img = control = None
    t0 = time.perf_counter()
    with torch.inference_mode():
        if mode == "6dof":
            line_map = framed_line_map(image, framing)
            if line_map.count == 0:
                warnings.append("no lines found in the real image: the ControlNet condition is blank")
            control_img = Image.fromarray(line_map.image)
            control = control_tensor(models, control_img, height, width)
        embeds = text_embeds(models, mode, prompt, cfg=False)
        z0 = encode_image(models, image)
    timings["encode"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    inverted = yield inversion_job(models, mode, z0, embeds, steps, control)
    timings["invert"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    recon, reps = yield from denoise_program(models, mode, prompt, objects, steps=steps, guidance_scale=GUIDANCE_OFF,
                                             height=height, width=width, control=control_img,
                                             latents=inverted.latents, prompt_embeds=embeds, capture=capture,
                                             kind="reconstruct")
    timings["reconstruct"] = time.perf_counter() - t0
    quality = psnr(image, recon)
    if not framing.identity:
        recon = np.where(framing.seen_mask()[..., None], framing.to_frame(recon), frame)
        reps = frame_representations(reps, framing, capture)
        line_map = line_map and line_map.to_frame(framing)
    return RealResult(reconstruction=recon, objects=reps, psnr=quality, line_map=line_map, framing=framing,
                      timings=timings, warnings=warnings)


def invert_real(models: Models, image: np.ndarray, prompt: str, objects: list[str], **kwargs) -> RealResult:
    """Thread B for a frame of any size, run at `work_size` (default: the model's native size).

    Keywords are `real_program`'s.
    """
    return run_program(models, real_program(models, image, prompt, objects, **kwargs))
