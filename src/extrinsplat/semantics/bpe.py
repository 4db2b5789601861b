"""CLIP's byte-level BPE tokenizer, as in OpenAI's `simple_tokenizer.py` (of its packages, ftfy only).

Text is cleaned (`ftfy.fix_text`, HTML entities unescaped, whitespace collapsed), lowercased,
split into words by CLIP's pattern
    <|startoftext|> | <|endoftext|> | 's 't 're 've 'm 'll 'd | letters+ | one number char | other+
(letters = Unicode category L*, numbers = N*, spaces = Unicode White_Space as the `regex`
package's \\s, matched here by a small scanner instead of that package), each word's UTF-8
bytes are mapped to printable characters (`bytes_to_unicode`), the last one marked with
`</w>`, and the BPE merges are applied by rank.

The vocabulary is the one CLIP builds from its merges file (`bpe_simple_vocab_16e6.txt.gz`):
256 byte characters, the same with `</w>`, one token per merge, then <|startoftext|> and
<|endoftext|>. With the real file (its first 48,894 merges after its header line) that gives
49,408 tokens, <|startoftext|> = 49406, <|endoftext|> = 49407. HuggingFace's `vocab.json` +
`merges.txt` layout is read too (ids then come from vocab.json). Both references skip the first
line of a merges file unread (OpenAI's begins '"bpe_simple_vocab_16e6.txt#version: 0.2', not '#'),
and so does this reader.
"""

from __future__ import annotations

import gzip
import html
import json
import os
import re
import unicodedata
from functools import lru_cache
from pathlib import Path

import numpy as np

START = "<|startoftext|>"
END = "<|endoftext|>"
CONTEXT_LENGTH = 77
CLIP_MERGE_COUNT = 49152 - 256 - 2  # merges OpenAI's CLIP reads from its file
CONTRACTIONS = ("'s", "'t", "'re", "'ve", "'m", "'ll", "'d")
# Unicode's White_Space characters: what `\s` matches in the `regex` package CLIP uses (Python's
# str.isspace and re's \s also take the separators U+001C..U+001F, which CLIP keeps as symbols)
WHITE_SPACE = "\t\n\x0b\x0c\r \x85\xa0\u1680\u2000\u2001\u2002\u2003\u2004\u2005\u2006\u2007\u2008\u2009\u200a\u2028\u2029\u202f\u205f\u3000"
_WHITE_SPACE_RUN = re.compile(f"[{WHITE_SPACE}]+")


class BPEFileError(ValueError):
    """A merges / vocabulary file that cannot be read as CLIP's BPE."""


@lru_cache(maxsize=1)
def bytes_to_unicode() -> dict[int, str]:
    """Byte value -> printable character (CLIP's and GPT-2's table): the 188 printable Latin-1
    bytes map to themselves and come first, the other 68 map to chr(256), chr(257), ... in byte order."""
    printable = [*range(ord("!"), ord("~") + 1), *range(ord("¡"), ord("¬") + 1), *range(ord("®"), ord("ÿ") + 1)]
    others = [b for b in range(256) if b not in printable]
    return {b: chr(b) for b in printable} | {b: chr(256 + n) for n, b in enumerate(others)}


def clean_text(text: str) -> str:
    """CLIP's basic_clean (ftfy.fix_text, HTML unescaped twice) + whitespace_clean + lowercase."""
    import ftfy

    text = html.unescape(html.unescape(ftfy.fix_text(text))).strip(WHITE_SPACE)
    return _WHITE_SPACE_RUN.sub(" ", text).strip(WHITE_SPACE).lower()


def _kind(ch: str) -> str:
    """'s' space, 'L' letter, 'N' number, 'o' anything else (CLIP's pattern classes)."""
    if ch in WHITE_SPACE:
        return "s"
    category = unicodedata.category(ch)[0]
    return category if category in ("L", "N") else "o"


def split_words(text: str) -> list[str]:
    """The words CLIP's regular expression finds in cleaned text (see the module docstring)."""
    words, i, n = [], 0, len(text)
    while i < n:
        kind = _kind(text[i])
        if kind == "s":
            i += 1
            continue
        special = next((s for s in (START, END) if text.startswith(s, i)), None)
        contraction = next((c for c in CONTRACTIONS if text.startswith(c, i)), None)
        if special or contraction:
            word = special or contraction
        elif kind == "N":
            word = text[i]
        else:
            j = i + 1
            while j < n and _kind(text[j]) == kind:
                j += 1
            word = text[i:j]
        words.append(word)
        i += len(word)
    return words


class ClipBPE:
    """Byte-level BPE with CLIP's vocabulary. `encode(text)` -> token ids without start/end;
    `tokenize(texts)` -> (n, 77) int64 ids with start/end and zero padding, and the EOT positions."""

    def __init__(self, merges: list[tuple[str, str]], vocab: dict[str, int] | None = None):
        if vocab is None:
            byte_chars = list(bytes_to_unicode().values())
            tokens = byte_chars + [c + "</w>" for c in byte_chars] + ["".join(m) for m in merges] + [START, END]
            vocab = {t: i for i, t in enumerate(tokens)}
        for special in (START, END):
            if special not in vocab:
                raise BPEFileError(f"the vocabulary has no {special} token")
        self.encoder = vocab
        self.ranks = {m: i for i, m in enumerate(merges)}
        self.start_id, self.end_id = vocab[START], vocab[END]
        self._cache: dict[str, list[str]] = {START: [START], END: [END]}

    @classmethod
    def from_file(cls, merges_path: str | os.PathLike, vocab_path: str | os.PathLike | None = None) -> "ClipBPE":
        """Read OpenAI's `bpe_simple_vocab_16e6.txt(.gz)` (first 48,894 merges, vocabulary built
        from them) or HuggingFace's `merges.txt` with its `vocab.json` (found beside it when not given)."""
        merges_path = Path(merges_path)
        lines = _read_lines(merges_path)
        if vocab_path is None and (merges_path.parent / "vocab.json").exists() and merges_path.name == "merges.txt":
            vocab_path = merges_path.parent / "vocab.json"
        body = lines[1:]  # a header line, read by neither reference (see the module docstring)
        if vocab_path is None:
            body = body[:CLIP_MERGE_COUNT]
        merges = []
        for number, line in enumerate(body, start=2):
            parts = line.split()
            if len(parts) != 2:
                raise BPEFileError(f"{merges_path}: line {number} is not a merge of two symbols: {line[:60]!r}")
            merges.append((parts[0], parts[1]))
        if not merges:
            raise BPEFileError(f"{merges_path}: no BPE merges found")
        vocab = None
        if vocab_path is not None:
            try:
                vocab = json.loads(Path(vocab_path).read_text(encoding="utf-8"))
            except (OSError, ValueError) as e:
                raise BPEFileError(f"{vocab_path}: not a JSON vocabulary ({e})") from None
            if not isinstance(vocab, dict) or not all(isinstance(v, int) for v in vocab.values()):
                raise BPEFileError(f"{vocab_path}: expected a JSON object token -> integer id")
        return cls(merges, vocab)

    def bpe(self, word: str) -> list[str]:
        """BPE symbols of one word (already byte-mapped), the last one ending in </w>."""
        if word in self._cache:
            return self._cache[word]
        symbols = list(word[:-1]) + [word[-1] + "</w>"]
        while len(symbols) > 1:
            best = min(zip(symbols, symbols[1:]), key=lambda pair: self.ranks.get(pair, np.inf))
            if best not in self.ranks:
                break
            merged, i = [], 0
            while i < len(symbols):  # merge every occurrence of the best-ranked pair, left to right
                if i + 1 < len(symbols) and (symbols[i], symbols[i + 1]) == best:
                    merged.append(symbols[i] + symbols[i + 1])
                    i += 2
                else:
                    merged.append(symbols[i])
                    i += 1
            symbols = merged
        self._cache[word] = symbols
        return symbols

    def encode(self, text: str) -> list[int]:
        """Token ids of `text` (cleaned and lowercased), without start/end tokens."""
        table = bytes_to_unicode()
        ids = []
        for word in split_words(clean_text(text)):
            mapped = word if word in (START, END) else "".join(table[b] for b in word.encode("utf-8"))
            try:
                ids.extend(self.encoder[s] for s in self.bpe(mapped))
            except KeyError as e:
                raise BPEFileError(f"BPE symbol {e.args[0]!r} is not in the vocabulary: merges and vocabulary do not match") from None
        return ids

    def tokenize(self, texts: list[str], context_length: int = CONTEXT_LENGTH) -> tuple[np.ndarray, np.ndarray]:
        """(n, context_length) int64 ids: start, tokens, end, zeros; long texts are cut and end
        with <|endoftext|> (open_clip's truncate). Also the (n,) int64 positions of the first
        <|endoftext|>, where CLIP pools (its argmax over ids: a text may hold one of its own)."""
        ids = np.zeros((len(texts), context_length), np.int64)
        eot = np.zeros(len(texts), np.int64)
        for row, text in enumerate(texts):
            tokens = [self.start_id] + self.encode(text)[: context_length - 2] + [self.end_id]
            ids[row, : len(tokens)] = tokens
            eot[row] = tokens.index(self.end_id)
        return ids, eot


def _read_lines(path: Path) -> list[str]:
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise BPEFileError(f"{path}: BPE merges file not found") from None
    except OSError as e:
        raise BPEFileError(f"{path}: cannot read the BPE merges file ({e})") from None
    try:
        if raw[:2] == b"\x1f\x8b":
            raw = gzip.decompress(raw)
        return raw.decode("utf-8").rstrip("\n").split("\n")
    except (OSError, EOFError, UnicodeDecodeError) as e:
        raise BPEFileError(f"{path}: not a UTF-8 (optionally gzipped) BPE merges file ({e})") from None
