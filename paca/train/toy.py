"""Training of the `toy` model: a small tabletop latent diffusion model whose attention finds objects.

Four stages on toy-world scenes (`paca.train.data`), each a standard diffusers module saved with
`save_pretrained`, so `PACA_MODEL=toy` loads it through the same `from_pretrained` code as SD 1.5:

1. VAE (16/32/64 channels, factor 4: a 64 px image is a 16x16x4 latent), on images and depth maps,
   with an L1 loss weighted towards object pixels (see `train_vae`).
2. Text encoder (2 layers, 64 wide) and UNet (32/64/64, cross-attention at 16x16 and 8x8) jointly,
   on the denoising loss plus a binary cross-entropy between each object token's cross-attention
   probabilities and the object's mask (see `AttentionTerm`).
3. A line ControlNet copied from the UNet, on (real image's Hough lines, goal image) pairs.
4. A Marigold-style depth UNet (image latent + noise in, depth latent out, one step).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from diffusers import (
    AutoencoderKL,
    ControlNetModel,
    DDIMScheduler,
    MarigoldDepthPipeline,
    StableDiffusionPipeline,
    UNet2DConditionModel,
)
from diffusers.models.attention_processor import Attention
from tqdm import tqdm
from transformers import CLIPTextModel, CLIPTokenizer

from paca.attention.representation import TAU_REGION
from paca.attention.tokens import map_words_to_tokens
from paca.models.presets import sd_scheduler, text_config
from paca.models.tokenizer import build_tokenizer
from paca.train.data import ToyData, build_data, caption, relative_depth

log = logging.getLogger(__name__)

# Trained at both cross-attention resolutions (16x16 and 8x8), read at 16x16 only: an 8x8 cell is as wide as
# an apple, and adding those maps loosened the regions (mean IoU 0.43 against 0.48 with 16x16 alone).
LAYER_FACTORS = (1,)
ATTENTION_WEIGHT = 1.0
ATTENTION_MAX_T = 800
# PACA reads a region as M(w, T/2) >= tau1 = 0.3. Trained to the plain share of a cell an object covers, a map
# crosses 0.3 where a cell is a third covered, so regions came out about a pixel wider than the object all
# round (cutlery and pens, one or two pixels wide, scored IoU 0.2-0.3). Raised to this power, the share is
# 0.3 where a cell is half covered: tau1 then falls on the object's edge.
ATTENTION_TARGET_POWER = math.log(TAU_REGION) / math.log(0.5)
OBJECT_WEIGHT = 4.0  # objects cover about a tenth of a toy image; weighted so, they carry a third of the VAE loss


@dataclass(frozen=True)
class Schedule:
    pairs: int = 2700  # a quarter from each of TRAINING_SETS' four
    vae_steps: int = 1500
    vae_batch: int = 16
    unet_steps: int = 5200  # the toy world's three sets a fifth more often than when they were all
    unet_batch: int = 32
    control_steps: int = 1000
    control_batch: int = 16
    depth_steps: int = 500
    depth_batch: int = 16
    lr: float = 1e-3


SCHEDULES = {
    "full": Schedule(),
    # Minutes, not an hour: checks that training runs end to end and saves loadable weights.
    "short": Schedule(pairs=24, vae_steps=3, vae_batch=4, unet_steps=3, unet_batch=4, control_steps=2,
                      control_batch=4, depth_steps=2, depth_batch=4),
}


# -- architectures -------------------------------------------------------------------------------
def toy_vae() -> AutoencoderKL:
    return AutoencoderKL(in_channels=3, out_channels=3, down_block_types=("DownEncoderBlock2D",) * 3,
                         up_block_types=("UpDecoderBlock2D",) * 3, block_out_channels=(16, 32, 64),
                         layers_per_block=1, latent_channels=4, norm_num_groups=8, sample_size=64)


def toy_unet(in_channels: int = 4) -> UNet2DConditionModel:
    """No cross-attention at 4x4 (the mid block): one cell there spans a whole plate."""
    return UNet2DConditionModel(
        sample_size=16, in_channels=in_channels, out_channels=4,
        down_block_types=("CrossAttnDownBlock2D", "CrossAttnDownBlock2D", "DownBlock2D"),
        up_block_types=("UpBlock2D", "CrossAttnUpBlock2D", "CrossAttnUpBlock2D"),
        mid_block_type="UNetMidBlock2D", block_out_channels=(32, 64, 64), layers_per_block=1,
        norm_num_groups=8, cross_attention_dim=64, attention_head_dim=4)


def toy_text_encoder(tokenizer: CLIPTokenizer) -> CLIPTextModel:
    return CLIPTextModel(text_config("tiny", tokenizer))


# -- the attention term -----------------------------------------------------------------------------
class RecordingAttention:
    """Plain attention that keeps each call's head-averaged probabilities, with their gradients.

    Installed on `attn2` only while training; the saved model has no trace of it and inference
    uses diffusers' SDPA processor, which computes the same function.
    """

    def __init__(self) -> None:
        self.probs: list[torch.Tensor] = []

    def __call__(self, attn: Attention, hidden_states: torch.Tensor, encoder_hidden_states: torch.Tensor | None = None,
                 attention_mask: torch.Tensor | None = None, temb: torch.Tensor | None = None, *args, **kwargs):
        batch = hidden_states.shape[0]
        context = hidden_states if encoder_hidden_states is None else encoder_hidden_states
        query = attn.head_to_batch_dim(attn.to_q(hidden_states))
        key = attn.head_to_batch_dim(attn.to_k(context))
        value = attn.head_to_batch_dim(attn.to_v(context))
        probs = attn.get_attention_scores(query, key, None)
        out = attn.batch_to_head_dim(torch.bmm(probs, value))
        self.probs.append(probs.view(batch, attn.heads, *probs.shape[1:]).mean(dim=1))
        return attn.to_out[1](attn.to_out[0](out))


def attention_target(masks: torch.Tensor, side: int, power: float = ATTENTION_TARGET_POWER) -> torch.Tensor:
    """(B, K, side, side): the share of each attention cell an object covers, raised to `power`."""
    return F.adaptive_avg_pool2d(masks, side).pow(power)


class AttentionTerm:
    """BCE between each object token's cross-attention probabilities and its mask.

    Why this term: trained on the denoising loss alone, the toy model learns to draw the objects but
    its attention barely localizes them (IoU ~0.2), since nothing asks the text to act where the
    object is. Asking the probability of "apple" to be 1 on apple pixels and 0 elsewhere is the
    behaviour PACA reads from SD's attention. Only for t < 800: above it the noisy latent holds
    almost no layout, so the map could only be guessed. Weight 1: once the maps have formed the term
    stays at about the denoising loss (a few hundredths each), so it shapes the maps without starving
    the denoiser (a generated goal must still look like a table); at 0.5 the regions of apples and
    plates were visibly looser (IoU 0.62 against the true masks).
    """

    def __init__(self, unet: UNet2DConditionModel, tokenizer: CLIPTokenizer, weight: float = ATTENTION_WEIGHT,
                 max_t: int = ATTENTION_MAX_T) -> None:
        self.recorder = RecordingAttention()
        self.unet, self.original = unet, unet.attn_processors
        unet.set_attn_processor({n: (self.recorder if n.endswith("attn2.processor") else p)
                                 for n, p in self.original.items()})
        self.tokenizer = tokenizer
        self.weight = weight
        self.max_t = max_t

    def remove(self) -> None:
        self.unet.set_attn_processor(dict(self.original))  # a copy: diffusers empties the dict it is given

    def token_weights(self, captions: list[str], words: list[list[str]], k: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, K, 77) averaging weights over each word's tokens, and (B, K) which words are present."""
        weights = torch.zeros(len(captions), k, self.tokenizer.model_max_length)
        present = torch.zeros(len(captions), k, dtype=torch.bool)
        for b, (text, ws) in enumerate(zip(captions, words, strict=True)):
            if not text:
                continue
            for j, wt in enumerate(map_words_to_tokens(self.tokenizer, text, ws)):
                weights[b, j, list(wt.positions)] = 1.0 / len(wt.positions)
                present[b, j] = True
        return weights, present

    def loss(self, masks: torch.Tensor, weights: torch.Tensor, present: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """masks (B, K, H, W) float; the probabilities recorded by the last UNet call."""
        use = present & (t < self.max_t)[:, None]
        total, layers = masks.new_zeros(()), 0
        for probs in self.recorder.probs:
            side = math.isqrt(probs.shape[1])
            target = attention_target(masks, side).flatten(2)  # (B, K, Q)
            word = torch.einsum("bqs,bks->bkq", probs, weights).clamp(1e-6, 1 - 1e-6)
            bce = F.binary_cross_entropy(word, target, reduction="none").mean(dim=-1)
            total = total + (bce * use).sum() / use.sum().clamp_min(1)
            layers += 1
        self.recorder.probs.clear()
        return self.weight * total / max(layers, 1)


# -- training --------------------------------------------------------------------------------------
def _to_unit(images: np.ndarray) -> torch.Tensor:
    """uint8 (..., H, W, 3) -> float (..., 3, H, W) in [-1, 1]."""
    x = torch.from_numpy(images).float() / 127.5 - 1.0
    return x.movedim(-1, -3)


def _optimise(params, lr: float, steps: int) -> tuple[torch.optim.Optimizer, torch.optim.lr_scheduler.LambdaLR]:
    opt = torch.optim.AdamW(params, lr=lr, weight_decay=1e-4)
    warm = max(1, steps // 20)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min(1.0, (s + 1) / warm) * 0.5 * (1 + math.cos(math.pi * min(s, steps) / max(steps, 1))) + 0.02)
    return opt, sched


class LossLog:
    """One JSON line per logged step, and the tqdm bar's postfix."""

    def __init__(self, path: Path | None, every: int = 25) -> None:
        self.path, self.every = path, every
        self.file = path.open("a") if path else None

    def steps(self, stage: str, n: int, progress: bool) -> Iterator[tuple[int, Callable[..., None]]]:
        bar = tqdm(range(n), desc=stage, disable=not progress)
        for step in bar:
            def record(step=step, **losses: float) -> None:
                if step % self.every == 0 or step == n - 1:
                    bar.set_postfix({k: f"{v:.4f}" for k, v in losses.items()})
                    if self.file:
                        self.file.write(json.dumps({"stage": stage, "step": step, **losses}) + "\n")
                        self.file.flush()
            yield step, record

    def write(self, stage: str, **values: float) -> None:
        log.info("%s: %s", stage, ", ".join(f"{k} {v:.3f}" for k, v in values.items()))
        if self.file:
            self.file.write(json.dumps({"stage": stage, **values}) + "\n")
            self.file.flush()

    def close(self) -> None:
        if self.file:
            self.file.close()


def train_vae(data: ToyData, s: Schedule, rng: np.random.Generator, logs: LossLog, progress: bool) -> AutoencoderKL:
    """L1 with object pixels weighted 1 + OBJECT_WEIGHT, so the table's grain does not win the capacity.

    Every later stage sees the world through this VAE: the UNet draws only what it decodes and
    inversion attends only to what it encodes. With plain MSE over 500 steps the wood grain (most of
    each image) was kept and a fork decoded as a faint smear, so goals came out washed and thin
    objects had no latent to attend to. L1 keeps edges sharper than MSE at the same step count.
    """
    vae = toy_vae().train()
    held = max(1, min(64, len(data) // 10))  # the last pairs: a check on layouts the VAE never saw
    images = _to_unit(data.images.reshape(-1, *data.images.shape[2:]))
    depths = data.depth.reshape(-1, *data.depth.shape[2:])
    objects = torch.from_numpy(data.masks.any(axis=2).reshape(-1, 1, *data.masks.shape[-2:])).float()
    train_n = len(images) - 2 * held
    opt, sched = _optimise(vae.parameters(), s.lr, s.vae_steps)
    for _, record in logs.steps("vae", s.vae_steps, progress):
        idx = rng.integers(train_n, size=s.vae_batch)
        x = images[idx].clone()
        # A quarter of each batch is a depth map drawn as grey: the depth model decodes through this VAE.
        for j in range(s.vae_batch // 4):
            x[j] = torch.from_numpy(relative_depth(depths[idx[j]]))[None].expand(3, -1, -1)
        post = vae.encode(x).latent_dist
        rec = vae.decode(post.sample()).sample
        weight = 1.0 + OBJECT_WEIGHT * objects[idx]
        l1 = ((rec - x).abs() * weight).sum() / (weight.sum() * 3)
        loss = l1 + 1e-6 * post.kl().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(vae.parameters(), 1.0)
        opt.step()
        sched.step()
        record(l1=l1.item())
    vae.eval()
    with torch.no_grad():
        sample = torch.cat([vae.encode(images[i:i + 64]).latent_dist.mean for i in range(0, min(train_n, 512), 64)])
        check = images[train_n:]
        rec = vae.decode(vae.encode(check).latent_dist.mean).sample.clamp(-1, 1)
        logs.write("vae_check", psnr=_psnr(rec, check), object_psnr=_psnr(rec, check, objects[train_n:]))
    # As SD does: scale latents to unit variance, so the noise schedule means the same here.
    vae.register_to_config(scaling_factor=float(1.0 / sample.std()))
    return vae


def _psnr(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None) -> float:
    """PSNR in dB of images in [-1, 1], over the pixels of `mask` when given."""
    err = (a - b).pow(2).mean(dim=1, keepdim=True) / 4.0
    mse = float(err.mean() if mask is None else (err * mask).sum() / mask.sum().clamp_min(1))
    return 10.0 * math.log10(1.0 / max(mse, 1e-12))


@torch.no_grad()
def encode_all(vae: AutoencoderKL, images: torch.Tensor) -> torch.Tensor:
    """Latent means times the scaling factor, as inversion encodes a real image."""
    sf = vae.config.scaling_factor
    return torch.cat([vae.encode(images[i:i + 128]).latent_dist.mean * sf for i in range(0, len(images), 128)])


def _captions(data: ToyData, idx: np.ndarray, rng: np.random.Generator, dropout: bool = True) -> list[str]:
    return [caption(data.words[i], bool(data.oblique[i]), rng, dropout) for i in idx]


def _embed(tokenizer: CLIPTokenizer, text_encoder: CLIPTextModel, captions: list[str]) -> torch.Tensor:
    ids = tokenizer(captions, padding="max_length", max_length=tokenizer.model_max_length, truncation=True,
                    return_tensors="pt").input_ids
    return text_encoder(ids)[0]


def train_unet(data: ToyData, latents: torch.Tensor, tokenizer: CLIPTokenizer, s: Schedule,
               rng: np.random.Generator, logs: LossLog, progress: bool) -> tuple[UNet2DConditionModel, CLIPTextModel]:
    unet, text_encoder = toy_unet().train(), toy_text_encoder(tokenizer).train()
    term = AttentionTerm(unet, tokenizer)
    noise_sched = sd_scheduler()
    k = data.masks.shape[2]
    opt, sched = _optimise([*unet.parameters(), *text_encoder.parameters()], s.lr * 0.5, s.unet_steps)
    for _, record in logs.steps("unet+text", s.unet_steps, progress):
        idx = rng.integers(len(data), size=s.unet_batch)
        side = rng.integers(2, size=s.unet_batch)
        z0 = latents[idx, side]
        captions = _captions(data, idx, rng)
        weights, present = term.token_weights(captions, [data.words[i] for i in idx], k)
        masks = torch.from_numpy(data.masks[idx, side]).float()
        t = torch.randint(0, noise_sched.config.num_train_timesteps, (len(idx),))
        noise = torch.randn_like(z0)
        pred = unet(noise_sched.add_noise(z0, noise, t), t, _embed(tokenizer, text_encoder, captions)).sample
        mse = F.mse_loss(pred, noise)
        bce = term.loss(masks, weights, present, t)
        opt.zero_grad(set_to_none=True)
        (mse + bce).backward()
        torch.nn.utils.clip_grad_norm_([*unet.parameters(), *text_encoder.parameters()], 1.0)
        opt.step()
        sched.step()
        record(mse=mse.item(), attention=bce.item())
    term.remove()
    return unet.eval(), text_encoder.eval()


def train_controlnet(data: ToyData, latents: torch.Tensor, unet: UNet2DConditionModel, tokenizer: CLIPTokenizer,
                     text_encoder: CLIPTextModel, s: Schedule, rng: np.random.Generator, logs: LossLog,
                     progress: bool) -> ControlNetModel:
    controlnet = ControlNetModel.from_unet(unet, conditioning_embedding_out_channels=(16, 32, 64)).train()
    unet.requires_grad_(False)
    text_encoder.requires_grad_(False)
    lines = torch.from_numpy(data.lines).float().movedim(-1, 1) / 255.0  # the pipeline's control image range
    noise_sched = sd_scheduler()
    # Only 6-DoF goals are drawn under lines; top-down outlines would teach it to ignore them.
    oblique = np.flatnonzero(data.oblique) if data.oblique.any() else np.arange(len(data))
    opt, sched = _optimise(controlnet.parameters(), s.lr * 0.5, s.control_steps)
    for _, record in logs.steps("controlnet", s.control_steps, progress):
        idx = rng.choice(oblique, size=s.control_batch)
        z0 = latents[idx, 1]  # the goal layout, under the real layout's lines
        with torch.no_grad():
            emb = _embed(tokenizer, text_encoder, _captions(data, idx, rng))
        t = torch.randint(0, noise_sched.config.num_train_timesteps, (len(idx),))
        noise = torch.randn_like(z0)
        zt = noise_sched.add_noise(z0, noise, t)
        down, mid = controlnet(zt, t, encoder_hidden_states=emb, controlnet_cond=lines[idx], return_dict=False)
        pred = unet(zt, t, emb, down_block_additional_residuals=down, mid_block_additional_residual=mid).sample
        loss = F.mse_loss(pred, noise)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(controlnet.parameters(), 1.0)
        opt.step()
        sched.step()
        record(mse=loss.item())
    return controlnet.eval()


def depth_scheduler() -> DDIMScheduler:
    """One trailing step from t = 999 with v-prediction, as Marigold's fine-tuned checkpoints run."""
    return DDIMScheduler.from_config(sd_scheduler().config, prediction_type="v_prediction",
                                     timestep_spacing="trailing", set_alpha_to_one=True)


def train_depth(data: ToyData, latents: torch.Tensor, vae: AutoencoderKL, tokenizer: CLIPTokenizer,
                text_encoder: CLIPTextModel, s: Schedule, rng: np.random.Generator, logs: LossLog,
                progress: bool) -> UNet2DConditionModel:
    """Trained end to end through the one step the pipeline takes: noise and image latent in, depth latent out."""
    unet = toy_unet(in_channels=8).train()
    flat = data.depth.reshape(-1, *data.depth.shape[2:])
    targets = torch.from_numpy(np.stack([relative_depth(d) for d in flat]))[:, None].expand(-1, 3, -1, -1)
    depth_latents = encode_all(vae, targets.contiguous())
    image_latents = latents.reshape(-1, *latents.shape[2:])
    with torch.no_grad():
        ids = tokenizer("", padding="do_not_pad", truncation=True, return_tensors="pt").input_ids
        empty = text_encoder(ids)[0]
    alpha = depth_scheduler().alphas_cumprod[999]
    t = torch.full((s.depth_batch,), 999)
    opt, sched = _optimise(unet.parameters(), s.lr * 0.5, s.depth_steps)
    for _, record in logs.steps("depth", s.depth_steps, progress):
        idx = rng.integers(len(image_latents), size=s.depth_batch)
        noise = torch.randn_like(image_latents[idx])
        v = unet(torch.cat([image_latents[idx], noise], dim=1), t, empty.expand(len(idx), -1, -1)).sample
        x0 = alpha.sqrt() * noise - (1 - alpha).sqrt() * v
        loss = F.mse_loss(x0, depth_latents[idx])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(unet.parameters(), 1.0)
        opt.step()
        sched.step()
        record(mse=loss.item())
    return unet.eval()


def save_toy(out: Path, vae: AutoencoderKL, text_encoder: CLIPTextModel, tokenizer: CLIPTokenizer,
             unet: UNet2DConditionModel, controlnet: ControlNetModel, depth_unet: UNet2DConditionModel,
             meta: dict) -> None:
    """diffusers' folder layout; `controlnet/` and `depth/` beside the pipeline, `paca.json` for PACA."""
    out.mkdir(parents=True, exist_ok=True)
    StableDiffusionPipeline(vae=vae, text_encoder=text_encoder, tokenizer=tokenizer, unet=unet,
                            scheduler=sd_scheduler(), safety_checker=None, feature_extractor=None,
                            requires_safety_checker=False).save_pretrained(out)
    controlnet.save_pretrained(out / "controlnet")
    MarigoldDepthPipeline(unet=depth_unet, vae=vae, scheduler=depth_scheduler(), text_encoder=text_encoder,
                          tokenizer=tokenizer, prediction_type="depth", scale_invariant=True, shift_invariant=True,
                          default_denoising_steps=1, default_processing_resolution=0).save_pretrained(out / "depth")
    (out / "paca.json").write_text(json.dumps(meta, indent=2) + "\n")


def train_toy(out: Path, schedule: str = "full", seed: int = 0, progress: bool = True) -> dict:
    """Train all four stages from scratch and save them under `out`; returns what `paca.json` records."""
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {sorted(SCHEDULES)}, got {schedule!r}")
    s = SCHEDULES[schedule]
    torch.manual_seed(seed)
    rng = np.random.default_rng([seed, 3])
    out.mkdir(parents=True, exist_ok=True)
    (out / "training.jsonl").unlink(missing_ok=True)
    logs = LossLog(out / "training.jsonl")
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    data = build_data(s.pairs, seed, progress=progress)
    times["data"] = time.perf_counter() - t0
    tokenizer = build_tokenizer()

    t0 = time.perf_counter()
    vae = train_vae(data, s, rng, logs, progress)
    latents = encode_all(vae, _to_unit(data.images.reshape(-1, *data.images.shape[2:])))
    latents = latents.view(len(data), 2, *latents.shape[1:])
    times["vae"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    unet, text_encoder = train_unet(data, latents, tokenizer, s, rng, logs, progress)
    times["unet"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    controlnet = train_controlnet(data, latents, unet, tokenizer, text_encoder, s, rng, logs, progress)
    times["controlnet"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    depth_unet = train_depth(data, latents, vae, tokenizer, text_encoder, s, rng, logs, progress)
    times["depth"] = time.perf_counter() - t0
    logs.close()

    meta = {"model": "toy", "size": data.images.shape[2], "layer_factors": list(LAYER_FACTORS),
            "schedule": schedule, "seed": seed, "steps": asdict(s),
            "seconds": {k: round(v, 1) for k, v in times.items()},
            "threads": torch.get_num_threads(),
            "note": "trained by PACA on synthetic toy-world tables with supervised cross-attention"}
    save_toy(out, vae, text_encoder, tokenizer, unet, controlnet, depth_unet, meta)
    return meta
