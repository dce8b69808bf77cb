"""Offline presets: real diffusers/transformers modules built from configs with seeded weights.

`tiny` keeps SD 1.x's shape where the method depends on it (4 latent channels, VAE factor 8,
cross-attention in down, mid and up blocks at three resolutions, a 77-token CLIP context) at a
size that runs on a CPU in seconds. `sd15-random` is SD 1.5's exact architecture with random
weights: compute does not depend on weight values, so it gives honest timings without a download.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from diffusers import AutoencoderKL, ControlNetModel, DDIMScheduler, UNet2DConditionModel
from transformers import CLIPTextConfig, CLIPTextModel, CLIPTokenizer

from paca.models.tokenizer import build_tokenizer

PRESETS = ("tiny", "sd15-random")


@dataclass
class PresetModules:
    unet: UNet2DConditionModel
    vae: AutoencoderKL
    text_encoder: CLIPTextModel
    tokenizer: CLIPTokenizer
    scheduler: DDIMScheduler


def sd_scheduler() -> DDIMScheduler:
    """SD 1.x's training schedule (scaled-linear betas, `steps_offset=1`), sampled with DDIM."""
    return DDIMScheduler(
        num_train_timesteps=1000,
        beta_start=0.00085,
        beta_end=0.012,
        beta_schedule="scaled_linear",
        clip_sample=False,
        set_alpha_to_one=False,
        steps_offset=1,
        prediction_type="epsilon",
    )


def _unet_kwargs(name: str) -> dict:
    if name == "tiny":
        return dict(
            sample_size=8,  # 64 px: the size the tests run at
            block_out_channels=(32, 32, 64, 64),
            layers_per_block=1,
            norm_num_groups=8,
            cross_attention_dim=64,
            attention_head_dim=4,
        )
    # UNet2DConditionModel's defaults are SD 1.5's UNet, but for the text width (CLIP ViT-L/14: 768).
    return dict(sample_size=64, cross_attention_dim=768)


def _vae_kwargs(name: str) -> dict:
    channels = (8, 16, 32, 32) if name == "tiny" else (128, 256, 512, 512)
    return dict(
        in_channels=3,
        out_channels=3,
        down_block_types=("DownEncoderBlock2D",) * 4,
        up_block_types=("UpDecoderBlock2D",) * 4,
        block_out_channels=channels,
        layers_per_block=1 if name == "tiny" else 2,
        latent_channels=4,
        norm_num_groups=8 if name == "tiny" else 32,
        sample_size=512,
    )


def text_config(name: str, tokenizer: CLIPTokenizer) -> CLIPTextConfig:
    ids = dict(bos_token_id=tokenizer.bos_token_id, eos_token_id=tokenizer.eos_token_id,
               pad_token_id=tokenizer.pad_token_id)
    if name == "tiny":
        return CLIPTextConfig(vocab_size=len(tokenizer), hidden_size=64, intermediate_size=128,
                              num_hidden_layers=2, num_attention_heads=4, max_position_embeddings=77,
                              projection_dim=64, **ids)
    # CLIP ViT-L/14's text tower, as in SD 1.5.
    return CLIPTextConfig(vocab_size=49408, hidden_size=768, intermediate_size=3072,
                          num_hidden_layers=12, num_attention_heads=12, max_position_embeddings=77,
                          hidden_act="quick_gelu", projection_dim=768, **ids)


def check_preset(name: str) -> None:
    if name not in PRESETS:
        raise ValueError(f"preset must be one of {PRESETS}, got {name!r}")


def build_sd(name: str, seed: int = 0) -> PresetModules:
    check_preset(name)
    tokenizer = build_tokenizer()
    torch.manual_seed(seed)
    unet = UNet2DConditionModel(**_unet_kwargs(name))
    torch.manual_seed(seed + 1)
    vae = AutoencoderKL(**_vae_kwargs(name))
    torch.manual_seed(seed + 2)
    text_encoder = CLIPTextModel(text_config(name, tokenizer))
    return PresetModules(unet, vae, text_encoder.eval(), tokenizer, sd_scheduler())


def build_controlnet(name: str, unet: UNet2DConditionModel, seed: int = 0) -> ControlNetModel:
    """A line ControlNet copied from the UNet, as `ControlNetModel.from_unet` trains one."""
    check_preset(name)
    torch.manual_seed(seed + 3)
    channels = (8, 16, 32, 32) if name == "tiny" else (16, 32, 96, 256)
    controlnet = ControlNetModel.from_unet(unet, conditioning_embedding_out_channels=channels)
    # Zero convolutions start at zero; perturb them so the condition visibly steers the random model.
    with torch.no_grad():
        for block in [*controlnet.controlnet_down_blocks, controlnet.controlnet_mid_block]:
            block.weight.normal_(0.0, 0.02)
    return controlnet


def build_depth_unet(name: str, seed: int = 0) -> UNet2DConditionModel:
    """Marigold's UNet: 8 input channels (image latent + depth latent), 4 out."""
    check_preset(name)
    torch.manual_seed(seed + 4)
    return UNet2DConditionModel(in_channels=8, out_channels=4, **_unet_kwargs(name))
