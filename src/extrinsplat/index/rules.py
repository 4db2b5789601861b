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

    Five more, the last four by the kind of text (`query_kind`):

    - sibling suppression: of the objects passing eta, those more than `sibling_tie` below the
      best of them are dropped, so a noun that one object has exactly and its siblings only
      nearly ("toilet": toilet, and toiletries; "toy car": the toy car, and every toy) names the
      first alone, while objects sharing the noun itself (two objects both "chair") stay, and so
      do the best object's parts and the whole it is a part of (`nested`: "mug handle" gives the
      handle and the mug, which hold the same Gaussians);
    - a bare noun ("hair dryer", "a rowing machine": at most two content words, no relation word)
      names a thing, and the nouns a VLM gives a thing hold its name or a near synonym, so such
      a text matches by standing out only when its best noun also scores `noun_floor`: a close
      neighbour (a rowing machine's treadmill) is not the thing;
    - nor does a bare noun match an object that WordNet says is another kind of thing
      (`kind_check`, `semantics.lexicon.same_kind`: "an ironing board" is no iron);
    - a use query, a text whose subject is a vague word and that names no object ("something to
      drive nails with", "where I wash my hands"), scores low against every noun; it answers its
      best object alone, with its own floor and margins (`use_floor`, `use_margin`,
      `use_canonical_margin`, `use_spread_factor`);
    - in a use query, an object whose nouns' dictionary definitions fit the text better than its
      nouns do is lifted (`gloss_weight`: the stapler's "inserts staples into sheets of paper in
      order to fasten them together" for "something to fasten sheets of paper together").

    Six switches of structure, each chosen on or off by the calibration:

    - a phrase's head noun (`head_noun`): a descriptive phrase without a head phrase is also
      scored by its last word ("thick red hardcover book" -> "book"), for the objects the whole
      text fits best;

    - landmarks named by their best object (`landmark_tie`): "the full pint next to the wine
      glass" leaves out the wine glass as its landmark, not the beer mug whose "glass" fits the
      landmark too;
    - siblings compared by noun centroid (`centroid_sibling_tie`): of the objects passing eta by
      a shared noun ("glass": a wine glass and a beer mug), those whose other nouns fit the text
      clearly worse are dropped;
    - twins (`twin_cosine`): objects with (nearly) the same nouns, two identical chairs, are not
      each other's runner-up, and answer together when the text cannot tell them apart;
    - the compound check (`compound_check`, `other_compound`): a bare compound ("a floor lamp")
      matched through its head noun alone does not answer an object that names another kind of
      that head ("desk lamp") and has none of its modifiers;
    - a use query's patients (`patient_bar`, `patient_phrases`): the thing the use acts on ("the
      plants" of "something to water the plants with") is a landmark where it names an object,
      unless that object's nouns name it as a holder of the thing ("pen holder" for "my pens").

    The runner-up margin adapts to the field of scores: the best object must stand at least
    max(margin, spread_factor x spread) above the runner-up, spread the standard deviation of the
    other objects' standing-out scores, so a lead counts where the others score alike and not
    where they are spread out so widely that the runner-up's place is chance.

The constants are chosen on the calibration material of benchmarks/data/queries (calibration.json
and calibration2.json; see benchmarks/query_calibration.py and docs/encoders.md), never on the
test or holdout halves.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace

import numpy as np

from extrinsplat.semantics.lexicon import is_thing

RULES = ("paper", "relative")
DEFAULT_RULE = "relative"
CANONICAL_PHRASES = ("object", "things", "stuff", "texture")

_LEADING = {"a", "an", "the", "some", "this", "that", "my", "your", "our", "his", "her", "their", "its", "one"}
# Words that end a head phrase: prepositions, relative pronouns and the usual verbs of position.
_RELATION = set(
    "on in at by near next under beneath below above over beside behind between with without for from to into "
    "onto inside outside around against along across nearest closest that which who where is are sitting lying "
    "standing hanging "
    "placed kept used made holding leaning resting sits lies stands hangs".split()
)
_VAGUE = {
    "something",
    "things",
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
    "along across onto into nearest closest".split()
)
# Words that stand for a landmark already named, or for a side rather than a thing.
_NOT_LANDMARK = {"it", "them", "me", "us", "you", "left", "right", "top", "bottom", "front", "back", "side", "middle"}


def _words(text: str) -> list[str]:
    return re.findall(r"[\w'-]+", text.lower())


def _stripped(text: str) -> list[str]:
    """The text's words after its leading determiners ("the", "a", "my", ...)."""
    words = _words(text)
    while words and words[0] in _LEADING:
        words = words[1:]
    return words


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
    words = _stripped(text)
    head = []
    for w in words:
        if w in _RELATION:
            break
        head.append(w)
    if not head or head[0] in _VAGUE or len(head) == len(words):
        return None
    return " ".join(head)


def head_noun(text: str) -> str | None:
    """The last word of a descriptive phrase, its head noun in English: "yellow paperback novel" -> "novel".

    Only for a phrase (`query_kind`) with no relation word, no "of" and no head phrase of its
    own: "a toy sitting on the bed" has "toy" already, "box of plasters" names the plasters,
    and a bare noun is scored whole.

    Parameters
    ----------
    text : str
        The query.

    Returns
    -------
    str or None
        The head noun, lower case, or None.
    """
    words = _stripped(text)
    if query_kind(text) != "phrase" or head_phrase(text) is not None or not words or words[0] in _VAGUE:
        return None
    if "of" in words or any(w in _RELATION for w in words):
        return None
    return words[-1]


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


# Words after which a use query's verb comes: a subject, the infinitive's "to", a conjunction or
# a relative pronoun ("something to cut bread with", "where I keep my pens", "what holds it").
_SUBJECTS = {"i", "we", "you", "they", "he", "she", "someone", "people", "kids", "children"}
_BEFORE_VERB = _SUBJECTS | {"to", "that", "which", "who"}
_CONJUNCTIONS = {"and", "or", "while", "whilst", "when", "before", "after", "during", "so", "because", "if", "then"}
_CONJUNCTIONS |= {"until", "without"}
_PARTICLES = {"down", "up", "out", "away", "off", "back", "around", "over"}
# A light verb and its object name an activity, not a thing acted on ("take a bath", "make a snack").
_LIGHT_VERBS = {"take", "have", "make", "get", "do", "give"}
_NOT_PATIENT = _LEADING | {"me", "us", "him", "them", "it", "myself", "yourself", "ourselves"}
_NOT_PATIENT |= {"can", "could", "would", "will", "do", "does", "'d"}


def patient_phrases(text: str) -> list[str]:
    """The things a use query acts on: "something to water the plants with" -> ["plants"].

    The noun phrases after a use query's verbs (`query_kind` "use"), and its passive subject
    ("where the bedtime stories are kept" -> ["bedtime stories"]): what the asked-for thing is
    used on, which the scene may hold as an object of its own (the plants beside the watering
    can). A verb is the word after a subject ("I", "we"), the infinitive's "to", a conjunction or
    a relative pronoun; a phrase ends at a relation word, a conjunction or "of"; determiners,
    pronouns and particles ("down", "up") are dropped, and so are trailing words that WordNet
    does not hold as physical things ("the baby crying" -> "baby"). A light verb's object ("take a
    bath") is an activity, not a thing, and "where is the ..." names its target.

    Parameters
    ----------
    text : str
        The query.

    Returns
    -------
    list of str
        The phrases, lower case, in the text's order (empty for a text that is no use query).
    """
    if query_kind(text) != "use":
        return []
    words = _stripped(text)
    i = 0
    while i < len(words) and words[i] in _VAGUE and words[i] not in _SUBJECTS:
        i += 1
    if i < len(words) and words[i] in ("is", "are", "'s"):
        return []
    phrases, current = [], []
    verb_next = light = skipping = False

    def close():
        if current:
            phrases.append(list(current))
        current.clear()

    for w in words[i:]:
        if w in _BEFORE_VERB or w in _CONJUNCTIONS:
            close()
            verb_next, skipping = True, False
        elif verb_next and w not in _NOT_PATIENT:
            verb_next, light = False, w in _LIGHT_VERBS  # the verb ("before the film": no verb)
        elif skipping or (light and w not in _NOT_PATIENT):
            light, skipping = False, not (w in _RELATION or w == "of")
        elif w in _RELATION or w == "of":
            close()
        elif w in _NOT_PATIENT:
            verb_next = False
            close()
        elif w not in _PARTICLES:
            current.append(w)
    close()
    out = []
    for p in phrases:
        while p and not is_thing(p[-1]):
            p = p[:-1]
        if p and " ".join(p) not in _NOT_LANDMARK:
            out.append(" ".join(p))
    return out


QUERY_KINDS = ("noun", "phrase", "use")
# A bare noun has at most this many content words ("hair dryer", "a loaf of bread").
NOUN_WORDS = 2


def query_kind(text: str) -> str:
    """What kind of text a query is, for the relative rule: a bare noun, a use query or a phrase.

    ``"use"``: its subject is a vague word and it names no object before a relation word
    ("something to drive nails with", "where I wash my hands", "the thing that wakes me up").
    ``"noun"``: no relation word and at most `NOUN_WORDS` content words after the determiners
    ("hair dryer", "a loaf of bread", "door"). ``"phrase"``: anything else ("brown paper sack",
    "a toy sitting on the bed", "a box to keep my tools in").

    Parameters
    ----------
    text : str
        The query.

    Returns
    -------
    str
        One of `QUERY_KINDS`.
    """
    words = _stripped(text)
    if not words:
        return "phrase"
    if words[0] in _VAGUE and head_phrase(text) is None:
        return "use"
    content = [w for w in words if w != "of"]
    if len(content) <= NOUN_WORDS and not any(w in _RELATION for w in words):
        return "noun"
    return "phrase"


def other_compound(text: str, nouns, matched: str | None = None) -> bool:
    """Whether a bare compound noun names another kind of thing than an object's nouns do.

    "floor lamp" against ("desk lamp", "lamp", "light"): the object is a lamp of another kind, a
    desk lamp, and none of its nouns holds "floor". A compound is a bare noun (`query_kind`) of two
    content words or more, its head the last; an object names another kind when one of its nouns
    is a compound with that head and no noun holds one of the text's modifiers ("red cup" may be
    a "red mug", "beer glass" a "beer mug"; "chair" alone names no kind).

    Parameters
    ----------
    text : str
        The query.
    nouns : sequence of str
        One object's nouns.
    matched : str, optional
        The object's noun that fits the text best: when given, only a text matched through its
        head alone ("lamp" for "floor lamp") can name another kind.

    Returns
    -------
    bool
        True when the text is a compound and the object names another kind of its head.
    """
    words = _stripped(text)
    if query_kind(text) != "noun" or len(words) < 2 or "of" in words:
        return False
    head, modifiers = words[-1], set(words[:-1])
    if matched is not None and _words(matched) != [head]:
        return False
    other = False
    for noun in nouns:
        have = _words(noun)
        if modifiers & set(have):
            return False  # the object shares the modifier ("red cup": a "red mug")
        if len(have) >= 2 and have[-1] == head:
            other = True
    return other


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
    sibling_tie : float, default 2
        Of the objects passing eta, those more than this below the best one's score are dropped
        (sibling suppression; 2, a cosine range, keeps every one).
    noun_floor : float, default -1
        The least score (best noun) of an object matching a bare noun by standing out.
    spread_factor : float, default 0
        The runner-up margin is at least this times the spread (standard deviation) of the
        other competing objects' standing-out scores.
    use_floor, use_margin, use_canonical_margin, use_spread_factor : float or None
        The floor, runner-up margin, canonical margin and spread factor of a use query (None:
        the phrase ones).
    gloss_weight : float, default 0
        v in a use query's standing-out score t_i + v max(g_i - t_i, 0), t_i the blend above and
        g_i the text's best cosine with object i's glosses, the dictionary definitions of its
        nouns: a definition that fits the text better than the nouns do lifts the object, one
        that fits worse does not lower it (an object without glosses keeps t_i; 0: the glosses
        are not read).
    kind_check : bool, default False
        Whether a bare noun may match only objects that WordNet does not call another kind
        (`semantics.lexicon.same_kind`).
    centroid_sibling_tie : float or None, default None
        Of the objects passing eta, those whose standing-out score (the blend with the noun
        centroid) is more than this below the best passing one's are dropped, unless nested with
        it: a shared noun is not enough when the object's other nouns fit the text worse ("the
        glass with a long stem": the wine glass, not the beer mug that is also "glass"). None:
        not applied.
    landmark_tie : float or None, default None
        A landmark phrase names the object it fits best: only objects within this of the
        phrase's best object score on it count as landmarks (None: every object the phrase
        fits better than the text).
    compound_check : bool, default False
        Whether a bare compound noun ("floor lamp") may not match an object that names another
        kind of its head ("desk lamp") and none with its modifier (`other_compound`).
    patient_bar : float or None, default None
        A use query's patient phrases (`patient_phrases`: "the plants" of "something to water
        the plants with") are landmarks where they score at least this on an object's noun: the
        object they name (the plant) is what the use acts on, not what is asked for, and does not
        compete in the standing-out test, unless its nouns name it as a holder of the thing
        (`semantics.lexicon.holds`: the pen holder's "pen holder" for "my pens"). None: off.
    head_noun : bool, default False
        Whether a descriptive phrase without a head phrase is also scored by its last word
        (`head_noun`: "thick red hardcover book" -> "book"), as a head phrase is, for the objects
        whose full-text score is within `modifier_tie` of the best one's: a head noun alone
        ("toy") would name every toy.
    twin_cosine : float or None, default None
        Objects whose noun centroids have at least this cosine with the best object's are its
        twins (two identical chairs): they do not count as its runner-up, and match with it
        when it stands out and they stand within the runner-up margin of it (None: no twins).
    """

    eta: float
    floor: float
    runner_up_margin: float
    canonical_margin: float
    centroid_weight: float = 0.0
    modifier_tie: float = 0.05
    sibling_tie: float = 2.0
    noun_floor: float = -1.0
    spread_factor: float = 0.0
    use_floor: float | None = None
    use_margin: float | None = None
    use_canonical_margin: float | None = None
    use_spread_factor: float | None = None
    gloss_weight: float = 0.0
    kind_check: bool = False
    centroid_sibling_tie: float | None = None
    landmark_tie: float | None = None
    twin_cosine: float | None = None
    compound_check: bool = False
    head_noun: bool = False
    patient_bar: float | None = None

    def bars(self, kind: str) -> tuple[float, float, float, float]:
        """The (floor, runner-up margin, canonical margin, spread factor) of a query kind.

        Parameters
        ----------
        kind : {"noun", "phrase", "use"}
            The query's kind (`query_kind`).

        Returns
        -------
        tuple of float
            The use query's own constants where set, else the phrase ones.
        """
        bars = (self.floor, self.runner_up_margin, self.canonical_margin, self.spread_factor)
        if kind != "use":
            return bars
        own = (self.use_floor, self.use_margin, self.use_canonical_margin, self.use_spread_factor)
        return tuple(b if u is None else u for b, u in zip(bars, own))


# Chosen on the calibration material (calibration.json, calibration2.json and the seen holdouts
# holdout3-5 of benchmarks/data/queries) by `python benchmarks/query_calibration.py --grid`, in the
# middle of the plateau of equal points where there is one: sibling_tie 0.05-0.15,
# use_canonical_margin 0-0.1 and landmark_tie 0.02-0.05 score alike. modifier_tie is not tuned
# (0.05, the cosine spread of one object's paraphrases under MiniLM). gloss_weight 1.8 sits
# between 1.5 (one descriptive or sentence query fewer in 497, fewer wrong answers) and 2.0 (two
# fewer); every structural switch was chosen on: kind_check, compound_check, head_noun,
# centroid_sibling_tie 0.03, twin_cosine 0.95 (0.97 scores alike there); patient_bar 0.9 in the
# middle of 0.85-0.95, which score alike (0.8: two more wrong answers).
CALIBRATED = {
    "all-MiniLM-L6-v2": RelativeRule(
        eta=0.8,
        floor=0.45,
        runner_up_margin=0.08,
        canonical_margin=0.15,
        centroid_weight=0.3,
        modifier_tie=0.05,
        sibling_tie=0.1,
        noun_floor=0.68,
        spread_factor=0.0,
        use_floor=0.2,
        use_margin=0.08,
        use_canonical_margin=0.05,
        use_spread_factor=0.8,
        gloss_weight=1.8,
        kind_check=True,
        centroid_sibling_tie=0.03,
        landmark_tie=0.05,
        twin_cosine=0.95,
        compound_check=True,
        head_noun=True,
        patient_bar=0.9,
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


def sibling_bar(scores: np.ndarray, constants: RelativeRule) -> np.float32 | None:
    """The score below which an object passing eta is a sibling of the best one (sibling suppression).

    Parameters
    ----------
    scores : (O,) float32
        Each object's score (NaN: no nouns).
    constants : RelativeRule
        Its `eta` and `sibling_tie`.

    Returns
    -------
    numpy.float32 or None
        The best passing object's score less `sibling_tie`; None when fewer than two objects
        pass eta (nothing to suppress).
    """
    scores = np.asarray(scores, np.float32)
    valid = np.isfinite(scores)
    passing = np.zeros(scores.shape, bool)
    passing[valid] = scores[valid] - constants.eta > 0
    if passing.sum() < 2:
        return None
    return scores[passing].max() - constants.sibling_tie  # in float32, as the scores


def decide(
    rule: str,
    scores: np.ndarray,
    canonical: float,
    eta: float,
    constants: RelativeRule | None,
    full: np.ndarray | None = None,
    centroid: np.ndarray | None = None,
    landmark: np.ndarray | None = None,
    kind: str = "phrase",
    nested: np.ndarray | None = None,
    gloss: np.ndarray | None = None,
    other_kind: np.ndarray | None = None,
    object_vectors: np.ndarray | None = None,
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
    landmark : (O,) or (P, O) float32, optional
        Each object's score on the text's P landmark phrases (one row: their best); an object
        scoring higher on one than in `scores` (and, with `landmark_tie`, within it of that
        phrase's best object) is a landmark and does not compete in the standing-out test.
    kind : {"phrase", "noun", "use"}, default "phrase"
        The text's kind (`query_kind`): a bare noun must also reach `noun_floor` to stand out, a
        use query stands out by its own bars (`RelativeRule.bars`). Used by "relative".
    nested : (O,) bool, optional
        Objects that share most of their Gaussians with the best-scoring object passing eta (a
        part of it, or the whole it is a part of: "mug handle" names the handle, and the mug
        holding it too): exempt from sibling suppression, as they are no siblings.
    gloss : (O,) float32, optional
        The text's best cosine with each object's glosses (-inf: none), blended into the
        standing-out score of a use query by `gloss_weight`.
    other_kind : (O,) bool, optional
        Objects that a bare noun names another kind than (`semantics.lexicon.same_kind` is
        False: "an ironing board" and the iron): for a bare noun their margin is at most 0, by
        eta or by standing out.

    Returns
    -------
    matched : (O,) bool
        I_m.
    margins : (O,) float32
        Per object how far its score is above the bar it had to pass (negative: below it). For
        "paper" s_i - eta; for "relative" the larger of s_i - eta (less what sibling suppression
        or the modifiers check took) and, for the best object, the smallest slack of the floor,
        runner-up and canonical tests (for the others, their distance below the best object's
        score, as they could match only by passing eta).

    Raises
    ------
    ValueError
        When `kind` is not one of `QUERY_KINDS`.
    """
    scores = np.asarray(scores, np.float32)
    valid = np.isfinite(scores)
    margins = np.full(scores.shape, -np.inf, np.float32)
    if rule == "paper":
        margins[valid] = scores[valid] - eta
        return valid & (scores > eta), margins
    if kind not in QUERY_KINDS:
        raise ValueError(f"kind must be one of {QUERY_KINDS}, got {kind!r}")
    c = constants
    margins[valid] = scores[valid] - c.eta
    passing = valid & (margins > 0)
    bar = sibling_bar(scores, c)
    if bar is not None:
        # sibling suppression: a near-word of the best passing noun is not that noun
        siblings = passing if nested is None else passing & ~np.asarray(nested, bool)
        margins[siblings] = np.minimum(margins[siblings], scores[siblings] - bar)
        passing = valid & (margins > 0)
    if full is not None:
        full = np.asarray(full, np.float32)
        by_head = passing & ~(full > c.eta)
        if by_head.any() and passing.sum() > 1:
            # the modifiers check: among objects named by the head noun alone, the text's
            # modifiers pick the best (ties kept); an exact full-text match always stays
            best_full = full[passing].max()
            drop = by_head & ~(full >= best_full - c.modifier_tie)
            margins[drop] = np.minimum(margins[drop], full[drop] - best_full + c.modifier_tie)
    standing = scores
    if centroid is not None and c.centroid_weight:
        standing = (1.0 - c.centroid_weight) * scores + c.centroid_weight * np.asarray(centroid, np.float32)
    if c.centroid_sibling_tie is not None and passing.sum() > 1 and centroid is not None:
        # of the objects sharing a passing noun, the ones whose other nouns fit the text worse go
        best_standing = standing[passing].max()
        siblings = passing if nested is None else passing & ~np.asarray(nested, bool)
        gap = standing - best_standing + c.centroid_sibling_tie
        margins[siblings] = np.minimum(margins[siblings], gap[siblings])
    if gloss is not None and kind == "use" and c.gloss_weight:
        # a use query says what the thing is for, which a dictionary definition says too
        gloss = np.asarray(gloss, np.float32)
        w = c.gloss_weight
        lift = np.where(np.isfinite(gloss), np.maximum(gloss - standing, 0.0), 0.0)
        standing = standing + w * lift
    compete = valid.copy()
    if landmark is not None:
        marks = np.atleast_2d(np.asarray(landmark, np.float32))
        named = marks > scores
        if c.landmark_tie is not None:
            # a landmark phrase names its best object (and those tied with it), not every near fit
            best_fit = np.where(np.isfinite(marks), marks, -np.inf).max(axis=1, keepdims=True)
            named &= marks >= best_fit - c.landmark_tie
        compete &= ~named.any(axis=0)
    n = int(compete.sum())
    if n:
        floor, runner_up, canonical_margin, spread_factor = c.bars(kind)
        ranked = np.where(compete, standing, -np.inf)
        top = int(np.argmax(ranked))
        others = compete & (np.arange(len(scores)) != top)
        twins = np.zeros(len(scores), bool)
        if c.twin_cosine is not None and object_vectors is not None:
            vectors = np.asarray(object_vectors, np.float32)
            twins = others & (vectors @ vectors[top] >= c.twin_cosine)
            others &= ~twins
            n -= int(twins.sum())
        rest = standing[others]
        second = float(rest.max()) if n > 1 else -1.0
        # the margin adapts to the field: sigma of the others' standing-out scores (0 for fewer than 2)
        spread = float(rest.std()) if n > 2 else 0.0
        slack = min(
            standing[top] - floor,
            standing[top] - second - max(runner_up, spread_factor * spread),
            standing[top] - canonical - canonical_margin,
        )
        if kind == "noun":
            slack = min(slack, scores[top] - c.noun_floor)
        margins[top] = max(margins[top], slack)
        if twins.any():
            # a twin answers with the best object when it stands as close to it as a paraphrase
            near = twins & (standing >= standing[top] - runner_up)
            margins[near] = np.maximum(margins[near], slack)
    if other_kind is not None and kind == "noun":
        veto = valid & np.asarray(other_kind, bool)
        margins[veto] = np.minimum(margins[veto], 0.0)
    return valid & (margins > 0), margins
