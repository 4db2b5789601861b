"""Open-vocabulary text queries over the extrinsic semantic index.

ExtrinSplat (CVPR 2026), Sec. 3.5: a text is encoded to s and compared with every object's text
features Q_i by cosine similarity, Eq. (5) sim(s, q) = s.q / (|s| |q|); object i matches when
its best noun passes the threshold eta, Eq. (6) I_m = {i : max_{q in Q_i} sim(s, q) > eta}; the
answer is the union of the matched groups, Eq. (7) G_final = U_{i in I_m} G_i.

Eq. (6) with one absolute eta suits single nouns; descriptive phrases and sentences score lower
against every noun. The default rule, ``"relative"`` (`extrinsplat.index.rules`), also takes the
best object when it stands out from the runner-up and from canonical phrases; ``rule="paper"``
is Eq. (6) exactly.

    sel = query(idx, "tea cup", encoder)        # sel.objects, sel.scores, sel.margins, sel.gaussians
    if not sel: print(sel.closest_id, sel.closest_margin)
"""

from __future__ import annotations

import dataclasses
import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from extrinsplat.index import rules
from extrinsplat.index.format import EncoderMismatchError, ExtrinsicIndex
from extrinsplat.semantics.lexicon import holds, same_kind


@dataclass(frozen=True)
class Selection:
    """The answer to one text query.

    Attributes
    ----------
    text : str
        The query text.
    objects : (K,) int64
        The matched object rows I_m (Eq. (6)), best first.
    object_ids : tuple of str, (K,)
        Their object ids.
    scores : (K,) float32
        Each object's score: the cosine of the query and its best noun (Eq. (5)).
    nouns : tuple of str, (K,)
        That best noun of each object.
    gaussians : (G,) int64
        G_final (Eq. (7)): the sorted unique union of the matched objects' Gaussian ids.
    margins : (K,) float32
        How far each matched object's score is above the rule's bar (see `rules.decide`); for a
        ranking (top_k without a threshold) or a best_if_none answer, its margin to the bar, which
        may be negative.
    rule : str
        The rule that decided: "paper", "relative" or "rank" (top_k alone).
    closest : int
        The best-scoring object with nouns (matched or not); -1 when no object has nouns.
    closest_id : str or None
        Its id.
    closest_score : float
        Its score (NaN when none).
    closest_margin : float
        Its margin to the rule's bar (negative when nothing matched: how far it fell short).
    """

    text: str
    objects: np.ndarray
    object_ids: tuple[str, ...]
    scores: np.ndarray
    nouns: tuple[str, ...]
    gaussians: np.ndarray
    margins: np.ndarray | None = None
    rule: str = "paper"
    closest: int = -1
    closest_id: str | None = None
    closest_score: float = float("nan")
    closest_margin: float = float("nan")

    def __len__(self) -> int:
        return len(self.objects)


_EMBEDDINGS32: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _float32(index: ExtrinsicIndex, name: str = "embeddings") -> np.ndarray:
    """An index's float16 embeddings as float32, converted once per index and array.

    `name` is "embeddings" (the nouns') or "gloss_embeddings".
    """
    array = getattr(index, name)
    per_index = _EMBEDDINGS32.setdefault(index, {})
    cached = per_index.get(name)
    if cached is None or cached[0] is not array:
        cached = per_index[name] = (array, array.astype(np.float32))
    return cached[1]


def _row_max(sims: np.ndarray, offsets: np.ndarray, n_objects: int) -> np.ndarray:
    """(T, O) float32: the max over each object's columns of sims (T, M); -inf for none.

    Object o's columns are ``offsets[o]:offsets[o + 1]``.
    """
    has = np.diff(offsets) > 0
    scores = np.full((len(sims), n_objects), -np.inf, np.float32)
    if sims.shape[1]:
        scores[:, has] = np.maximum.reduceat(sims, offsets[:-1][has], axis=1)
    return scores


def object_scores(index: ExtrinsicIndex, query_vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each object's best cosine with each query, max_{q in Q_i} sim(s, q) (Sec. 3.5, Eq. (5)-(6)).

    One (T, D) x (D, M) product serves all queries.

    Parameters
    ----------
    index : ExtrinsicIndex
        The index; its embeddings are unit vectors, so their dot product is the cosine.
    query_vectors : (T, D) array
        Unit embeddings of T query texts, D = index.dim.

    Returns
    -------
    scores : (T, O) float32
        The best cosine of each query with each object's nouns; -inf for an object without nouns.
    best : (T, O) int64
        The row (into index.embeddings) of that best noun, the first one on ties; -1 for an object
        without nouns.
    """
    sims = query_vectors.astype(np.float32) @ _float32(index).T  # (T, M)
    counts = np.diff(index.noun_offsets)
    has = counts > 0
    scores = _row_max(sims, index.noun_offsets, len(index))
    best = np.full((len(query_vectors), len(index)), -1, np.int64)
    if sims.shape[1]:
        starts = index.noun_offsets[:-1][has]
        owner = np.repeat(np.arange(len(index)), counts)
        # the best noun's row: the first noun of the object reaching its max
        is_max = sims == scores[:, owner]
        rows = np.where(is_max, np.arange(sims.shape[1]), sims.shape[1])
        best[:, has] = np.minimum.reduceat(rows, starts, axis=1)
    return scores, best


def gloss_scores(index: ExtrinsicIndex, query_vectors: np.ndarray) -> np.ndarray:
    """Each object's best cosine between each query and its nouns' dictionary definitions.

    Parameters
    ----------
    index : ExtrinsicIndex
        The index; its gloss embeddings (`ExtrinsicIndex.gloss_embeddings`) are unit vectors.
    query_vectors : (T, D) array
        Unit embeddings of T query texts.

    Returns
    -------
    (T, O) float32
        The best cosine of each query with each object's glosses; -inf for an object without any.
    """
    sims = query_vectors.astype(np.float32) @ _float32(index, "gloss_embeddings").T  # (T, M_g)
    return _row_max(sims, index.gloss_offsets, len(index))


def query(
    index: ExtrinsicIndex,
    text: str | Sequence[str],
    encoder,
    threshold: float | None = None,
    top_k: int | None = None,
    best_if_none: bool = False,
    rule: str | None = None,
) -> Selection | list[Selection]:
    """Select the objects a text names (ExtrinSplat, CVPR 2026, Sec. 3.5, Eq. (5)-(7)).

    Each object scores its best noun's cosine with the text (Eq. (5)); the rule decides which
    objects match (I_m); the selection's Gaussians are the union of the matched groups G_i
    (Eq. (7)). Rule "paper": score > eta (Eq. (6)). Rule "relative" (the default): the paper's test
    at the encoder's calibrated eta, or the best object alone when it stands out from the
    runner-up object and from canonical phrases; the text's head phrase ("a toy sitting on the
    bed" -> "toy") is scored too and each object keeps the better score; of several objects
    passing eta, those well below the best one are dropped unless nested with it (sibling
    suppression); bare nouns and use queries ("something to drive nails with") have their own
    bars (`extrinsplat.index.rules`).

    Parameters
    ----------
    index : ExtrinsicIndex
        The index to search.
    text : str or sequence of str
        One query text, or several (encoded together, one matrix product for all).
    encoder : TextEncoder
        The encoder the index was built with (same name and dim).
    threshold : float, optional
        eta, a cosine in [-1, 1], of the paper's rule: giving it selects rule "paper" unless
        `rule` says otherwise (with rule="relative" it replaces the rule's noun-level eta).
        None: the encoder's default_threshold, unless `top_k` alone is given (ranking mode: the
        `top_k` best whatever their score).
    top_k : int, optional
        Keep at most the k best matches.
    best_if_none : bool, default False
        When nothing matches, answer the single best object instead of nothing.
    rule : {"relative", "paper"}, optional
        The match rule. None: "paper" when `threshold` or `top_k` is given, else "relative".

    Returns
    -------
    Selection or list of Selection
        One Selection for a str, a list of them (in the texts' order) for a sequence.

    Raises
    ------
    EncoderMismatchError
        When `encoder` is not the one the index was built with.
    ValueError
        When `top_k` is not a positive integer, `threshold` is not a cosine or `rule` is unknown.
    """
    if encoder.name != index.encoder_name or encoder.dim != index.dim:
        raise EncoderMismatchError(
            f"the index was built with the encoder {index.encoder_name!r} (dim {index.dim}); "
            f"the query encoder is {encoder.name!r} (dim {encoder.dim}): use the same encoder"
        )
    if top_k is not None and (not isinstance(top_k, (int, np.integer)) or top_k < 1):
        raise ValueError(f"top_k must be a positive integer, got {top_k!r}")
    if threshold is not None and not -1.0 <= float(threshold) <= 1.0:  # a cosine; NaN fails too
        raise ValueError(f"threshold must be a cosine in [-1, 1], got {threshold}")
    single = isinstance(text, str)
    texts = [text] if single else list(text)
    if rule is not None and rule not in rules.RULES:
        raise ValueError(f"rule must be one of {rules.RULES}, got {rule!r}")
    if rule is None:
        rule = "paper" if threshold is not None or top_k is not None else rules.DEFAULT_RULE
    if rule == "paper" and threshold is None and top_k is not None:
        eta = None  # ranking mode
    else:
        eta = float(encoder.default_threshold if threshold is None else threshold)
    constants = rules.relative_constants(encoder) if rule == "relative" else None
    if constants is not None and threshold is not None:
        constants = dataclasses.replace(constants, eta=eta)
    extras = [None] * len(texts)
    if rule == "relative":
        noun_tie = constants.modifier_tie if constants.head_noun else None
        scores, best, canon, extras = _relative_scores(index, texts, encoder, noun_tie, constants.patient_bar)
    else:
        scores, best = object_scores(index, np.asarray(encoder.encode(texts), np.float32))
        canon = np.zeros(len(texts), np.float32)
    flat_nouns = [n for ns in index.nouns for n in ns]
    answers = [
        _select(index, t, s, b, c, rule, eta, constants, top_k, best_if_none, flat_nouns, x)
        for t, s, b, c, x in zip(texts, scores, best, canon, extras)
    ]
    return answers[0] if single else answers


def _relative_scores(
    index: ExtrinsicIndex, texts: list[str], encoder, noun_tie: float | None = None, patient_bar: float | None = None
):
    """The relative rule's inputs for T texts, from one encoder call over the texts and their phrases.

    Returns (scores, best, canonical, extras): each object's better score of the text and its
    head phrase (T, O) with that noun's row (with `noun_tie`, a phrase without one has its head
    noun, `rules.head_noun`, which lifts only the objects within `noun_tie` of the best full-text
    score), the texts' best canonical cosine (T,), and per text
    the (full, centroid, landmark, kind, gloss) inputs of `rules.decide` (landmark None without
    landmarks, kind `rules.query_kind`, gloss the text's `gloss_scores`). With `patient_bar`, a use
    query's patient phrases (`rules.patient_phrases`) join its landmark rows (`_patient_marks`).
    """
    if not texts:
        z = np.zeros((0, len(index)), np.float32)
        return z, z.astype(np.int64), np.zeros(0, np.float32), []
    heads = [rules.head_phrase(t) for t in texts]
    by_noun = [False] * len(texts)
    if noun_tie is not None:
        for i, t in enumerate(texts):
            if heads[i] is None:
                heads[i] = rules.head_noun(t)
                by_noun[i] = heads[i] is not None
    marks = [rules.landmark_phrases(t) for t in texts]
    patients = [rules.patient_phrases(t) if patient_bar is not None else [] for t in texts]
    batch = list(texts)
    head_row, mark_rows, patient_rows = [], [], []
    for h, ms, ps in zip(heads, marks, patients):
        head_row.append(len(batch) if h is not None else -1)
        batch += [h] if h is not None else []
        mark_rows.append(range(len(batch), len(batch) + len(ms)))
        batch += ms
        patient_rows.append(range(len(batch), len(batch) + len(ps)))
        batch += ps
    vectors = np.asarray(encoder.encode(batch), np.float32)
    all_scores, all_best = object_scores(index, vectors)
    canonical = (vectors @ canonical_vectors(encoder).T).max(axis=1)  # (len(batch),)
    centroids = vectors[: len(texts)] @ noun_centroids(index).T  # (T, O)
    glossed = gloss_scores(index, vectors[: len(texts)])  # (T, O)
    scores, best = all_scores[: len(texts)].copy(), all_best[: len(texts)].copy()
    canon = canonical[: len(texts)].copy()
    extras = []
    for i in range(len(texts)):
        full = all_scores[i]
        j = head_row[i]
        if j >= 0:
            better = all_scores[j] > scores[i]  # each object keeps its better score: the text's or its head's
            if by_noun[i]:
                # a head noun ("book", "toy") names many things: it lifts only what the whole text fits best
                better &= full >= np.max(full[np.isfinite(full)], initial=-np.inf) - noun_tie
            scores[i] = np.where(better, all_scores[j], scores[i])
            best[i] = np.where(better, all_best[j], best[i])
            canon[i] = max(canon[i], canonical[j])
        rows = [all_scores[list(mark_rows[i])]]
        if len(patient_rows[i]):
            rows.append(_patient_marks(index, patients[i], all_scores[list(patient_rows[i])], patient_bar))
        landmark = np.concatenate(rows) if sum(len(r) for r in rows) else None  # (P, O)
        extras.append((full, centroids[i], landmark, rules.query_kind(texts[i]), glossed[i]))
    return scores, best, canon, extras


def _patient_marks(index: ExtrinsicIndex, phrases: list[str], scores: np.ndarray, bar: float) -> np.ndarray:
    """A use query's patient phrases as landmark rows (P, O).

    Only the objects a phrase names (a noun scoring at least `bar`) that are not holders of the
    thing (`lexicon.holds`) keep their score; -inf elsewhere.
    """
    marks = np.where(scores >= bar, scores, -np.inf).astype(np.float32)
    for p, o in zip(*np.nonzero(np.isfinite(marks))):
        if holds(index.nouns[o], phrases[p]):
            marks[p, o] = -np.inf
    return marks


_CENTROIDS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def noun_centroids(index: ExtrinsicIndex) -> np.ndarray:
    """Each object's noun centroid: the unit mean of its noun embeddings, computed once per index.

    Parameters
    ----------
    index : ExtrinsicIndex
        The index.

    Returns
    -------
    (O, D) float32
        Unit rows (read-only, shared between calls); a zero row for an object without nouns.
    """
    cached = _CENTROIDS.get(index)
    if cached is None or cached[0] is not index.embeddings:
        emb = _float32(index)
        counts = np.diff(index.noun_offsets)
        sums = np.zeros((len(index), index.dim), np.float32)
        if emb.shape[0]:
            has = counts > 0
            sums[has] = np.add.reduceat(emb, index.noun_offsets[:-1][has], axis=0)
        norms = np.linalg.norm(sums, axis=1, keepdims=True)
        centroids = np.divide(sums, norms, out=np.zeros_like(sums), where=norms > 0)
        centroids.setflags(write=False)
        cached = (index.embeddings, centroids)
        _CENTROIDS[index] = cached
    return cached[1]


_CANONICAL: dict[tuple[str, int], np.ndarray] = {}


def canonical_vectors(encoder) -> np.ndarray:
    """The encoder's embeddings of `rules.CANONICAL_PHRASES`, computed once per encoder name and width.

    Parameters
    ----------
    encoder : TextEncoder
        The encoder.

    Returns
    -------
    (C, D) float32
        Unit rows, one per canonical phrase (read-only, shared between calls).
    """
    key = (encoder.name, int(encoder.dim))
    if key not in _CANONICAL:
        vectors = np.asarray(encoder.encode(list(rules.CANONICAL_PHRASES)), np.float32)
        vectors.setflags(write=False)
        _CANONICAL[key] = vectors
    return _CANONICAL[key]


def _nested(index: ExtrinsicIndex, scores: np.ndarray, constants) -> np.ndarray | None:
    """Which objects sibling suppression would drop share most Gaussians with the best passing one.

    An object is nested with the best object passing eta when at least half of the smaller of the
    two groups lies in the other (a part and its whole, from two granularities of one build). Only
    the objects below the sibling bar are checked (every other passing one when the rule also
    compares them by noun centroid, `centroid_sibling_tie`); None when there are none.
    """
    bar = rules.sibling_bar(scores, constants)
    if bar is None:
        return None
    valid = np.isfinite(scores)
    passing = np.flatnonzero(valid)[scores[valid] - constants.eta > 0]
    best = passing[np.argmax(scores[passing])]
    below = passing[scores[passing] < bar] if constants.centroid_sibling_tie is None else passing[passing != best]
    if not len(below):
        return None
    return _nested_with(index, best, below)


def _nested_with(index: ExtrinsicIndex, best: int, others) -> np.ndarray:
    """(O,) bool: which of `others` share at least half of the smaller group with object `best`."""
    nested = np.zeros(len(index), bool)
    g_best = index.gaussians(best)
    in_best = np.zeros(index.n_gaussians, bool)
    in_best[g_best] = True
    for o in others:
        g = index.gaussians(o)
        shared = int(in_best[g].sum())
        nested[o] = shared > 0 and shared >= 0.5 * min(len(g), len(g_best))
    return nested


def _select(
    index, text, scores, best, canonical, rule, eta, constants, top_k, best_if_none, flat_nouns, extra=None
) -> Selection:
    """One text's Selection from its (O,) scores and best-noun rows: I_m (Eq. (6)), G_final (Eq. (7)).

    `extra`: the relative rule's (full, centroid, landmark, kind, gloss) inputs of `rules.decide`, or None.
    """
    valid = np.isfinite(scores)
    if eta is None:  # ranking mode: every object with nouns, best first
        passing, margins, rule = valid, np.where(valid, 0.0, -np.inf).astype(np.float32), "rank"
    else:
        full, centroid, landmark, kind, gloss = extra if extra is not None else (None, None, None, "phrase", None)
        nested = _nested(index, scores, constants) if rule == "relative" else None
        args = (rule, scores, canonical, eta, constants, full, centroid, landmark, kind, nested, gloss)
        vectors = noun_centroids(index) if rule == "relative" and constants.twin_cosine is not None else None
        passing, margins = rules.decide(*args, object_vectors=vectors)
        checks = rule == "relative" and (constants.kind_check or constants.compound_check)
        if checks and kind == "noun" and passing.any():
            # the kind check lowers only the objects it vetoes, so only those passing are looked up;
            # a part or whole of a kept object stays with it, as under sibling suppression
            other_kind = np.zeros(len(scores), bool)
            for o in np.flatnonzero(passing):
                other_kind[o] = (constants.kind_check and same_kind(text, index.nouns[o]) is False) or (
                    constants.compound_check and rules.other_compound(text, index.nouns[o], flat_nouns[best[o]])
                )
            kept = np.flatnonzero(passing & ~other_kind)
            if other_kind.any() and len(kept):
                top = kept[np.argmax(scores[kept])]
                other_kind &= ~_nested_with(index, int(top), np.flatnonzero(other_kind))
            if other_kind.any():
                passing, margins = rules.decide(*args, other_kind, object_vectors=vectors)
    closest = -1
    if valid.any():
        closest = int(np.flatnonzero(valid)[np.argmax(scores[valid])])  # the first on ties
    if not passing.any() and best_if_none and closest >= 0:
        passing = np.zeros_like(valid)
        passing[closest] = True
    objects = np.flatnonzero(passing)
    objects = objects[np.lexsort((objects, -scores[objects]))]  # best first, ties by row
    if top_k is not None:
        objects = objects[:top_k]
    parts = [index.gaussians(o) for o in objects]
    union = np.unique(np.concatenate(parts)) if parts else np.zeros(0, np.int64)
    return Selection(
        text=text,
        objects=objects.astype(np.int64),
        object_ids=tuple(index.object_ids[o] for o in objects),
        scores=scores[objects].astype(np.float32),
        nouns=tuple(flat_nouns[best[o]] for o in objects),
        gaussians=union.astype(np.int64),
        margins=margins[objects].astype(np.float32),
        rule=rule,
        closest=closest,
        closest_id=index.object_ids[closest] if closest >= 0 else None,
        closest_score=float(scores[closest]) if closest >= 0 else float("nan"),
        closest_margin=float(margins[closest]) if closest >= 0 else float("nan"),
    )
