r"""CLIP's byte-level BPE tokenizer, as in OpenAI's `simple_tokenizer.py` (of its packages, ftfy only).

The tokenizer of the CLIP text features of ExtrinSplat (CVPR 2026), Sec. 3.4.

Text is cleaned (`ftfy.fix_text`, HTML entities unescaped, whitespace collapsed), lowercased,
split into words by CLIP's pattern::

    <|startoftext|> | <|endoftext|> | 's 't 're 've 'm 'll 'd | letters+ | one number char | other+

(letters = Unicode category L*, numbers = N*, spaces = Unicode White_Space as the `regex`
package's \s, matched here by a small scanner instead of that package), each word's UTF-8
bytes are mapped to printable characters (`bytes_to_unicode`), the last one marked with
`</w>`, and the BPE merges are applied by rank.

The vocabulary is the one CLIP builds from its merges file (`bpe_simple_vocab_16e6.txt.gz`):
256 byte characters, the same with `</w>`, one token per merge, then <|startoftext|> and
<|endoftext|>. With the real file (its first 48,894 merges after its header line) that gives
49,408 tokens, <|startoftext|> = 49406, <|endoftext|> = 49407. HuggingFace's `vocab.json` +
`merges.txt` layout is read too (ids then come from vocab.json). Both references skip the first
line of a merges file unread (OpenAI's begins '"bpe_simple_vocab_16e6.txt#version: 0.2', not '#'),
and so does this reader.

`TokenizerJsonBPE` reads the same BPE from a HuggingFace tokenizer.json (the transformers.js /
onnx-community CLIP repositories ship one) through the `tokenizers` package, with the same
cleaning and the same fixed-length layout.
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
WHITE_SPACE = (
    "\t\n\x0b\x0c\r \x85\xa0\u1680\u2000\u2001\u2002\u2003\u2004\u2005\u2006\u2007\u2008\u2009\u200a"
    "\u2028\u2029\u202f\u205f\u3000"
)
_WHITE_SPACE_RUN = re.compile(f"[{WHITE_SPACE}]+")


class BPEFileError(ValueError):
    """A merges / vocabulary file that cannot be read as CLIP's BPE."""


@lru_cache(maxsize=1)
def bytes_to_unicode() -> dict[int, str]:
    """CLIP's and GPT-2's table from byte values to printable characters.

    The 188 printable Latin-1 bytes map to themselves and come first, the other 68 map to
    chr(256), chr(257), ... in byte order.

    Returns
    -------
    dict of int to str
        {byte value 0..255: one character}.
    """
    printable = [*range(ord("!"), ord("~") + 1), *range(ord("¡"), ord("¬") + 1), *range(ord("®"), ord("ÿ") + 1)]
    others = [b for b in range(256) if b not in printable]
    return {b: chr(b) for b in printable} | {b: chr(256 + n) for n, b in enumerate(others)}


def clean_text(text: str) -> str:
    """CLIP's basic_clean (ftfy.fix_text, HTML unescaped twice), whitespace_clean and lowercase.

    Parameters
    ----------
    text : str
        Raw text.

    Returns
    -------
    str
        The cleaned, lowercased text.
    """
    import ftfy  # imported on first use: it takes a noticeable time to import, and only CLIP needs it

    text = html.unescape(html.unescape(ftfy.fix_text(text))).strip(WHITE_SPACE)
    return _WHITE_SPACE_RUN.sub(" ", text).strip(WHITE_SPACE).lower()


def _kind(ch: str) -> str:
    """'s' space, 'L' letter, 'N' number, 'o' anything else (CLIP's pattern classes)."""
    if ch in WHITE_SPACE:
        return "s"
    category = unicodedata.category(ch)[0]
    return category if category in ("L", "N") else "o"


def split_words(text: str) -> list[str]:
    """The words CLIP's regular expression finds in cleaned text (see the module docstring).

    Parameters
    ----------
    text : str
        Cleaned text (`clean_text`).

    Returns
    -------
    list of str
        The words, in order.
    """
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
    """Byte-level BPE with CLIP's vocabulary.

    `encode` gives a text's token ids without start/end; `tokenize` gives (n, 77) int64 ids with
    start/end and zero padding, and the <|endoftext|> positions.

    Parameters
    ----------
    merges : list of tuple of str
        The BPE merges, by rank.
    vocab : dict of str to int, optional
        Token -> id; default built from the merges as CLIP does (see the module docstring).

    Raises
    ------
    BPEFileError
        When the vocabulary lacks <|startoftext|> or <|endoftext|>.
    """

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
    def from_file(cls, merges_path: str | os.PathLike, vocab_path: str | os.PathLike | None = None) -> ClipBPE:
        """Read OpenAI's or HuggingFace's BPE files.

        Parameters
        ----------
        merges_path : str or os.PathLike
            OpenAI's `bpe_simple_vocab_16e6.txt(.gz)` (its first 48,894 merges are read, and the
            vocabulary built from them) or HuggingFace's `merges.txt`.
        vocab_path : str or os.PathLike, optional
            HuggingFace's `vocab.json`; found beside a `merges.txt` when not given.

        Returns
        -------
        ClipBPE
            The tokenizer.

        Raises
        ------
        BPEFileError
            For a file that cannot be read or is not a merges / vocabulary file.
        """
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
        """BPE symbols of one word.

        Parameters
        ----------
        word : str
            One word, already byte-mapped (`bytes_to_unicode`).

        Returns
        -------
        list of str
            The symbols, the last one ending in </w>.
        """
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
        """Token ids of a text, without start/end tokens.

        Parameters
        ----------
        text : str
            Raw text; it is cleaned and lowercased.

        Returns
        -------
        list of int
            The ids.

        Raises
        ------
        BPEFileError
            When a symbol is missing from the vocabulary (merges and vocabulary do not match).
        """
        table = bytes_to_unicode()
        ids = []
        for word in split_words(clean_text(text)):
            mapped = word if word in (START, END) else "".join(table[b] for b in word.encode("utf-8"))
            try:
                ids.extend(self.encoder[s] for s in self.bpe(mapped))
            except KeyError as e:
                raise BPEFileError(
                    f"BPE symbol {e.args[0]!r} is not in the vocabulary: merges and vocabulary do not match"
                ) from None
        return ids

    def tokenize(self, texts: list[str], context_length: int = CONTEXT_LENGTH) -> tuple[np.ndarray, np.ndarray]:
        """Token ids of texts in CLIP's fixed-length layout.

        Parameters
        ----------
        texts : list of str
            n texts.
        context_length : int, optional
            Tokens per row.

        Returns
        -------
        ids : numpy.ndarray
            (n, context_length) int64: start, tokens, end, zeros; long texts are cut and end with
            <|endoftext|> (open_clip's truncate).
        eot : numpy.ndarray
            (n,) int64 positions of the first <|endoftext|>, where CLIP pools (its argmax over
            ids: a text may hold one of its own).

        Raises
        ------
        BPEFileError
            When a symbol is missing from the vocabulary.
        """
        return fixed_length([self.encode(text) for text in texts], self.start_id, self.end_id, context_length)


def fixed_length(
    token_rows: list[list[int]], start_id: int, end_id: int, context_length: int = CONTEXT_LENGTH
) -> tuple[np.ndarray, np.ndarray]:
    """Token ids in CLIP's fixed-length layout: start, tokens, end, zeros.

    Parameters
    ----------
    token_rows : list of list of int
        n texts' token ids, without start/end.
    start_id, end_id : int
        The ids of <|startoftext|> and <|endoftext|>.
    context_length : int, optional
        Tokens per row.

    Returns
    -------
    ids : numpy.ndarray
        (n, context_length) int64; long texts are cut and end with <|endoftext|> (open_clip's
        truncate).
    eot : numpy.ndarray
        (n,) int64 positions of the first <|endoftext|>.
    """
    ids = np.zeros((len(token_rows), context_length), np.int64)
    eot = np.zeros(len(token_rows), np.int64)
    for row, body in enumerate(token_rows):
        tokens = [start_id] + list(body)[: context_length - 2] + [end_id]
        ids[row, : len(tokens)] = tokens
        eot[row] = tokens.index(end_id)
    return ids, eot


class TokenizerJsonBPE:
    """CLIP's BPE from a HuggingFace ``tokenizer.json`` (the `tokenizers` package).

    The tokenizer of the transformers.js / onnx-community CLIP repositories. Text is cleaned as
    OpenAI's tokenizer cleans it (`clean_text`: ftfy, HTML entities, whitespace, lowercase)
    before the file's own normaliser, pre-tokeniser and BPE model run; the file's special-token
    template, padding and truncation are not used: `tokenize` lays the ids out as `ClipBPE`
    does (start, at most 75 tokens, end, zeros).

    Parameters
    ----------
    path : str or os.PathLike
        The tokenizer.json.

    Raises
    ------
    BPEFileError
        For a file that `tokenizers` cannot read, or a vocabulary without <|startoftext|> or
        <|endoftext|>.
    """

    def __init__(self, path: str | os.PathLike):
        # tokenizers is imported on first use: a merges file needs no more than ftfy
        from tokenizers import Tokenizer

        self.path = Path(path)
        try:
            self.tokenizer = Tokenizer.from_file(str(self.path))
        except Exception as e:  # tokenizers raises a plain Exception
            raise BPEFileError(f"{self.path}: not a HuggingFace tokenizer.json ({str(e)[:200]})") from None
        self.tokenizer.no_padding()
        self.tokenizer.no_truncation()
        ids = {special: self.tokenizer.token_to_id(special) for special in (START, END)}
        missing = [special for special, i in ids.items() if i is None]
        if missing:
            raise BPEFileError(f"{self.path}: the vocabulary has no {', '.join(missing)} token (not CLIP's tokenizer)")
        self.start_id, self.end_id = ids[START], ids[END]

    def encode(self, text: str) -> list[int]:
        """Token ids of a text, without start/end tokens.

        Parameters
        ----------
        text : str
            Raw text; it is cleaned and lowercased.

        Returns
        -------
        list of int
            The ids.
        """
        return list(self.tokenizer.encode(clean_text(text), add_special_tokens=False).ids)

    def tokenize(self, texts: list[str], context_length: int = CONTEXT_LENGTH) -> tuple[np.ndarray, np.ndarray]:
        """Token ids of texts in CLIP's fixed-length layout (as `ClipBPE.tokenize`).

        Parameters
        ----------
        texts : list of str
            n texts.
        context_length : int, optional
            Tokens per row.

        Returns
        -------
        ids : numpy.ndarray
            (n, context_length) int64: start, tokens, end, zeros.
        eot : numpy.ndarray
            (n,) int64 positions of the first <|endoftext|>.
        """
        cleaned = [clean_text(text) for text in texts]
        rows = [e.ids for e in self.tokenizer.encode_batch(cleaned, add_special_tokens=False)] if cleaned else []
        return fixed_length(rows, self.start_id, self.end_id, context_length)


def is_tokenizer_json(path: str | os.PathLike) -> bool:
    """Whether a file is a JSON document (a tokenizer.json) rather than a BPE merges file.

    Read from the content, not the name: a file in the Hugging Face cache is named by its hash.

    Parameters
    ----------
    path : str or os.PathLike
        The file.

    Returns
    -------
    bool
        True when its first non-blank byte is "{".
    """
    try:
        with open(path, "rb") as f:
            head = f.read(256)
    except OSError:
        return False
    return head.lstrip().startswith(b"{")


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
