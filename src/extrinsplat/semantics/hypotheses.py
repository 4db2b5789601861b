"""Hypotheses: a few nouns per object, asked of a VLM about its key views, or read from a file.

The textual hypotheses of ExtrinSplat (CVPR 2026), Sec. 3.4 (semantic distillation; prompt in the
supplementary "Implementation Details"): a VLM names each object group from its key views.

The default prompt follows the paper: n nouns (five), separated by slashes, describing ONLY the
object outlined in green. :func:`parse_nouns` turns real answers into clean lowercase nouns;
:func:`ask_hypotheses` asks for many objects at once (a thread pool; objects are independent)
through an optional on-disk cache, and reports the objects that failed instead of stopping.

A hypotheses file is JSON ``{object id: [noun, ...]}`` (ids as in ObjectGroups.object_ids,
e.g. "L0_12"), one object per line, so that it can be written or edited by hand.
"""

from __future__ import annotations

import json
import logging
import os
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from extrinsplat.io.files import read_bounded, write_atomically
from extrinsplat.semantics.cache import VLMCache, describe_cached
from extrinsplat.semantics.vlm import VLM, Image, VLMError

HYPOTHESES_MAX_BYTES = 64 << 20
"""The largest hypotheses file read, bytes (a scene's nouns take kilobytes; parsing JSON takes many times its size)."""

MAX_NOUNS_PER_OBJECT = 256
"""The most nouns one object may list in a hypotheses file (the paper asks the VLM for five)."""

log = logging.getLogger("extrinsplat.hypotheses")

_NUMBER_WORDS = ["zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten"]

MAX_NOUN_WORDS = 4  # "stainless steel kitchen sink"; longer is a sentence, not a noun
MAX_NOUN_CHARS = 48


def make_prompt(n: int = 5) -> str:
    """The paper's prompt for `n` nouns: slashes between them, ONLY the green-outlined object.

    Parameters
    ----------
    n : int, optional
        Nouns to ask for, 1..`MAX_NOUNS_PER_OBJECT` (the paper asks for five).

    Returns
    -------
    str
        The prompt.

    Raises
    ------
    ValueError
        For n outside 1..`MAX_NOUNS_PER_OBJECT` (more could not be saved).
    """
    if not 1 <= n <= MAX_NOUNS_PER_OBJECT:
        raise ValueError(f"n must be in 1..{MAX_NOUNS_PER_OBJECT}, got {n}")
    count = _NUMBER_WORDS[n] if n < len(_NUMBER_WORDS) else str(n)
    form = "/".join(["noun"] * n)
    return (
        "These images show the same object from different viewpoints; it is outlined in green. "
        f"Describe ONLY the object outlined in green, not its surroundings, with {count} different "
        f"nouns (a noun phrase of one to three words each, most specific first), separated by "
        f"slashes, in this form: {form}. Answer with the {count} nouns only, nothing else."
    )


DEFAULT_PROMPT = make_prompt(5)


class HypothesisError(ValueError):
    """An answer without a usable noun, or a hypotheses file that is not valid."""


# ---------------------------------------------------------------------------------------------
# Parsing answers

_THINK = re.compile(r"<think>.*?(</think>|\Z)", re.S | re.I)  # reasoning models' scratch text
_FENCE = re.compile(r"^\s*(```|~~~)[\w+-]*\s*$")
_LIST_MARKER = re.compile(r"^\s*(?:\(?\d{1,2}[.):]|\(?[a-e][.)]|[-*•·–+>])\s+")
_ITEM_DESCRIPTION = re.compile(r"\s*(?::|\s[-–—]\s).*$")  # "1. cup: a vessel" / "cup - a vessel"
_SEPARATORS = re.compile(r"\s*(?:/|,|;|\||\t|\\|，|、|／|；|｜)\s*")  # full-width ones too
_PARENS = re.compile(r"\([^)]*\)|\[[^\]]*\]")
_EDGE = " \t.!?:;\"'`*_“”‘’«»()[]{}<>#=~"
_LEADING_WORDS = re.compile(r"^(?:and|or|a|an|the)\s+")
_STOP = {
    "noun",
    "nouns",
    "none",
    "n/a",
    "na",
    "unknown",
    "etc",
    "object outlined",
    "green outline",
    "outline",
    "i",
    "sorry",
    "answer",
    "nothing",
    "none of the above",
    "unclear",
    "okay",
    "ok",
    "unsure",
}
# Words of a sentence ("sorry, I can't tell", "not sure", "hope this helps"), not of a noun phrase.
_SENTENCE_WORDS = {
    "i",
    "i'm",
    "im",
    "can't",
    "cannot",
    "not",
    "sorry",
    "unable",
    "is",
    "are",
    "was",
    "it",
    "it's",
    "this",
    "these",
    "that",
    "here",
    "see",
    "seems",
    "appears",
    "you",
    "me",
    "my",
    "please",
    "let",
    "hope",
    "helps",
    "sure",
    "describe",
    "outlined",
}


def _clean_noun(token: str) -> str | None:
    token = _LIST_MARKER.sub("", token)  # "1. teacup, 2. cup": numbered items on one line
    token = _PARENS.sub(" ", token.replace("**", "").replace("__", ""))
    token = token.strip(_EDGE).lower().replace("_", " ")
    token = " ".join(token.split())
    while True:
        stripped = _LEADING_WORDS.sub("", token)
        if stripped == token:
            break
        token = stripped
    token = token.strip(_EDGE)
    if (
        len(token) < 2
        or token in _STOP
        or not re.search(r"[^\W\d_]", token)
        or len(token.split()) > MAX_NOUN_WORDS
        or len(token) > MAX_NOUN_CHARS
        or _SENTENCE_WORDS.intersection(token.split())
    ):
        return None
    return token


def _json_nouns(text: str) -> list[str] | None:
    """Nouns of an answer that is JSON: a list of strings, or an object holding one."""
    try:
        value = json.loads(text)
    except ValueError:
        return None
    if isinstance(value, dict):
        value = next((v for v in value.values() if isinstance(v, list)), None)
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return value
    return None


def _candidate_tokens(answer: str) -> list[str]:
    text = re.sub(r"(?i)\bn/a\b", " ", _THINK.sub("\n", answer))
    lines = [line for line in text.splitlines() if not _FENCE.match(line)]
    from_json = _json_nouns("\n".join(lines).strip())
    if from_json is not None:
        return from_json
    slashed, items, plain = [], [], []
    for line in lines:
        line = line.strip()
        if not line:
            continue
        if _LIST_MARKER.match(line):
            items.append(_ITEM_DESCRIPTION.sub("", _LIST_MARKER.sub("", line)))
            continue
        if ":" in line:  # "Here are five nouns: a/b/c" or a header line ending in ':'
            line = line.rsplit(":", 1)[1].strip()
            if not line:
                continue
        (slashed if "/" in line else plain).append(line)
    # The requested form wins over lists, lists over loose lines (which may be chatter).
    chosen = slashed or items or plain
    return [token for line in chosen for token in _SEPARATORS.split(line)]


def parse_nouns(answer: str, n: int = 5) -> list[str]:
    """Clean lowercase nouns from a VLM answer.

    Slash-, comma-, newline-separated, numbered or bulleted lists, code fences, quotes, markdown,
    a leading sentence ("Here are five nouns:"), trailing periods, articles, <think> blocks and
    JSON lists are handled; duplicates are dropped.

    Parameters
    ----------
    answer : str
        The VLM's answer.
    n : int, optional
        At most this many nouns are kept, the first ones (fewer if that is all there is).

    Returns
    -------
    list of str
        The nouns.

    Raises
    ------
    HypothesisError
        When the answer is not text or no usable noun is left.
    """
    if not isinstance(answer, str):
        raise HypothesisError(f"answer is not text: {type(answer).__name__}")
    nouns: list[str] = []
    for token in _candidate_tokens(answer):
        noun = _clean_noun(token)
        if noun is not None and noun not in nouns:
            nouns.append(noun)
    if not nouns:
        shown = " ".join(answer.split())
        raise HypothesisError(f"no usable noun in the answer {shown[:200]!r}" + ("..." if len(shown) > 200 else ""))
    return nouns[:n]


def _has_nouns(answer: str) -> bool:
    try:
        parse_nouns(answer)
    except HypothesisError:
        return False
    return True


# ---------------------------------------------------------------------------------------------
# Asking a VLM


@dataclass(frozen=True)
class HypothesisFailure:
    """An object whose hypotheses could not be had.

    Attributes
    ----------
    object_id : str
        The object.
    error : str
        Why.
    answer : str or None
        The VLM's answer, if there was one.
    """

    object_id: str
    error: str
    answer: str | None = None


class HypothesesResult(NamedTuple):
    """The result of `ask_hypotheses`.

    Attributes
    ----------
    hypotheses : dict of str to list of str
        {object id: [nouns]} in object order.
    failures : list of HypothesisFailure
        The objects left out.
    """

    hypotheses: dict[str, list[str]]
    failures: list[HypothesisFailure]


KeyViews = Mapping[str, Sequence[Image]] | Callable[[str], Sequence[Image]]


def _object_ids(groups_or_objects: Any) -> list[str]:
    ids = getattr(groups_or_objects, "object_ids", groups_or_objects)
    if isinstance(ids, str):
        raise TypeError("give an ObjectGroups or a sequence of object ids, not one string")
    ids = [str(i) for i in ids]
    if len(set(ids)) != len(ids):
        raise ValueError("object ids repeat")
    return ids


def ask_hypotheses(
    groups_or_objects: Any,
    vlm: VLM,
    key_views: KeyViews,
    n: int = 5,
    *,
    prompt: str | None = None,
    cache: VLMCache | str | os.PathLike | None = None,
    max_workers: int = 4,
) -> HypothesesResult:
    """Ask a VLM for `n` nouns per object about its key views (ExtrinSplat, CVPR 2026, Sec. 3.4).

    An object whose request fails after the client's retries, whose answer has no usable noun,
    or whose key views are missing is a failure in the result, not an exception.

    Parameters
    ----------
    groups_or_objects : ObjectGroups or sequence of str
        The objects (their ``object_ids``), or the ids themselves.
    vlm : VLM
        The vision-language model client.
    key_views : Mapping or callable
        {object id: images} or a callable object id -> images (see
        `extrinsplat.semantics.keyviews.key_view_images`); images are encoded bytes or RGB
        arrays.
    n : int, optional
        Nouns per object.
    prompt : str, optional
        Default `make_prompt(n)`.
    cache : VLMCache or str or os.PathLike, optional
        A VLMCache or a directory for one, so that a run that stopped resumes without asking
        again (only answers with a usable noun are stored).
    max_workers : int, optional
        Requests at once, >= 1.

    Returns
    -------
    HypothesesResult
        The nouns of the objects that got them, and the failures.

    Raises
    ------
    VLMError
        One marked fatal (bad key, unknown model, wrong URL: every object would fail the same
        way) stops the run.
    ValueError
        For max_workers < 1 or repeated object ids.
    TypeError
        For one string instead of a sequence of ids.
    """
    ids = _object_ids(groups_or_objects)
    if max_workers < 1:
        raise ValueError(f"max_workers must be >= 1, got {max_workers}")
    prompt = make_prompt(n) if prompt is None else prompt
    if cache is not None and not isinstance(cache, VLMCache):
        cache = VLMCache(cache)

    def one(object_id: str) -> tuple[list[str] | None, HypothesisFailure | None, bool]:
        answer = None
        try:
            if callable(key_views):
                images = key_views(object_id)
            else:
                images = key_views.get(object_id)
            if images is None or len(images) == 0:
                return None, HypothesisFailure(object_id, "no key views"), False
            answer, cached = describe_cached(vlm, list(images), prompt, cache, accept=_has_nouns)
            return parse_nouns(answer, n), None, cached
        except VLMError as exc:
            if exc.fatal:
                raise
            return None, HypothesisFailure(object_id, str(exc), answer), False
        except Exception as exc:  # one object's problem must not stop the others
            return None, HypothesisFailure(object_id, f"{type(exc).__name__}: {exc}", answer), False

    outcomes: dict[str, tuple] = {}
    with ThreadPoolExecutor(max_workers=max_workers, thread_name_prefix="vlm") as pool:
        futures = {pool.submit(one, object_id): object_id for object_id in ids}
        try:
            for future, object_id in futures.items():
                outcomes[object_id] = future.result()
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
    hypotheses = {i: outcomes[i][0] for i in ids if outcomes[i][0] is not None}
    failures = [outcomes[i][1] for i in ids if outcomes[i][1] is not None]
    from_cache = sum(1 for i in ids if outcomes[i][2])
    log.info(
        f"hypotheses: {len(hypotheses)} of {len(ids)} objects ({from_cache} from the cache), {len(failures)} failed"
    )
    for failure in failures:
        log.warning(f"hypotheses: object {failure.object_id} failed: {failure.error}")
    return HypothesesResult(hypotheses, failures)


# ---------------------------------------------------------------------------------------------
# Hypotheses files


def validate_hypotheses(
    hypotheses: Any, where: str = "hypotheses", object_ids: Iterable[str] | None = None
) -> dict[str, list[str]]:
    """A checked, clean copy of hypotheses.

    Ids must be non-empty strings, each with a list of 1 to `MAX_NOUNS_PER_OBJECT` non-empty
    nouns; whitespace is collapsed and duplicates dropped (the first of each kept). Linear in the
    number of nouns.

    Parameters
    ----------
    hypotheses : Mapping
        {object id: [nouns]}.
    where : str, optional
        Where they come from, at the start of every error message.
    object_ids : iterable of str, optional
        The scene's object ids; ids not among them are an error.

    Returns
    -------
    dict of str to list of str
        The clean copy.

    Raises
    ------
    HypothesisError
        For anything not valid.
    """
    if not isinstance(hypotheses, Mapping):
        raise HypothesisError(f"{where}: expected an object {{object id: [nouns]}}, got {type(hypotheses).__name__}")
    clean: dict[str, list[str]] = {}
    for object_id, nouns in hypotheses.items():
        if not isinstance(object_id, str) or not object_id.strip():
            raise HypothesisError(f"{where}: object id {object_id!r} is not a non-empty string")
        if isinstance(nouns, str) or not isinstance(nouns, (list, tuple)):
            raise HypothesisError(
                f"{where}: object {object_id}: expected a list of nouns, got {type(nouns).__name__} {nouns!r:.60}"
            )
        if len(nouns) > MAX_NOUNS_PER_OBJECT:
            raise HypothesisError(
                f"{where}: object {object_id} has {len(nouns)} nouns, more than {MAX_NOUNS_PER_OBJECT} "
                "(a few per object are enough)"
            )
        kept: dict[str, None] = {}  # insertion-ordered: duplicates dropped in O(1) each, the first kept
        for noun in nouns:
            if not isinstance(noun, str) or not noun.strip():
                raise HypothesisError(f"{where}: object {object_id}: {noun!r} is not a non-empty string")
            kept.setdefault(" ".join(noun.split()))
        if not kept:
            raise HypothesisError(f"{where}: object {object_id} has no nouns")
        if object_id.strip() != object_id:
            raise HypothesisError(f"{where}: object id {object_id!r} has spaces around it")
        clean[object_id] = list(kept)
    if object_ids is not None:
        known = set(object_ids)
        unknown = [i for i in clean if i not in known]
        if unknown:
            shown = ", ".join(unknown[:10]) + (f" and {len(unknown) - 10} more" if len(unknown) > 10 else "")
            raise HypothesisError(f"{where}: unknown object ids {shown} (not in the scene's objects)")
    return clean


def _no_repeats(pairs: list[tuple[str, Any]]) -> dict:
    seen: dict = {}
    for key, value in pairs:
        if key in seen:
            raise HypothesisError(f"object id {key!r} appears twice")
        seen[key] = value
    return seen


def load_hypotheses(path: str | os.PathLike, object_ids: Iterable[str] | None = None) -> dict[str, list[str]]:
    """Read a hypotheses file.

    Parameters
    ----------
    path : str or os.PathLike
        JSON ``{object id: [nouns]}``.
    object_ids : iterable of str, optional
        The scene's object ids (see `validate_hypotheses`).

    Returns
    -------
    dict of str to list of str
        The clean hypotheses.

    Raises
    ------
    FileNotFoundError
        For a missing file.
    HypothesisError
        For a file that cannot be read, is not a regular file or larger than
        `HYPOTHESES_MAX_BYTES` (refused unread), is not valid JSON, repeats an id or fails
        `validate_hypotheses`.
    """
    path = Path(path)
    try:
        text = read_bounded(path, HYPOTHESES_MAX_BYTES, "hypotheses file").decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise HypothesisError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such hypotheses file") from None
    except OSError as exc:
        raise HypothesisError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    except ValueError as exc:  # not a regular file (a FIFO), or past the budget: refused unread
        raise HypothesisError(str(exc)) from None
    try:
        data = json.loads(text, object_pairs_hook=_no_repeats)
    except json.JSONDecodeError as exc:
        raise HypothesisError(f"{path}: not valid JSON: {exc.msg} at line {exc.lineno}, column {exc.colno}") from None
    except RecursionError:
        raise HypothesisError(f"{path}: not usable JSON (nested too deeply)") from None
    except HypothesisError as exc:
        raise HypothesisError(f"{path}: {exc}") from None
    return validate_hypotheses(data, str(path), object_ids)


def save_hypotheses(path: str | os.PathLike, hypotheses: Mapping[str, Sequence[str]], overwrite: bool = False) -> Path:
    """Write hypotheses as JSON, one object per line, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    hypotheses : Mapping of str to sequence of str
        {object id: [nouns]}.
    overwrite : bool, optional
        Replace an existing file.

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    HypothesisError
        For hypotheses that are not valid.
    FileExistsError
        When the file exists and overwrite is False.
    """
    clean = validate_hypotheses(hypotheses, str(path))
    lines = [f"  {json.dumps(k, ensure_ascii=False)}: {json.dumps(v, ensure_ascii=False)}" for k, v in clean.items()]
    text = "{\n" + ",\n".join(lines) + ("\n}\n" if lines else "}\n")
    return write_atomically(path, lambda f: f.write(text.encode("utf-8")), overwrite)
