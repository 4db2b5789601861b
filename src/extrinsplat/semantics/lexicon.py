"""What an object's nouns mean: their dictionary definitions (glosses) from WordNet.

Five nouns say what a thing is; people often ask by what it is for ("something to fasten sheets
of paper together", "where I sleep at night"), which no noun says and a sentence encoder ties to
a noun only weakly. A dictionary definition says it: WordNet defines a stapler as "a machine that
inserts staples into sheets of paper in order to fasten them together" and a bed as "a piece of
furniture that provides a place to sleep". The index keeps one definition per noun beside the
nouns (`extrinsplat.index`), and the relative query rule scores use queries against them too
(`extrinsplat.index.rules`). WordNet's hypernyms also say which things are kinds of which
(`same_kind`: a floor lamp is a lamp, an ironing board is no iron), which the rule reads for
bare nouns. This is an addition to ExtrinSplat (CVPR 2026), Sec. 3.4, whose text features are
the nouns alone; the paper's rule reads neither.

The table shipped in ``data/noun_glosses.tsv.xz`` (written by scripts/make_glosses.py from
Princeton's WordNet 3.1; licence in data/NOTICE) holds the definitions of the nouns of physical
things (animals, artefacts, body parts, food, natural objects, plants, substances).

    glosses, vectors = choose_glosses([["stapler", "office supply"]], [noun_vectors], encoder)
"""

from __future__ import annotations

import lzma
import re
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path

import numpy as np

GLOSS_TABLE = Path(__file__).parent / "data" / "noun_glosses.tsv.xz"
MAX_SENSES = 6
"""The senses of a noun considered, in WordNet's order (most frequent first)."""

# WordNet's detachment rules for nouns (morphy), in its order: suffix -> replacement.
_DETACH = (
    ("ses", "s"),
    ("xes", "x"),
    ("zes", "z"),
    ("ches", "ch"),
    ("shes", "sh"),
    ("men", "man"),
    ("ies", "y"),
    ("s", ""),
)
# and the regular plurals in -ves that WordNet lists among its exceptions ("knives", "shelves")
_DETACH += (("ves", "fe"), ("ves", "f"))
HYPERNYM_REACH = 1
"""How many levels above a bare noun an object's noun may be and still name its kind ("lamp" for
"floor lamp"); a noun further up ("vehicle" for "car") is too general to say the object is one."""
_DETERMINERS = {"a", "an", "the", "some", "this", "that", "my", "your", "our", "one"}


@lru_cache(maxsize=1)
def _table() -> tuple[list[str], dict[str, str]]:
    """The shipped table, its fields left as text until a lookup needs them.

    Per synset (in number order) its "lemma <tab> definition <tab> hypernyms" text, and per
    lemma its synsets' numbers, comma-separated.
    """
    synsets: list[str] = []
    lemmas: dict[str, str] = {}
    for line in lzma.decompress(GLOSS_TABLE.read_bytes()).decode().splitlines():
        kind, key, rest = line.split("\t", 2)
        if kind == "S":
            if int(key) != len(synsets):
                raise ValueError(f"{GLOSS_TABLE}: synset {key} out of order")
            synsets.append(rest)
        else:
            lemmas[key] = rest
    return synsets, lemmas


def _text(s: int) -> str:
    lemma, definition, _ = _table()[0][s].split("\t")
    return f"{lemma}: {definition}"


def _parents(s: int) -> tuple[int, ...]:
    return tuple(int(h) for h in _table()[0][s].rsplit("\t", 1)[1].split(",") if h)


def _lemma(word: str, lemmas: dict) -> str | None:
    """The lemma the table holds for a word: the word itself, else its singular by the plural rules."""
    if word in lemmas:
        return word
    for suffix, replacement in _DETACH:
        if word.endswith(suffix) and len(word) > len(suffix) + 1:
            base = word[: -len(suffix)] + replacement
            if base in lemmas:
                return base
    return None


def _lookup(word: str, lemmas: dict) -> tuple[int, ...]:
    lemma = _lemma(word, lemmas)
    return () if lemma is None else tuple(int(x) for x in lemmas[lemma].split(","))


def noun_senses(noun: str, max_senses: int = MAX_SENSES) -> list[str]:
    """The definitions of a noun's physical senses, most frequent first, as "lemma: definition".

    The noun is looked up as written (lower case, spaces and hyphens as WordNet writes them),
    then by WordNet's plural rules ("cushions" -> "cushion", "knives" -> "knife"), then by its
    last word, the head of a compound ("plush doll" -> "doll").

    Parameters
    ----------
    noun : str
        One noun or noun phrase.
    max_senses : int, default MAX_SENSES
        At most this many senses.

    Returns
    -------
    list of str
        The senses' texts; empty for a noun WordNet does not hold as a physical thing (a proper
        name, an abstraction).
    """
    return [_text(s) for s in _synsets(noun, head=True)[:max_senses]]


def _synsets(noun: str, head: bool) -> tuple[int, ...]:
    """The noun's physical synsets, most frequent first.

    Looked up as written, then by the plural rules, then (with `head`) by its last word.
    """
    lemmas = _table()[1]
    word = " ".join(re.findall(r"[\w'-]+", noun.lower()))
    found = ()
    for candidate in dict.fromkeys((word, word.replace("-", " "), word.replace("-", ""))):
        found = found or _lookup(candidate, lemmas)
    if not found and head and " " in word:
        found = _lookup(word.rsplit(" ", 1)[1], lemmas)
    return found


def singular(word: str) -> str:
    """A word's singular by WordNet's plural rules, where WordNet holds it: "knives" -> "knife".

    Parameters
    ----------
    word : str
        One word, lower case.

    Returns
    -------
    str
        The singular WordNet holds (the word itself when it holds the word as written), else the
        word unchanged.
    """
    return _lemma(word, _table()[1]) or word


def is_thing(word: str) -> bool:
    """Whether WordNet holds a word (or its singular) as a physical thing: "plants" yes, "night" no."""
    return bool(_synsets(word, head=False))


def holds(nouns: Sequence[str], phrase: str) -> bool:
    """Whether an object's nouns name it as a holder of what a phrase names ("pen holder": "my pens").

    A noun whose modifier is the phrase's head word, in singular ("pen holder", "key bowl"), or a
    closed compound that starts with it ("bookshelf" for "books"), names a container, rack or
    stand of that thing: a text that mentions the thing may well be asking for the holder.

    Parameters
    ----------
    nouns : sequence of str
        The object's nouns.
    phrase : str
        A noun phrase of the text, lower case.

    Returns
    -------
    bool
        True where one of the nouns is such a compound.
    """
    words = phrase.split()
    if not words:
        return False
    head = singular(words[-1])
    for noun in nouns:
        parts = re.findall(r"[\w'-]+", noun.lower())
        if any(singular(w) == head for w in parts[:-1]):
            return True
        # a closed compound: at least three letters past the head word ("bookcase", not "books")
        if parts and parts[-1].startswith(head) and len(parts[-1]) >= len(head) + 3 and singular(parts[-1]) != head:
            return True
    return False


@lru_cache(maxsize=1 << 16)
def _kinds(noun: str, head: bool, up: int = 1000) -> frozenset[int]:
    """The noun's physical synsets and their hypernyms up to `up` levels (within the table)."""
    seen, level = set(), set(_synsets(noun, head))
    for _ in range(up + 1):
        seen |= level
        level = {p for s in level for p in _parents(s)} - seen
        if not level:
            break
    return frozenset(seen)


def same_kind(text: str, nouns: Sequence[str]) -> bool | None:
    """Whether a bare noun names a kind that one of an object's nouns is, or that is one of them.

    WordNet's hypernyms decide: "lamp" and "floor lamp" are of one kind (a floor lamp is a
    lamp), "an ironing board" and "iron" are not, nor are "a car" and "bicycle" (siblings under
    "wheeled vehicle"). The text is looked up as a whole (plural rules, no head word: "a toy
    train" is not "train"), each noun as `noun_senses` does.

    Parameters
    ----------
    text : str
        A bare noun (leading determiners are dropped).
    nouns : sequence of str
        One object's nouns.

    Returns
    -------
    bool or None
        True when a sense of the text is a sense of a noun, one of its hypernyms or one of its
        hyponyms; False when none is; None when WordNet holds the text or none of the nouns as
        a physical thing (nothing to decide on).
    """
    words = re.findall(r"[\w'-]+", text.lower())
    while words and words[0] in _DETERMINERS:
        words = words[1:]
    query = _synsets(" ".join(words), head=False)
    if not query:
        return None
    near = _kinds(" ".join(words), False, HYPERNYM_REACH)
    known = False
    for noun in nouns:
        kinds = _kinds(noun, True)
        if kinds:
            known = True
            # the text is a noun's kind (or a kind above it), or a noun's sense is below the text's
            if any(q in kinds for q in query) or any(s in near for s in _synsets(noun, True)):
                return True
    return False if known else None


def choose_glosses(
    nouns: Sequence[Sequence[str]], noun_vectors: Sequence[np.ndarray], encoder
) -> tuple[tuple[tuple[str, ...], ...], np.ndarray, np.ndarray]:
    """One definition per noun of each object, the sense that fits the object's other nouns.

    A noun with several senses ("mouse": the rodent, the computer device) takes the sense whose
    text is closest (cosine) to the object's noun centroid, the unit mean of its noun vectors;
    two nouns of one object that give the same sense give it once. All candidate texts are
    encoded in one call.

    Parameters
    ----------
    nouns : sequence of sequence of str
        Per object its nouns.
    noun_vectors : sequence of (n_i, D) arrays
        Per object its nouns' unit embeddings by `encoder`, in the same order.
    encoder : TextEncoder
        The encoder of the nouns (``encode(list[str]) -> (n, D)``).

    Returns
    -------
    glosses : tuple of tuple of str
        Per object its chosen definitions (possibly none).
    vectors : (M, D) float32
        Their unit embeddings, object by object.
    offsets : (O + 1,) int64
        Object o's rows of `vectors` are ``offsets[o]:offsets[o + 1]``.

    Raises
    ------
    ValueError
        When the encoder returns the wrong shape or non-finite values.
    """
    senses = [[noun_senses(n) for n in ns] for ns in nouns]
    candidates = list(dict.fromkeys(t for per in senses for ss in per for t in ss))
    dim = int(encoder.dim)
    vectors = np.asarray(encoder.encode(candidates), np.float32) if candidates else np.zeros((0, dim), np.float32)
    if vectors.shape != (len(candidates), dim) or not np.all(np.isfinite(vectors)):
        raise ValueError(f"encoder {encoder.name} returned shape {vectors.shape}, expected ({len(candidates)}, {dim})")
    row = {t: i for i, t in enumerate(candidates)}
    chosen, rows = [], []
    for per, nv in zip(senses, noun_vectors):
        centroid = np.asarray(nv, np.float32).sum(axis=0) if len(nv) else np.zeros(dim, np.float32)
        picked: dict[str, None] = {}
        for ss in per:
            if ss:
                fits = vectors[[row[t] for t in ss]] @ centroid
                picked[ss[int(np.argmax(fits))]] = None
        chosen.append(tuple(picked))
        rows += [row[t] for t in picked]
    offsets = np.concatenate([[0], np.cumsum([len(c) for c in chosen])]).astype(np.int64)
    return tuple(chosen), vectors[rows].reshape(len(rows), dim), offsets
