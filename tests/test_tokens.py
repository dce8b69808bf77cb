import pytest

from paca.attention.tokens import map_words_to_tokens
from paca.errors import InputError
from paca.models.tokenizer import TABLETOP_WORDS, build_tokenizer
from paca.words import split_objects

tok = build_tokenizer()


def pieces(text: str) -> list[str]:
    return tok.convert_ids_to_tokens(tok(text, add_special_tokens=False).input_ids)


def test_tabletop_words_are_whole_tokens_and_others_split():
    for word in TABLETOP_WORDS:
        assert pieces(word) == [word + "</w>"]
    assert len(pieces("pineapple")) > 1
    assert len(pieces("xylophone")) > 3


def test_positions_follow_case_and_punctuation():
    (apple, plate) = map_words_to_tokens(tok, "Apple, orange; PLATE!", ["apple", "Plate"])
    assert apple.positions == (1,)  # BOS is position 0
    assert plate.positions == (5,)
    assert tok.convert_ids_to_tokens(tok("Apple, orange; PLATE!").input_ids)[5] == "plate</w>"


def test_multi_token_word_maps_to_all_its_tokens():
    (w,) = map_words_to_tokens(tok, "a pineapple on a plate", ["pineapple"])
    ids = tok("a pineapple on a plate").input_ids
    assert len(w.positions) == len(pieces("pineapple")) > 1
    assert "".join(tok.convert_ids_to_tokens([ids[p] for p in w.positions])) == "pineapple</w>"


def test_repeated_word_uses_every_occurrence():
    (w,) = map_words_to_tokens(tok, "apple, plate, apple", ["apple"])
    assert w.occurrences == 2 and w.positions == (1, 5)


def test_multi_word_object():
    (w,) = map_words_to_tokens(tok, "a wooden box and a cup", ["wooden box"])
    assert w.positions == (2, 3)


@pytest.mark.parametrize(
    ("prompt", "objects", "field"),
    [
        ("apple, orange", ["banana"], "objects[0]"),
        ("", ["apple"], "prompt"),
        ("   ", ["apple"], "prompt"),
        (", ".join(["apple"] * 40), ["apple"], "prompt"),
        ("apple", [], "objects"),
        ("apple", ["apple", "Apple"], "objects[1]"),
        ("apple", ["!!"], "objects[0]"),
        ("pineapple", ["apple"], "objects[0]"),  # a piece of a word is not the word
    ],
)
def test_bad_words_are_clear_errors(prompt, objects, field):
    with pytest.raises(InputError) as err:
        map_words_to_tokens(tok, prompt, objects)
    assert err.value.field == field


def test_prompt_of_exactly_77_tokens_is_accepted():
    prompt = " ".join(["apple"] * 75)
    assert len(tok(prompt).input_ids) == 77
    assert map_words_to_tokens(tok, prompt, ["apple"])[0].occurrences == 75


def test_default_objects_are_comma_separated_words():
    assert split_objects("apple, orange ,plate,, ") == ["apple", "orange", "plate"]


def test_prompts_checked_while_others_are_encoded_keep_their_own_padding(tiny):
    """A service checks prompts on its event loop while its inference thread encodes others with the same fast
    tokenizer, whose truncation and padding live in one Rust object: every encoding must be the one it gives
    alone (before the shared lock, mixed calls raised or padded to the other call's length)."""
    import threading
    import time

    import torch

    from paca.denoise import text_embeds
    from paca.goal.generate import pipeline_for

    tokenizer = pipeline_for(tiny, "3dof").tokenizer
    prompt = "a red apple and an orange on a plate, top-down"
    alone_words = map_words_to_tokens(tokenizer, prompt, ["apple", "orange", "plate"])
    alone_embeds = text_embeds(tiny, "3dof", prompt, True)
    errors, mismatches, calls = [], [], [0]
    stop = time.monotonic() + 3.0

    def check() -> None:
        while time.monotonic() < stop:
            try:
                if map_words_to_tokens(tokenizer, prompt, ["apple", "orange", "plate"]) != alone_words:
                    mismatches.append("words")
            except Exception as exc:
                errors.append(repr(exc))
            calls[0] += 1

    def encode() -> None:
        while time.monotonic() < stop:
            try:
                if not torch.equal(text_embeds(tiny, "3dof", prompt, True), alone_embeds):
                    mismatches.append("embeds")
            except Exception as exc:
                errors.append(repr(exc))
            calls[0] += 1

    threads = [threading.Thread(target=f) for f in (check, check, encode, encode)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert calls[0] > 100
    assert errors == [] and mismatches == [], (errors[:3], mismatches[:3])
