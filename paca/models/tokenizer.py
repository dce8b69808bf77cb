"""An in-memory CLIP BPE tokenizer for the offline presets.

The vocabulary is learned with plain BPE on a list of tabletop words, so those words come out as
single tokens while any other word is split into several pieces, as in real CLIP. That keeps the
multi-token code paths of word-to-token mapping honest without a download.
"""

from __future__ import annotations

from collections import Counter
from functools import lru_cache
from itertools import pairwise

from transformers import CLIPTokenizer

# Whole-word tokens: the paper's dining, fruit and office sets and common tabletop words.
TABLETOP_WORDS: tuple[str, ...] = (
    "apple", "orange", "banana", "lemon", "pear", "peach", "plum", "grape", "kiwi", "mango",
    "plate", "bowl", "cup", "mug", "glass", "fork", "knife", "spoon", "napkin", "bottle",
    "pen", "pencil", "book", "notebook", "eraser", "stapler", "scissors", "ruler", "keyboard",
    "mouse", "phone", "laptop", "box", "can", "jar", "tray", "lid", "toy", "block", "ball",
    "table", "top", "down", "view", "photo", "of", "a", "an", "the", "and", "on", "with",
    "tidy", "neat", "messy", "wooden", "white", "red", "green", "blue", "yellow", "black",
    "dining", "fruit", "office", "set", "scene", "image", "left", "right", "near", "in",
)
SPECIAL_BOS = "<|startoftext|>"
SPECIAL_EOS = "<|endoftext|>"


def _bytes_to_unicode() -> dict[int, str]:
    """CLIP's reversible byte-to-printable-character table (the same as GPT-2's)."""
    bs = list(range(ord("!"), ord("~") + 1)) + list(range(ord("¡"), ord("¬") + 1))
    bs += list(range(ord("®"), ord("ÿ") + 1))
    cs = bs[:]
    n = 0
    for b in range(256):
        if b not in bs:
            bs.append(b)
            cs.append(256 + n)
            n += 1
    return dict(zip(bs, [chr(c) for c in cs], strict=True))


def _learn_merges(words: tuple[str, ...]) -> list[tuple[str, str]]:
    """Greedy BPE training until every word is one symbol; ties broken by the pair itself."""
    corpus = {w: (*w[:-1], w[-1] + "</w>") for w in dict.fromkeys(words)}
    merges: list[tuple[str, str]] = []
    while True:
        counts: Counter[tuple[str, str]] = Counter()
        for symbols in corpus.values():
            for pair in pairwise(symbols):
                counts[pair] += 1
        if not counts:
            return merges
        best = min(counts, key=lambda p: (-counts[p], p))
        merges.append(best)
        for word, symbols in corpus.items():
            out: list[str] = []
            i = 0
            while i < len(symbols):
                if i + 1 < len(symbols) and (symbols[i], symbols[i + 1]) == best:
                    out.append(symbols[i] + symbols[i + 1])
                    i += 2
                else:
                    out.append(symbols[i])
                    i += 1
            corpus[word] = tuple(out)


@lru_cache(maxsize=1)
def vocab_and_merges() -> tuple[dict[str, int], list[tuple[str, str]]]:
    base = list(_bytes_to_unicode().values())
    tokens = base + [c + "</w>" for c in base]
    merges = _learn_merges(TABLETOP_WORDS)
    tokens += ["".join(m) for m in merges]
    tokens += [SPECIAL_BOS, SPECIAL_EOS]
    vocab = {tok: i for i, tok in enumerate(dict.fromkeys(tokens))}
    return vocab, merges


def build_tokenizer(model_max_length: int = 77) -> CLIPTokenizer:
    vocab, merges = vocab_and_merges()
    return CLIPTokenizer(
        vocab=vocab,
        merges=merges,
        bos_token=SPECIAL_BOS,
        eos_token=SPECIAL_EOS,
        pad_token=SPECIAL_EOS,
        unk_token=SPECIAL_EOS,
        model_max_length=model_max_length,
    )
