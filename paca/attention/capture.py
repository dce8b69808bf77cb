"""Cross-attention capture by swapping the UNet's `attn2` processors (diffusers' own mechanism).

Only cross-attention layers get the capturing processor; self-attention keeps scaled-dot-product
attention. The capturing processor always computes its output with SDPA as well: the probabilities
are computed beside it (one extra query/key projection and softmax(QK^T) per recorded layer), and
only at the steps being recorded, so capture never changes the image and costs little.

Layers: SD 1.x has cross-attention at latent/1, /2, /4 (64, 32, 16 for a 512 image) and /8 (mid,
8x8). By default the /2 and /4 layers are aggregated. The 16x16 layers carry the most object-level
semantics (prompt-to-prompt and DAAM both find word maps clearest there) and 32x32 adds the boundary
detail the matcher needs; the 64x64 layers are dominated by local texture and hold 4096 queries per
head, the most memory and time, and the 8x8 mid block is too coarse to separate neighbouring objects.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from contextlib import contextmanager

import torch
import torch.nn.functional as F
from diffusers.models.attention_processor import Attention, AttnProcessor2_0

from paca import deadline
from paca.attention.tokens import WordTokens

DEFAULT_LAYER_FACTORS = (2, 4)


def level_size(latent: tuple[int, int], factor: int) -> tuple[int, int]:
    """The UNet's feature size `factor` times below the latent: each stride-2 conv rounds up (65 -> 33)."""
    h, w = latent
    while factor > 1:
        h, w, factor = (h + 1) // 2, (w + 1) // 2, factor // 2
    return h, w


def default_record_steps(steps: int) -> tuple[int, int]:
    """Loop indices of t = T/2 and t = 1 (the last step) in a T-step denoising loop."""
    return (steps // 2, steps - 1)


class AttentionStore:
    """Per-word maps at the recorded steps, held as running sums: O(objects x H x W) memory."""

    def __init__(
        self,
        words: list[WordTokens],
        record_steps: Iterable[int],
        latent_size: tuple[int, int],
        image_size: tuple[int, int],
        cfg: bool,
        layer_factors: Iterable[int] = DEFAULT_LAYER_FACTORS,
    ) -> None:
        self.words = words
        self.record_steps = frozenset(record_steps)
        self.latent_size = latent_size
        self.image_size = image_size
        self.cfg = cfg
        self.layer_factors = frozenset(layer_factors)
        if not self.layer_factors:
            raise ValueError("layer_factors must name at least one resolution")
        self.sizes = {f: level_size(latent_size, f) for f in self.layer_factors}
        self.acc_size = self.sizes[min(self.layer_factors)]
        self.step = 0
        self.active = False
        self.maps: dict[int, torch.Tensor] = {}
        self.layers_seen: dict[int, int] = {}
        self._acc: torch.Tensor | None = None
        self._count = 0
        self.peak_bytes = 0

    # -- driven by the denoising loop ---------------------------------------------------------
    def start(self) -> None:
        self.step, self.active, self.maps, self._acc, self._count = 0, True, {}, None, 0

    def stop(self) -> None:
        self.active = False
        self._acc = None

    def end_step(self, step: int) -> None:
        if step in self.record_steps and self._acc is not None:
            mean = self._acc / max(self._count, 1)
            self.maps[step] = F.interpolate(mean, size=self.image_size, mode="bilinear", align_corners=False)
            self.layers_seen[step] = self._count
        self._acc, self._count = None, 0
        self.step = step + 1
        self._track()

    def on_step_end(self, pipe, step: int, timestep, callback_kwargs: dict) -> dict:
        """`callback_on_step_end` for diffusers pipelines; also where a request past its deadline stops."""
        self.end_step(step)
        deadline.check()
        return callback_kwargs

    # -- called by the processors ------------------------------------------------------------
    def wants(self, queries: int) -> int | None:
        """The layer's downsampling factor if this layer is recorded now, else None."""
        if not self.active or self.step not in self.record_steps:
            return None
        for f, (h, w) in self.sizes.items():
            if h * w == queries:
                return f
        return None

    def add(self, probs: torch.Tensor, batch: int, heads: int, factor: int) -> None:
        """probs: (batch*heads, queries, text_len) attention probabilities of one layer."""
        rows = probs.shape[0] // heads
        if rows != batch:
            raise RuntimeError(f"attention batch {rows} does not match hidden states batch {batch}")
        if self.cfg:
            if batch % 2:
                raise RuntimeError(f"classifier-free guidance expects an even batch, got {batch}")
            cond = slice(batch // 2, batch)  # diffusers orders the batch as [uncond, cond]
        else:
            cond = slice(0, batch)  # guidance off: the batch is the conditional branch alone
        p = probs.view(batch, heads, *probs.shape[1:])[cond].float().mean(dim=1)  # (B, Q, S)
        per_word = torch.stack([p[..., list(w.positions)].mean(dim=-1) for w in self.words], dim=1)
        h, w = self.sizes[factor]
        per_word = per_word.view(per_word.shape[0], len(self.words), h, w)
        if (h, w) != self.acc_size:
            per_word = F.interpolate(per_word, size=self.acc_size, mode="bilinear", align_corners=False)
        self._acc = per_word if self._acc is None else self._acc + per_word
        self._count += 1
        self._track()

    def _track(self) -> None:
        self.peak_bytes = max(self.peak_bytes, self.nbytes())

    def nbytes(self) -> int:
        held = sum(t.numel() * t.element_size() for t in self.maps.values())
        return held + (0 if self._acc is None else self._acc.numel() * self._acc.element_size())

    # -- results -------------------------------------------------------------------------------
    def normalized(self, step: int) -> torch.Tensor:
        """(B, words, H, W) map of a recorded step, each word min-max normalised to [0, 1]."""
        if step not in self.maps:
            raise KeyError(f"step {step} was not recorded; recorded: {sorted(self.maps)}")
        m = self.maps[step]
        lo = m.amin(dim=(-2, -1), keepdim=True)
        hi = m.amax(dim=(-2, -1), keepdim=True)
        return (m - lo) / (hi - lo).clamp_min(1e-12)


Recorder = tuple[AttentionStore, slice]  # a store and the rows of the batch that are its job's


class CrossAttentionCapture(AttnProcessor2_0):
    """SDPA for the output; the probabilities beside it for each store that asks for this layer now.

    A batch may hold the rows of several jobs (the step scheduler's); each recorder names its rows,
    and only those rows' probabilities are computed, with that job's own words and steps.
    """

    def __init__(self, recorders: AttentionStore | list[Recorder]) -> None:
        super().__init__()
        self.recorders = [(recorders, slice(None))] if isinstance(recorders, AttentionStore) else list(recorders)

    def __call__(
        self,
        attn: Attention,
        hidden_states: torch.Tensor,
        encoder_hidden_states: torch.Tensor | None = None,
        attention_mask: torch.Tensor | None = None,
        temb: torch.Tensor | None = None,
        *args,
        **kwargs,
    ) -> torch.Tensor:
        if encoder_hidden_states is not None and hidden_states.ndim == 3:
            for store, rows in self.recorders:
                factor = store.wants(hidden_states.shape[1])
                if factor is not None:
                    mask = None if attention_mask is None else attention_mask[rows]
                    self._record(store, attn, hidden_states[rows], encoder_hidden_states[rows], mask, factor)
        return super().__call__(attn, hidden_states, encoder_hidden_states, attention_mask, temb, *args, **kwargs)

    @staticmethod
    @torch.no_grad()
    def _record(store: AttentionStore, attn: Attention, hidden_states: torch.Tensor, context: torch.Tensor,
                attention_mask: torch.Tensor | None, factor: int) -> None:
        batch = hidden_states.shape[0]
        if attn.group_norm is not None:
            hidden_states = attn.group_norm(hidden_states.transpose(1, 2)).transpose(1, 2)
        if attn.norm_cross:
            context = attn.norm_encoder_hidden_states(context)
        if attention_mask is not None:
            attention_mask = attn.prepare_attention_mask(attention_mask, context.shape[1], batch)
        query = attn.head_to_batch_dim(attn.to_q(hidden_states))
        key = attn.head_to_batch_dim(attn.to_k(context))
        probs = attn.get_attention_scores(query, key, attention_mask)
        store.add(probs, batch=batch, heads=attn.heads, factor=factor)


def is_cross_attention(name: str) -> bool:
    return name.endswith("attn2.processor")


@contextmanager
def capture_cross_attention(unet, recorders: AttentionStore | list[Recorder]) -> Iterator[None]:
    """Swap every `attn2` processor for a capturing one; restore the originals afterwards.

    One store: a whole diffusers pipeline call runs inside, the store started and stopped with it.
    (store, rows) pairs: one step of the step scheduler's batch; the stores live across many swaps,
    one per recorded step, and their jobs start and stop them.
    """
    original = unet.attn_processors
    capture = CrossAttentionCapture(recorders)
    whole = isinstance(recorders, AttentionStore)
    unet.set_attn_processor({n: (capture if is_cross_attention(n) else p) for n, p in original.items()})
    if whole:
        recorders.start()
    try:
        yield
    finally:
        if whole:
            recorders.stop()
        unet.set_attn_processor(original)
