"""Host-side instruction tokenizer: any string -> ``i32[L]`` (numpy, no vocabulary file).

Layout of one instruction (``L = max_tokens`` int32 ids, the model's ``max_tokens``, default
``MAX_TOKENS = 24``; ``0`` = padding):

    tokens.reshape(L // 2, 2) == [[word_id, subword_id], ...]     L // 2 = 12 words by default

* The text is lower-cased and split on non-alphanumerics (so punctuation, underscores and
  hyphens separate words: ``"alphabet_soup,"`` -> ``alphabet``, ``soup``). Articles
  (``a``, ``an``, ``the``) are dropped because they carry no grounding signal and LIBERO's long
  instructions would otherwise overflow 12 words; words past the ``L // 2``-th are truncated
  (``lost_words`` names them: at 24 ids, two LIBERO-10 / CF-Long instructions lose the words
  that name their second subgoal's target; models trained with ``model.max_tokens=40`` keep all).
* ``word_id = 1 + crc32("w:" + word) % (vocab_size - 1)``: a stable hash of the whole word.
* ``subword_id = 1 + crc32("s:" + word[:4]) % (vocab_size - 1)``: a hash of the word's first
  four characters (the stem), in its own embedding table in the model. Unseen inflections and
  compound names that share a stem with a training word (``tomatoes`` / ``tomato``,
  ``bowls`` / ``bowl``, ``ketchups`` / ``ketchup``) still carry signal, and two words whose
  word ids collide are usually separated by their stem ids (independent salts).
* Any string encodes; a string without words (``""``, ``"!!"``, ``"the"``) gives the null
  instruction ``NULL_TOKENS`` (all zeros), which the model treats as fully masked language.

The model derives its language mask from ``word_id != 0``.
"""

from __future__ import annotations

import re
import zlib
from collections.abc import Sequence

import numpy as np

MAX_TOKENS = 24
"""Length of one tokenized instruction (``i32[MAX_TOKENS]``)."""

IDS_PER_WORD = 2
"""Ids per word: (word id, subword/stem id)."""

MAX_WORDS = MAX_TOKENS // IDS_PER_WORD
"""Words kept per instruction (longer instructions are truncated)."""

VOCAB_SIZE = 1024
"""Hash buckets per id stream, id 0 reserved for padding; ``ModelConfig.vocab_size`` default."""

STEM_CHARS = 4
"""Characters of a word hashed into its subword id."""

STOP_WORDS = frozenset({"a", "an", "the"})

NULL_TOKENS = np.zeros((MAX_TOKENS,), np.int32)
"""The null instruction: all padding (read-only)."""
NULL_TOKENS.setflags(write=False)

_SPLIT = re.compile(r"[^0-9a-z]+")


def _hash_id(salt: str, text: str, vocab_size: int) -> int:
    return 1 + zlib.crc32(f"{salt}:{text}".encode()) % (vocab_size - 1)


def split_words(text: str) -> list[str]:
    """The words ``tokenize`` encodes (lower-cased, articles dropped, not yet truncated)."""
    return [w for w in _SPLIT.split(text.lower()) if w and w not in STOP_WORDS]


def _max_words(max_tokens: int) -> int:
    if max_tokens < IDS_PER_WORD or max_tokens % IDS_PER_WORD:
        raise ValueError(
            f"max_tokens must be a positive multiple of {IDS_PER_WORD} (word id, stem id), "
            f"got {max_tokens}"
        )
    return max_tokens // IDS_PER_WORD


def tokenize(text: str, vocab_size: int = VOCAB_SIZE, max_tokens: int = MAX_TOKENS) -> np.ndarray:
    """Encodes one instruction.

    Args:
      text: any string (unknown words, punctuation and the empty string are fine).
      vocab_size: hash buckets per id stream; must equal the model's ``vocab_size``.
      max_tokens: the encoding's length, the model's ``max_tokens`` (``max_tokens / 2`` words
        are kept; `lost_words` names what a longer instruction loses).

    Returns:
      ``np.int32[max_tokens]``: ``[w0, s0, w1, s1, ...]`` word/stem id pairs, zero padded.
    """
    if not isinstance(text, str):
        raise TypeError(f"tokenize expects a str, got {type(text).__name__}: {text!r}")
    if vocab_size < 2:
        raise ValueError(f"vocab_size must be >= 2 (id 0 is padding), got {vocab_size}")
    words = _max_words(max_tokens)
    tokens = np.zeros((words, IDS_PER_WORD), np.int32)
    for i, word in enumerate(split_words(text)[:words]):
        tokens[i, 0] = _hash_id("w", word, vocab_size)
        tokens[i, 1] = _hash_id("s", word[:STEM_CHARS], vocab_size)
    return tokens.reshape(max_tokens)


def tokenize_batch(
    texts: Sequence[str], vocab_size: int = VOCAB_SIZE, max_tokens: int = MAX_TOKENS
) -> np.ndarray:
    """Encodes a list of instructions.

    Args:
      texts: ``B`` strings.
      vocab_size, max_tokens: as in ``tokenize``.

    Returns:
      ``np.int32[B, max_tokens]``.
    """
    if isinstance(texts, str):
        raise TypeError("tokenize_batch expects a list of strings; use tokenize() for one string")
    out = np.zeros((len(texts), max_tokens), np.int32)
    for i, text in enumerate(texts):
        out[i] = tokenize(text, vocab_size, max_tokens)
    return out


def lost_words(text: str, max_tokens: int = MAX_TOKENS) -> list[str]:
    """The words of ``text`` an encoding of ``max_tokens`` ids drops (past its ``max_tokens / 2``
    words); empty when the whole instruction is encoded."""
    return split_words(text)[_max_words(max_tokens) :]


def is_null(tokens: np.ndarray) -> np.ndarray:
    """True where an instruction is the null instruction. ``[..., MAX_TOKENS] -> bool[...]``."""
    return ~np.any(np.asarray(tokens) != 0, axis=-1)
