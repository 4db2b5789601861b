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
    preposition or verb of relation, and an object keeps the better of the two. Three refinements:

    - standing out is judged on a blend of the score and the object's noun centroid (the cosine
      with the mean of its nouns), so an object whose other nouns fit the text too ("warm woollen
      throw": blanket, throw, quilt) wins over one that shares a single noun with it;
    - a landmark, the noun phrase after a preposition of place in a text that names its target
      ("a toy sitting on the bed": "bed"), is not the target: an object the landmark fits better
      than the text is left out of the standing-out test (it may still pass eta);
    - a modifiers check: objects that pass eta only through the head phrase ("the cup that looks
      like a frog" -> "cup", shared by two mugs) are kept only when their full-text score is
      within a small tie of the best such score, so the best of a tie group answers, not all.

The constants are chosen on the calibration half of benchmarks/data/queries (see
benchmarks/query_calibration.py and docs/encoders.md), never on its test half.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace

import numpy as np

RULES = ("paper", "relative")
DEFAULT_RULE = "relative"
CANONICAL_PHRASES = ("object", "things", "stuff", "texture")

_LEADING = {"a", "an", "the", "some", "this", "that", "my", "your", "our", "his", "her", "their", "its", "one"}
# Words that end a head phrase: prepositions, relative pronouns and the usual verbs of position.
_RELATION = set(
    "on in at by near next under beneath below above over beside behind between with without for from to into "
    "onto inside outside around against along across that which who where is are sitting lying standing hanging "
    "placed kept used made holding leaning resting sits lies stands hangs".split()
)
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


_SPATIAL = set(
    "on in at by near next under beneath below above over beside behind between inside outside around against "
    "along across onto into".split()
)
# Words that stand for a landmark already named, or for a side rather than a thing.
_NOT_LANDMARK = {"it", "them", "me", "us", "you", "left", "right", "top", "bottom", "front", "back", "side", "middle"}


def _words(text: str) -> list[str]:
    return re.findall(r"[\w'-]+", text.lower())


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
    words = _words(text)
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


def landmark_phrases(text: str) -> list[str]:
    """The landmarks of a query: noun phrases after a preposition of place, when it names its target.

    "a toy sitting on the bed" -> ["bed"], "the table next to the bed" -> ["bed"], "the picture
    above the sofa in the hall" -> ["sofa", "hall"]. Only a text with a head phrase (its target
    named before the first relation word) has landmarks: in "somewhere to sit at the desk" or
    "where I work on my computer" the preposition belongs to a use, and the thing after it may
    be what is asked for. A phrase ends at the next relation word; determiners are dropped; a
    pronoun or a side ("it", "the left") is no landmark. "with", "of", "for", "to" and "from"
    do not start one: they say what the target has, is for or comes from ("an elephant with a
    long trunk", "the handle from a car door").

    Parameters
    ----------
    text : str
        The query.

    Returns
    -------
    list of str
        The landmark phrases, lower case, in the text's order (empty when there are none).
    """
    if head_phrase(text) is None:
        return []
    phrases, current = [], None
    for w in _words(text):
        if w in _SPATIAL:
            if current:
                phrases.append(current)
            current = []
        elif current is not None:
            if w in _RELATION and not current:
                continue  # "next to", "on top of": the preposition goes on
            if w in _RELATION:
                phrases.append(current)
                current = None
            elif w not in _LEADING:
                current.append(w)
    if current:
        phrases.append(current)
    out = [" ".join(p) for p in phrases]
    return [p for p in out if p not in _NOT_LANDMARK and not (set(p.split()) <= _NOT_LANDMARK | {"of"})]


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
    centroid_weight : float, default 0
        w in the standing-out score (1 - w) s_i + w c_i, c_i the text's cosine with the unit
        mean of object i's nouns (0: the score alone).
    modifier_tie : float, default 0.05
        Of the objects passing eta only through the head phrase, those whose full-text score is
        more than this below the best one's are dropped (the modifiers check).
    """

    eta: float
    floor: float
    runner_up_margin: float
    canonical_margin: float
    centroid_weight: float = 0.0
    modifier_tie: float = 0.05


# Chosen on the calibration half of benchmarks/data/queries (benchmarks/query_calibration.py).
# modifier_tie is not tuned (the calibration half has no two objects sharing a head noun): 0.05 is
# about the cosine spread of one object's paraphrases under MiniLM.
CALIBRATED = {
    "all-MiniLM-L6-v2": RelativeRule(
        eta=0.8, floor=0.4, runner_up_margin=0.1, canonical_margin=0.25, centroid_weight=0.5, modifier_tie=0.05
    )
}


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
    return replace(base, eta=float(encoder.default_threshold))


def decide(
    rule: str,
    scores: np.ndarray,
    canonical: float,
    eta: float,
    constants: RelativeRule | None,
    full: np.ndarray | None = None,
    centroid: np.ndarray | None = None,
    landmark: np.ndarray | None = None,
):
    """The matched objects of one text and each object's margin to the rule's bar.

    Parameters
    ----------
    rule : {"paper", "relative"}
        The rule.
    scores : (O,) float32
        Each object's score (for "relative" the better of the text's and its head phrase's);
        -inf for an object without nouns.
    canonical : float
        The text's best cosine with the canonical phrases (used by "relative").
    eta : float
        The paper's threshold (used by "paper").
    constants : RelativeRule or None
        The relative rule's constants (required for "relative").
    full : (O,) float32, optional
        The full text's scores, when `scores` holds a head phrase's too (the modifiers check).
    centroid : (O,) float32, optional
        The text's cosine with each object's noun centroid (blended in by `centroid_weight`).
    landmark : (O,) float32, optional
        Each object's best score over the text's landmark phrases; an object scoring higher on
        them than in `scores` is a landmark and does not compete in the standing-out test.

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
    if full is not None:
        full = np.asarray(full, np.float32)
        passing = valid & (margins > 0)
        by_head = passing & ~(full > c.eta)
        if by_head.any() and passing.sum() > 1:
            # the modifiers check: among objects named by the head noun alone, the text's
            # modifiers pick the best (ties kept); an exact full-text match always stays
            tied = full >= full[passing].max() - c.modifier_tie
            drop = by_head & ~tied
            margins[drop] = np.minimum(margins[drop], full[drop] - full[passing].max() + c.modifier_tie)
    standing = scores
    if centroid is not None and c.centroid_weight:
        standing = (1.0 - c.centroid_weight) * scores + c.centroid_weight * np.asarray(centroid, np.float32)
    compete = valid.copy()
    if landmark is not None:
        compete &= ~(np.asarray(landmark, np.float32) > scores)
    if compete.any():
        order = np.argsort(-np.where(compete, standing, -np.inf), kind="stable")
        top = int(order[0])
        second = float(standing[order[1]]) if compete.sum() > 1 else -1.0
        slack = min(
            standing[top] - c.floor,
            standing[top] - second - c.runner_up_margin,
            standing[top] - canonical - c.canonical_margin,
        )
        margins[top] = max(margins[top], slack)
    return valid & (margins > 0), margins
