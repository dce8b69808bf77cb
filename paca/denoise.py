"""One denoising pass through a diffusers pipeline with cross-attention capture.

Thread A (goal generation) and thread B (reconstruction of the inverted real scene) both end here,
so both representations come from the same capture code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from PIL import Image

from paca.attention import AttentionStore, capture_cross_attention, map_words_to_tokens
from paca.attention.capture import default_record_steps
from paca.attention.representation import TAU_CORE, TAU_REGION, Representation, joint_representation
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


def denoise_with_capture(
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
) -> tuple[np.ndarray, dict[str, Representation]]:
    """Run the pipeline once; return the uint8 image and each object's representation."""
    capture = capture or CaptureOptions()
    pipe = pipeline_for(models, mode)
    words = map_words_to_tokens(pipe.tokenizer, prompt, objects)
    record = capture.record_steps or default_record_steps(steps)
    check_record_steps(tuple(record), steps)
    f = models.vae_scale_factor
    # diffusers runs classifier-free guidance exactly when guidance_scale > 1.
    store = AttentionStore(words, record, (height // f, width // f), (height, width),
                           cfg=guidance_scale > 1.0, layer_factors=capture.layer_factors or models.layer_factors)
    kwargs = dict(num_inference_steps=steps, guidance_scale=guidance_scale, height=height, width=width,
                  generator=generator, latents=latents, output_type="np",
                  callback_on_step_end=store.on_step_end)
    if prompt_embeds is not None:
        kwargs["prompt_embeds"] = prompt_embeds
    else:
        kwargs["prompt"] = prompt
    if mode == "6dof":
        kwargs["image"] = control
    with torch.inference_mode(), capture_cross_attention(pipe.unet, store):
        out = pipe(**kwargs)
    image = to_uint8(out.images[0])
    mid, final = store.normalized(record[0]), store.normalized(record[1])
    reps = {
        w.word: joint_representation(mid[0, i].cpu().numpy(), final[0, i].cpu().numpy(),
                                     capture.tau_region, capture.tau_core)
        for i, w in enumerate(words)
    }
    return image, reps


def frame_representations(reps: dict[str, Representation], framing: Framing,
                          capture: CaptureOptions | None = None) -> dict[str, Representation]:
    """Representations on the frame's pixels: the maps interpolated there, then thresholded again.

    Thresholding the interpolated maps, not resizing the masks, gives regions as smooth as the maps
    at any frame size; pixels the model did not see read 0.
    """
    capture = capture or CaptureOptions()
    return {w: joint_representation(framing.to_frame(r.mid), framing.to_frame(r.final), capture.tau_region,
                                    capture.tau_core) for w, r in reps.items()}
