"""Model loading: one path for the offline presets, a local folder or a hub id.

Presets build their modules in memory; anything else goes through `from_pretrained`. Both end in
`_assemble`, so the pipelines, schedulers and capture code a request meets are the same either way.
`toy` names the project's own trained folder, `models/toy/`: a folder like any other, which may
carry its own `controlnet/` and `depth/` and a `paca.json` naming the layers its attention is read at.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import torch
from diffusers import (
    ControlNetModel,
    DDIMScheduler,
    MarigoldDepthPipeline,
    StableDiffusionControlNetPipeline,
    StableDiffusionPipeline,
)
from diffusers.models.attention_processor import AttnProcessor2_0

from paca.attention.capture import DEFAULT_LAYER_FACTORS
from paca.models import presets
from paca.models.device import resolve_device, resolve_dtype

log = logging.getLogger(__name__)

DEFAULT_CONTROLNET = "lllyasviel/control_v11p_sd15_mlsd"
DEFAULT_DEPTH = "prs-eth/marigold-depth-v1-1"
TOY = Path(__file__).resolve().parents[2] / "models" / "toy"
NAMED = {"toy": TOY}


def model_source(name: str) -> str:
    """A folder the project names ('toy'), else the name itself: a hub id or a folder."""
    return str(NAMED[name]) if name in NAMED else name


def bundled(model: str, part: str) -> str | None:
    """`<folder>/<part>` when a local model folder carries that part (a ControlNet or a depth pipeline)."""
    path = Path(model_source(model)) / part
    return str(path) if (path / "config.json").exists() or (path / "model_index.json").exists() else None


def folder_meta(model: str) -> dict:
    """What a folder's `paca.json` says (native size, capture layers); empty for anything else."""
    path = Path(model_source(model)) / "paca.json"
    return json.loads(path.read_text()) if path.is_file() else {}


@dataclass(frozen=True)
class ModelSpec:
    """What to load. `controlnet` and `depth` default to the preset itself, to the folder's own
    `controlnet/` and `depth/`, or else to the public line ControlNet and Marigold checkpoints."""

    model: str = "toy"
    controlnet: str | None = None
    depth: str | None = None
    device: str = "auto"
    dtype: str = "auto"
    seed: int = 0

    def controlnet_source(self) -> str:
        if self.controlnet:
            return model_source(self.controlnet)
        if self.model in presets.PRESETS:
            return self.model
        return bundled(self.model, "controlnet") or DEFAULT_CONTROLNET

    def depth_source(self) -> str:
        if self.depth:
            return model_source(self.depth)
        if self.model in presets.PRESETS:
            return self.model
        return bundled(self.model, "depth") or DEFAULT_DEPTH


@dataclass
class Models:
    """The loaded pipelines. Not thread-safe: one thread uses them (the services: the step scheduler's)."""

    spec: ModelSpec
    device: torch.device
    dtype: torch.dtype
    sd: StableDiffusionPipeline
    controlnet: StableDiffusionControlNetPipeline | None = None
    depth: MarigoldDepthPipeline | None = None
    info: dict = field(default_factory=dict)
    layer_factors: tuple[int, ...] = DEFAULT_LAYER_FACTORS  # where capture reads attention (see capture.py)

    @property
    def vae_scale_factor(self) -> int:
        return self.sd.vae_scale_factor

    @property
    def native_size(self) -> int:
        """The side the model was trained at, as diffusers pipelines default to (512 for SD 1.5, 64 for toy)."""
        return int(self.sd.unet.config.sample_size) * self.vae_scale_factor


def _cast(obj, dtype: torch.dtype):
    """Presets are built in fp32; cast only when asked, as `from_pretrained` does with `torch_dtype`."""
    return obj if dtype == torch.float32 else obj.to(dtype=dtype)


def _load_sd(spec: ModelSpec, dtype: torch.dtype) -> StableDiffusionPipeline:
    if spec.model in presets.PRESETS:
        m = presets.build_sd(spec.model, spec.seed)
        pipe = StableDiffusionPipeline(vae=m.vae, text_encoder=m.text_encoder, tokenizer=m.tokenizer,
                                       unet=m.unet, scheduler=m.scheduler, safety_checker=None,
                                       feature_extractor=None, requires_safety_checker=False)
        return _cast(pipe, dtype)
    source = model_source(spec.model)
    if spec.model in NAMED and not Path(source).is_dir():
        raise FileNotFoundError(f"{source} does not exist: train it with `make train-toy`")
    return StableDiffusionPipeline.from_pretrained(source, dtype=dtype, safety_checker=None,
                                                   requires_safety_checker=False)


def _load_controlnet(spec: ModelSpec, sd: StableDiffusionPipeline, dtype: torch.dtype) -> ControlNetModel:
    source = spec.controlnet_source()
    if source in presets.PRESETS:
        return _cast(presets.build_controlnet(source, sd.unet, spec.seed), dtype)
    return ControlNetModel.from_pretrained(source, dtype=dtype)


def _load_depth(spec: ModelSpec, sd: StableDiffusionPipeline, dtype: torch.dtype) -> MarigoldDepthPipeline:
    source = spec.depth_source()
    if source in presets.PRESETS:
        scheduler = DDIMScheduler.from_config(sd.scheduler.config, prediction_type="v_prediction",
                                              timestep_spacing="trailing")
        return _cast(MarigoldDepthPipeline(unet=presets.build_depth_unet(source, spec.seed), vae=sd.vae,
                                     scheduler=scheduler, text_encoder=sd.text_encoder,
                                     tokenizer=sd.tokenizer, prediction_type="depth",
                                     scale_invariant=True, shift_invariant=True,
                                     default_denoising_steps=1, default_processing_resolution=0), dtype)
    return MarigoldDepthPipeline.from_pretrained(source, dtype=dtype)


def ensure_depth(models: Models) -> MarigoldDepthPipeline:
    """Load the depth model on first use, for processes that did not ask for it up front."""
    if models.depth is None:
        dp = _load_depth(models.spec, models.sd, models.dtype).to(models.device)
        dp.set_progress_bar_config(disable=True)
        models.depth = dp
        models.info["depth"] = models.spec.depth_source()
    return models.depth


def load_models(spec: ModelSpec, controlnet: bool = True, depth: bool = True) -> Models:
    device = resolve_device(spec.device)
    dtype = resolve_dtype(spec.dtype, device)
    sd = _load_sd(spec, dtype)
    cn = _load_controlnet(spec, sd, dtype) if controlnet else None
    dp = _load_depth(spec, sd, dtype) if depth else None
    return _assemble(spec, device, dtype, sd, cn, dp)


def fast_path(*modules, device: torch.device) -> None:
    """On CUDA: channels_last convolutions (cuDNN's fast layout for fp16) and SDPA in every attention layer.

    Capture swaps SDPA out only in the cross-attention layers, only at the steps it records.
    """
    for module in modules:
        if module is None:
            continue
        if device.type == "cuda":
            module.to(device=device, memory_format=torch.channels_last)
        if hasattr(module, "set_attn_processor") and not all(
                isinstance(p, AttnProcessor2_0) for p in module.attn_processors.values()):
            module.set_attn_processor(AttnProcessor2_0())


def _assemble(spec: ModelSpec, device: torch.device, dtype: torch.dtype, sd: StableDiffusionPipeline,
              cn: ControlNetModel | None, dp: MarigoldDepthPipeline | None) -> Models:
    # The paper samples with DDIM; real SD checkpoints ship PNDM, so the scheduler is replaced here.
    sd.scheduler = DDIMScheduler.from_config(sd.scheduler.config)
    sd = sd.to(device)
    fast_path(sd.unet, cn, device=device)
    sd.set_progress_bar_config(disable=True)
    cn_pipe = None
    if cn is not None:
        cn_pipe = StableDiffusionControlNetPipeline(
            vae=sd.vae, text_encoder=sd.text_encoder, tokenizer=sd.tokenizer, unet=sd.unet,
            controlnet=cn.to(device), scheduler=sd.scheduler, safety_checker=None,
            feature_extractor=None, requires_safety_checker=False)
        cn_pipe.set_progress_bar_config(disable=True)
    if dp is not None:
        dp = dp.to(device)
        dp.set_progress_bar_config(disable=True)
    meta = folder_meta(spec.model) if spec.model not in presets.PRESETS else {}
    factors = tuple(meta.get("layer_factors", DEFAULT_LAYER_FACTORS))
    info = {"model": spec.model, "controlnet": spec.controlnet_source() if cn is not None else None,
            "depth": spec.depth_source() if dp is not None else None, "device": str(device),
            "dtype": str(dtype).removeprefix("torch."), "layer_factors": list(factors)}
    log.info("models loaded: %s", info)
    return Models(spec=spec, device=device, dtype=dtype, sd=sd, controlnet=cn_pipe, depth=dp, info=info,
                  layer_factors=factors)
