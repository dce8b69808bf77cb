"""Step 3: cross-attention capture and the joint representation R(w)."""

from paca.attention.capture import AttentionStore, CrossAttentionCapture, capture_cross_attention
from paca.attention.representation import Representation, joint_representation
from paca.attention.tokens import WordTokens, map_words_to_tokens

__all__ = [
    "AttentionStore",
    "CrossAttentionCapture",
    "Representation",
    "WordTokens",
    "capture_cross_attention",
    "joint_representation",
    "map_words_to_tokens",
]
