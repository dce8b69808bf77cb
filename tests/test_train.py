"""`paca train-toy`: training runs end to end and saves folders that load like any checkpoint."""

import json
import math
import subprocess
import sys
from collections import Counter

import numpy as np
import pytest
import torch

import paca.models
from paca.attention.representation import TAU_REGION
from paca.goal import generate_goal
from paca.models import ModelSpec, load_models
from paca.models.tokenizer import build_tokenizer
from paca.real import invert_real
from paca.scenes.objects import SETS
from paca.scenes.world import sample_words, world_scene
from paca.train.data import TRAINING_SETS, build_data
from paca.train.toy import AttentionTerm, RecordingAttention, attention_target, toy_unet


def test_short_training_saves_weights_that_load_through_from_pretrained(tmp_path):
    out = tmp_path / "toy"
    proc = subprocess.run([sys.executable, "-m", "apps.cli", "train-toy", "--schedule", "short", "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    meta = json.loads((out / "paca.json").read_text())
    assert meta["schedule"] == "short" and meta["size"] == 64 and meta["layer_factors"] == [1]
    log = [json.loads(line) for line in (out / "training.jsonl").read_text().splitlines()]
    assert {r["stage"] for r in log} == {"vae", "vae_check", "unet+text", "controlnet", "depth"}
    losses = {"vae": "l1", "unet+text": "mse", "controlnet": "mse", "depth": "mse"}
    assert all(math.isfinite(r[losses[r["stage"]]]) for r in log if r["stage"] in losses)
    assert all("attention" in r for r in log if r["stage"] == "unet+text")
    (check,) = [r for r in log if r["stage"] == "vae_check"]  # PSNR of held-out images, whole and on objects
    assert 0.0 < check["object_psnr"] < 100.0 and 0.0 < check["psnr"] < 100.0

    models = load_models(ModelSpec(model=str(out), device="cpu"))
    assert models.info["controlnet"] == str(out / "controlnet") and models.info["depth"] == str(out / "depth")
    assert (models.vae_scale_factor, models.native_size, models.layer_factors) == (4, 64, (1,))
    scene = world_scene(["apple", "plate"], "6dof", seed=0)
    goal = generate_goal(models, "apple, plate", ["apple", "plate"], mode="6dof", image=scene.rgb, steps=3,
                         height=64, width=64, depth=True)
    assert goal.image.shape == (64, 64, 3) and goal.depth.shape == (64, 64)
    assert np.isfinite(goal.depth).all() and 0.0 <= goal.depth.min() <= goal.depth.max() <= 1.0
    real = invert_real(models, scene.rgb, "apple, plate", ["apple", "plate"], steps=3)
    assert set(real.objects) == {"apple", "plate"} and real.objects["plate"].region.shape == (64, 64)


def test_toy_without_its_folder_says_how_to_make_it(tmp_path, monkeypatch):
    monkeypatch.setitem(paca.models.NAMED, "toy", tmp_path / "missing")
    with pytest.raises(FileNotFoundError, match="make train-toy"):
        load_models(ModelSpec(model="toy", device="cpu"))


def test_a_folder_without_its_own_parts_falls_back_to_the_public_checkpoints(tmp_path):
    spec = ModelSpec(model=str(tmp_path))
    assert spec.controlnet_source() == paca.models.DEFAULT_CONTROLNET
    assert spec.depth_source() == paca.models.DEFAULT_DEPTH
    assert ModelSpec(model="toy").depth_source() == str(paca.models.TOY / "depth")


def test_the_attention_target_puts_the_region_threshold_on_an_objects_edge():
    """A cell half covered is trained to read tau1, a full one 1, an empty one 0 (cells of 4 px here)."""
    masks = torch.zeros(1, 2, 64, 64)
    masks[0, 0, :2, :] = 1.0  # the top half of every cell in the first row
    masks[0, 1, 8:16, 8:16] = 1.0  # two cells by two, whole
    target = attention_target(masks, 16)
    assert target[0, 0, 0].tolist() == pytest.approx([TAU_REGION] * 16, abs=1e-6)
    assert target[0, 0, 1:].abs().max().item() == 0.0
    assert target[0, 1, 2:4, 2:4].flatten().tolist() == pytest.approx([1.0] * 4)
    assert target[0, 1].sum().item() == pytest.approx(4.0)


def test_the_attention_term_can_be_put_on_and_taken_off_again():
    """Training records only the cross-attention; taken off, the UNet's own processors are back, every time."""
    unet = toy_unet()
    own = unet.attn_processors
    for _ in range(2):
        term = AttentionTerm(unet, build_tokenizer())
        recording = [n for n, p in unet.attn_processors.items() if isinstance(p, RecordingAttention)]
        assert recording and all(n.endswith("attn2.processor") for n in recording)
        term.remove()
        assert unet.attn_processors == own
        term.remove()  # twice: still the UNet's own
        assert unet.attn_processors == own


def test_training_pairs_draw_the_paper_office_scene_and_keep_the_toy_world_tables():
    """Keyboard and mouse come from the paper's office scene in training; the toy world's own random
    tables (the benchmarks' seeds) still draw from its three sets alone."""
    data = build_data(60, seed=5, progress=False)
    seen = Counter(w for words in data.words for w in words)
    assert seen["keyboard"] > 0 and seen["mouse"] > 0
    for words in data.words:  # every pair is one set's objects
        assert any(set(words) <= set(members) for members in TRAINING_SETS.values()), words
    k = data.words.index(next(w for w in data.words if "keyboard" in w))
    assert data.masks[k, 0, data.words[k].index("keyboard")].sum() > 100  # 37 x 14 px top-down, fewer oblique
    world = [sample_words(np.random.default_rng([s, 9])) for s in range(200)]
    assert not any({"keyboard", "mouse"} & set(w) for w in world)
    assert world == [sample_words(np.random.default_rng([s, 9]), sets=SETS) for s in range(200)]
