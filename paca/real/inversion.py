"""Thread B: encode the real RGB, DDIM-invert it to z_T, reconstruct it with guidance off.

Inversion and reconstruction use the conditional branch only (one UNet pass per step), with the
same line-map ControlNet condition in 6-DoF, so the reconstruction retraces the inversion.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch
from diffusers import DDIMInverseScheduler, DDIMScheduler
from PIL import Image

from paca import deadline
from paca.attention.representation import Representation
from paca.attention.tokens import map_words_to_tokens
from paca.denoise import CaptureOptions, denoise_with_capture, frame_representations, pipeline_for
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


def inverse_scheduler(forward: DDIMScheduler, steps: int) -> DDIMInverseScheduler:
    """An inverse scheduler whose timesteps are exactly the forward ones reversed.

    Built from the forward config so `steps_offset`, spacing and betas carry over: a default
    DDIMInverseScheduler has `steps_offset=0` and would invert along [0, 20, ...] while SD 1.x
    denoises along [..., 21, 1], leaving every step off by one timestep.
    """
    inverse = DDIMInverseScheduler.from_config(forward.config)
    inverse.set_timesteps(steps)
    forward.set_timesteps(steps)
    if not torch.equal(inverse.timesteps.cpu(), forward.timesteps.cpu().flip(0)):
        raise RuntimeError(f"inverse timesteps {inverse.timesteps.tolist()} do not mirror the forward "
                           f"timesteps {forward.timesteps.tolist()}")
    return inverse


def encode_image(models: Models, rgb: np.ndarray) -> torch.Tensor:
    """z_0 = E(x) * scaling_factor, the latent distribution's mean (deterministic)."""
    pipe = models.sd
    x = pipe.image_processor.preprocess(Image.fromarray(rgb)).to(models.device, models.dtype)
    return pipe.vae.encode(x).latent_dist.mean * pipe.vae.config.scaling_factor


def _control_tensor(pipe, control: Image.Image, height: int, width: int, models: Models) -> torch.Tensor:
    return pipe.prepare_image(image=control, width=width, height=height, batch_size=1,
                              num_images_per_prompt=1, device=models.device, dtype=models.dtype,
                              do_classifier_free_guidance=False, guess_mode=False)


def ddim_invert(models: Models, mode: str, latents: torch.Tensor, prompt_embeds: torch.Tensor,
                steps: int, control: torch.Tensor | None = None) -> torch.Tensor:
    """z_0 -> z_T along the mirrored timesteps, eps from the conditional branch only."""
    pipe = pipeline_for(models, mode)
    inverse = inverse_scheduler(pipe.scheduler, steps)
    for t in inverse.timesteps:
        deadline.check()
        kwargs = {}
        if control is not None:
            down, mid = pipe.controlnet(latents, t, encoder_hidden_states=prompt_embeds,
                                        controlnet_cond=control, conditioning_scale=1.0, return_dict=False)
            kwargs = dict(down_block_additional_residuals=down, mid_block_additional_residual=mid)
        eps = pipe.unet(latents, t, encoder_hidden_states=prompt_embeds, return_dict=False, **kwargs)[0]
        latents = inverse.step(eps, t, latents).prev_sample
    return latents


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


def invert_real(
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
) -> RealResult:
    """Thread B for a frame of any size, run at `work_size` (default: the model's native size)."""
    framing = check_invert_args(models, image, prompt, objects, mode, steps, max_side, work_size, fit)
    frame, image = image, framing.to_work(image)
    height = width = framing.work
    pipe = pipeline_for(models, mode)
    timings: dict[str, float] = {}
    warnings: list[str] = []
    line_map = None
    control_img = control = None
    with torch.inference_mode():
        t0 = time.perf_counter()
        if mode == "6dof":
            line_map = framed_line_map(image, framing)
            if line_map.count == 0:
                warnings.append("no lines found in the real image: the ControlNet condition is blank")
            control_img = Image.fromarray(line_map.image)
            control = _control_tensor(pipe, control_img, height, width, models)
        embeds, _ = pipe.encode_prompt(prompt, models.device, 1, do_classifier_free_guidance=False)
        z0 = encode_image(models, image)
        timings["encode"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        z_t = ddim_invert(models, mode, z0, embeds, steps, control)
        timings["invert"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    recon, reps = denoise_with_capture(models, mode, prompt, objects, steps=steps, guidance_scale=GUIDANCE_OFF,
                                       height=height, width=width, control=control_img, latents=z_t,
                                       prompt_embeds=embeds, capture=capture)
    timings["reconstruct"] = time.perf_counter() - t0
    quality = psnr(image, recon)
    if not framing.identity:
        recon = np.where(framing.seen_mask()[..., None], framing.to_frame(recon), frame)
        reps = frame_representations(reps, framing, capture)
        line_map = line_map and line_map.to_frame(framing)
    return RealResult(reconstruction=recon, objects=reps, psnr=quality, line_map=line_map, framing=framing,
                      timings=timings, warnings=warnings)
