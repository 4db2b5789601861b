"""Query rules: which objects a text query selects, given each object's score.

Two rules decide the matched set I_m from the scores s_i = max_{q in Q_i} sim(s, q) of
ExtrinSplat (CVPR 2026), Sec. 3.5, Eq. (5):

``"paper"``
    Eq. (6) as the paper writes it: I_m = {i : s_i > eta}. One absolute threshold; what the
    paper-protocol evaluation uses with CLIP.
``"relative"`` (the default)
    The paper's test at a noun-level threshold eta (an exact or near-exact noun match, as for
    single nouns), or else the single best object when it stands out: its score is above a floor,
    above the runner-up object's by a margin, and above the query's score against canonical
    phrases ("object", "things", "stuff", "texture", as LERF's relevancy) by a margin. A
    descriptive phrase or a sentence scores lower against every noun than a noun does, so what
    identifies its object is how far it stands out, not an absolute cosine. Each text is also
    scored by its head phrase ("a toy sitting on the bed" -> "toy"), the words before the first
    preposition or verb of relation, and an object keeps the better of the two.

The constants are chosen on the calibration half of benchmarks/data/queries (see
benchmarks/query_calibration.py and docs/encoders.md), never on its test half.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

RULES = ("paper", "relative")
DEFAULT_RULE = "relative"
CANONICAL_PHRASES = ("object", "things", "stuff", "texture")

_LEADING = {"a", "an", "the", "some", "this", "that", "my", "your", "our", "his", "her", "their", "its", "one"}
# Words that end a head phrase: prepositions, relative pronouns and the usual verbs of position.
_RELATION = {
    "on", "in", "at", "by", "near", "next", "under", "beneath", "below", "above", "over", "beside", "behind",
    "between", "with", "without", "for", "from", "to", "into", "onto", "inside", "outside", "around", "against",
    "along", "across", "that", "which", "who", "where", "is", "are", "sitting", "lying", "standing", "hanging",
    "placed", "kept", "used", "made", "holding", "leaning", "resting", "sits", "lies", "stands", "hangs",
}  # fmt: skip
_VAGUE = {
    "something",
    "somewhere",
    "anything",
    "thing",
    "stuff",
    "place",
    "what",
    "where",
    "which",
    "who",
    "how",
    "i",
    "you",
    "we",
}


def head_phrase(text: str) -> str | None:
    """The head noun phrase of a query, or None when it is the whole text or there is none.

    The words after leading determiners up to the first relation word (a preposition, a relative
    pronoun or a verb of position): "a toy sitting on the bed" -> "toy", "the mug on the left" ->
    "mug". "of" does not end the phrase ("cup of tea" names tea). A phrase that is only a vague
    word ("something to cut bread with") gives None.

    Parameters
    ----------
    text : str
        The query.

    Returns
    -------
    str or None
        The head phrase, lower case, when it differs from the whole text and names something.
    """
    words = re.findall(r"[\w'-]+", text.lower())
    while words and words[0] in _LEADING:
        words = words[1:]
    head = []
    for w in words:
        if w in _RELATION:
            break
        head.append(w)
    if not head or head[0] in _VAGUE or len(head) == len(words):
        return None
    return " ".join(head)


@dataclass(frozen=True)
class RelativeRule:
    """The constants of the ``"relative"`` rule (cosines, for one encoder).

    Attributes
    ----------
    eta : float
        Noun-level threshold: an object whose score passes it matches (the paper's Eq. (6)).
    floor : float
        The least score of a best object that matches by standing out.
    runner_up_margin : float
        How far the best object must stand above the second-best one.
    canonical_margin : float
        How far it must stand above the text's best cosine with the canonical phrases.
    """

    eta: float
    floor: float
    runner_up_margin: float
    canonical_margin: float


# Chosen on the calibration half of benchmarks/data/queries (benchmarks/query_calibration.py).
CALIBRATED = {"all-MiniLM-L6-v2": RelativeRule(eta=0.8, floor=0.4, runner_up_margin=0.13, canonical_margin=0.25)}


def relative_constants(encoder) -> RelativeRule:
    """The relative rule's constants for an encoder.

    Parameters
    ----------
    encoder : TextEncoder
        The encoder (its `name` and `default_threshold` are read).

    Returns
    -------
    RelativeRule
        The calibrated constants of the encoder when `CALIBRATED` has them, else MiniLM's margins
        and floor with the encoder's own `default_threshold` as eta (uncalibrated: measure them
        with benchmarks/query_calibration.py for another encoder).
    """
    if encoder.name in CALIBRATED:
        return CALIBRATED[encoder.name]
    base = CALIBRATED["all-MiniLM-L6-v2"]
    return RelativeRule(float(encoder.default_threshold), base.floor, base.runner_up_margin, base.canonical_margin)


def decide(rule: str, scores: np.ndarray, canonical: float, eta: float, constants: RelativeRule | None):
    """The matched objects of one text and each object's margin to the rule's bar.

    Parameters
    ----------
    rule : {"paper", "relative"}
        The rule.
    scores : (O,) float32
        Each object's score; -inf for an object without nouns.
    canonical : float
        The text's best cosine with the canonical phrases (used by "relative").
    eta : float
        The paper's threshold (used by "paper").
    constants : RelativeRule or None
        The relative rule's constants (required for "relative").

    Returns
    -------
    matched : (O,) bool
        I_m.
    margins : (O,) float32
        Per object how far its score is above the bar it had to pass (negative: below it). For
        "paper" s_i - eta; for "relative" the larger of s_i - eta and, for the best object, the
        smallest slack of the floor, runner-up and canonical tests (for the others, their distance
        below the best object's score, as they could match only by passing eta).
    """
    scores = np.asarray(scores, np.float32)
    valid = np.isfinite(scores)
    margins = np.full(scores.shape, -np.inf, np.float32)
    if rule == "paper":
        margins[valid] = scores[valid] - eta
        return valid & (scores > eta), margins
    c = constants
    margins[valid] = scores[valid] - c.eta
    if valid.any():
        order = np.argsort(-np.where(valid, scores, -np.inf), kind="stable")
        top = int(order[0])
        second = float(scores[order[1]]) if valid.sum() > 1 else -1.0
        slack = min(
            scores[top] - c.floor,
            scores[top] - second - c.runner_up_margin,
            scores[top] - canonical - c.canonical_margin,
        )
        margins[top] = max(margins[top], slack)
    return valid & (margins > 0), margins
