"""One denoising pass with cross-attention capture, as a job of the step scheduler.

Thread A (goal generation) and thread B (reconstruction of the inverted real scene) both end here,
so both representations come from the same capture code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from PIL import Image

from paca.attention import AttentionStore, map_words_to_tokens
from paca.attention.capture import default_record_steps
from paca.attention.representation import TAU_CORE, TAU_REGION, Representation, joint_representation
from paca.attention.tokens import tokenizer_lock
from paca.batching import DenoiseJob, Program, forward_schedule, run_program
from paca.errors import InputError
from paca.framing import Framing
from paca.limits import check_record_steps
from paca.models import Models


@dataclass
class CaptureOptions:
    record_steps: tuple[int, int] | None = None  # loop indices of (T/2, last); None = the paper's
    layer_factors: tuple[int, ...] | None = None  # None = the model's own (Models.layer_factors)
    tau_region: float = TAU_REGION
    tau_core: float = TAU_CORE


def to_uint8(images: np.ndarray) -> np.ndarray:
    return (np.clip(images, 0.0, 1.0) * 255.0).round().astype(np.uint8)


def pipeline_for(models: Models, mode: str):
    if mode == "6dof":
        if models.controlnet is None:
            raise InputError("mode", "6dof needs a ControlNet, which this service did not load")
        return models.controlnet
    return models.sd


def control_tensor(models: Models, control: Image.Image, height: int, width: int) -> torch.Tensor:
    """The ControlNet condition as the ControlNet pipeline prepares it, one copy (a job repeats it per row)."""
    return models.controlnet.prepare_image(image=control, width=width, height=height, batch_size=1,
                                           num_images_per_prompt=1, device=models.device, dtype=models.dtype,
                                           do_classifier_free_guidance=False, guess_mode=False)


def text_embeds(models: Models, mode: str, prompt: str, cfg: bool,
                prompt_embeds: torch.Tensor | None = None) -> torch.Tensor:
    """(1, L, D), or (2, L, D) as [uncond, cond] with guidance: how diffusers' pipelines batch the text."""
    pipe = pipeline_for(models, mode)
    with tokenizer_lock(pipe.tokenizer):  # the tokenizer is shared with the services' argument checks
        cond, uncond = pipe.encode_prompt(None if prompt_embeds is not None else prompt, models.device, 1, cfg,
                                          prompt_embeds=prompt_embeds)
    return torch.cat([uncond, cond]) if cfg else cond


def decode(models: Models, latents: torch.Tensor, generator: torch.Generator | None = None) -> np.ndarray:
    """z_0 -> uint8 image, as the pipelines decode it (no safety checker: every image denormalised)."""
    pipe = models.sd
    image = pipe.vae.decode(latents / pipe.vae.config.scaling_factor, return_dict=False, generator=generator)[0]
    return to_uint8(pipe.image_processor.postprocess(image, output_type="np", do_denormalize=[True])[0])


def denoise_program(
    models: Models,
    mode: str,
    prompt: str,
    objects: list[str],
    *,
    steps: int,
    guidance_scale: float,
    height: int,
    width: int,
    control: Image.Image | None = None,
    latents: torch.Tensor | None = None,
    prompt_embeds: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
    capture: CaptureOptions | None = None,
    kind: str = "generate",
) -> Program[tuple[np.ndarray, dict[str, Representation]]]:
    """One denoising pass with capture, as a program of the step scheduler (see `paca.batching`).

    The same computation as the diffusers pipeline called with these arguments (DDIM, eta = 0, the
    ControlNet at scale 1 in 6-DoF), written as one job so it can share UNet calls with others.
    Returns the uint8 image and each object's representation.
    """
    capture = capture or CaptureOptions()
    pipe = pipeline_for(models, mode)
    words = map_words_to_tokens(pipe.tokenizer, prompt, objects)
    record = capture.record_steps or default_record_steps(steps)
    check_record_steps(tuple(record), steps)
    f = models.vae_scale_factor
    cfg = guidance_scale > 1.0
    store = AttentionStore(words, record, (height // f, width // f), (height, width), cfg=cfg,
                           layer_factors=capture.layer_factors or models.layer_factors)
    with torch.inference_mode():
        embeds = text_embeds(models, mode, prompt, cfg, prompt_embeds)
        start = pipe.prepare_latents(1, pipe.unet.config.in_channels, height, width, embeds.dtype, models.device,
                                     generator, latents)
        cond = control_tensor(models, control, height, width) if mode == "6dof" else None
    job = yield DenoiseJob(latents=start, schedule=forward_schedule(pipe.scheduler.config, steps), embeds=embeds,
                           guidance_scale=guidance_scale, control=cond, store=store, kind=kind)
    with torch.inference_mode():
        image = decode(models, job.latents, generator)
    mid, final = store.normalized(record[0]), store.normalized(record[1])
    reps = {
        w.word: joint_representation(mid[0, i].cpu().numpy(), final[0, i].cpu().numpy(),
                                     capture.tau_region, capture.tau_core)
        for i, w in enumerate(words)
    }
    return image, reps


def denoise_with_capture(models: Models, mode: str, prompt: str, objects: list[str],
                         **kwargs) -> tuple[np.ndarray, dict[str, Representation]]:
    """`denoise_program` run alone, to the end, on this thread."""
    return run_program(models, denoise_program(models, mode, prompt, objects, **kwargs))


def frame_representations(reps: dict[str, Representation], framing: Framing,
                          capture: CaptureOptions | None = None) -> dict[str, Representation]:
    """Representations on the frame's pixels: the maps interpolated there, then thresholded again.

    Thresholding the interpolated maps, not resizing the masks, gives regions as smooth as the maps
    at any frame size; pixels the model did not see read 0.
    """
    capture = capture or CaptureOptions()
    return {w: joint_representation(framing.to_frame(r.mid), framing.to_frame(r.final), capture.tau_region,
                                    capture.tau_core) for w, r in reps.items()}
