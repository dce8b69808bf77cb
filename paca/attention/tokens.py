"""Which of the 77 text positions belong to each object word.

Words are matched on the tokenizer's own offsets, so case, punctuation and words that BPE splits
into several pieces are handled the way the text encoder saw them.
"""

from __future__ import annotations

import re
import threading
import weakref
from dataclasses import dataclass

from transformers import PreTrainedTokenizerBase

from paca.errors import InputError

_WORD = re.compile(r"[^\W_]+(?:'[^\W_]+)?", re.UNICODE)


@dataclass(frozen=True)
class WordTokens:
    word: str
    positions: tuple[int, ...]  # token indices in the padded sequence (BOS is 0)
    occurrences: int


_LOCKS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_LOCKS_GUARD = threading.Lock()


def tokenizer_lock(tokenizer: PreTrainedTokenizerBase) -> threading.Lock:
    """The one lock of this tokenizer, held by every caller.

    A fast tokenizer keeps its truncation and padding settings in its Rust object and resets them on each
    call: a service checking a prompt on its event loop while its inference thread encodes another would
    get the other's padding (or "Already borrowed"). One call is about a millisecond.
    """
    with _LOCKS_GUARD:
        lock = _LOCKS.get(tokenizer)
        if lock is None:
            lock = _LOCKS[tokenizer] = threading.Lock()
        return lock


def map_words_to_tokens(tokenizer: PreTrainedTokenizerBase, prompt: str, objects: list[str]) -> list[WordTokens]:
    """Token positions per object word; a word that appears twice contributes both occurrences."""
    if not prompt or not prompt.strip():
        raise InputError("prompt", "must not be empty")
    if not objects:
        raise InputError("objects", "must name at least one object word of the prompt")
    limit = tokenizer.model_max_length
    with tokenizer_lock(tokenizer):
        enc = tokenizer(prompt, add_special_tokens=True, truncation=False, return_offsets_mapping=True)
    if len(enc.input_ids) > limit:
        raise InputError("prompt", f"is {len(enc.input_ids)} tokens long, the text encoder takes {limit} "
                                   "(including start and end tokens)")
    # Words of the prompt as character spans, then the tokens that overlap each span.
    spans = [(m.start(), m.end(), m.group().lower()) for m in _WORD.finditer(prompt)]
    offsets = enc.offset_mapping
    out: list[WordTokens] = []
    seen: set[str] = set()
    for i, obj in enumerate(objects):
        words = [w.lower() for w in _WORD.findall(obj)]
        if not words:
            raise InputError(f"objects[{i}]", f"{obj!r} contains no word")
        key = " ".join(words)
        if key in seen:
            raise InputError(f"objects[{i}]", f"{obj!r} is listed twice")
        seen.add(key)
        positions: list[int] = []
        occurrences = 0
        for s in range(len(spans) - len(words) + 1):
            if [w for _, _, w in spans[s:s + len(words)]] != words:
                continue
            start, end = spans[s][0], spans[s + len(words) - 1][1]
            hit = [t for t, (a, b) in enumerate(offsets) if b > a and a < end and b > start]
            positions += hit
            occurrences += 1
        if not occurrences:
            raise InputError(f"objects[{i}]", f"{obj!r} does not occur in the prompt {prompt!r}")
        out.append(WordTokens(word=obj, positions=tuple(positions), occurrences=occurrences))
    return out
