r"""Building the extrinsic semantic index from object groups and their nouns.

ExtrinSplat (CVPR 2026), Sec. 3.5 builds the index layer L = {(G_i, Q_i)}: the geometric
components G_i = F_i \ C_i come from the object-level grouping (Sec. 3.3), the semantic
components Q_i are the text features of each group's nouns, asked of a VLM about its key views
(Sec. 3.4).

    idx = build_index(groups, {"L0_3": ["mug", "cup", ...], ...}, encoder, gaussians=g)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from extrinsplat.index.codec import encode_groups
from extrinsplat.index.format import ExtrinsicIndex, SceneMismatchError, _means_of, scene_hash
from extrinsplat.semantics.lexicon import choose_glosses


def _clean_nouns(object_id: str, nouns) -> tuple[str, ...]:
    """The nouns of one object, stripped, empty ones left out; TypeError unless a list of str."""
    if isinstance(nouns, str) or not isinstance(nouns, Sequence):
        raise TypeError(f"hypotheses[{object_id!r}] must be a list of nouns, got {type(nouns).__name__}")
    bad = [type(n).__name__ for n in nouns if not isinstance(n, str)]
    if bad:
        raise TypeError(f"hypotheses[{object_id!r}] holds a {bad[0]}, expected strings")
    return tuple(n.strip() for n in nouns if n.strip())


def build_index(
    groups,
    hypotheses,
    encoder,
    *,
    gaussians=None,
    n_key_views: int = 3,
    allow_missing: bool = False,
    images=None,
    masks=None,
    n_nouns: int = 5,
    vlm_cache=None,
    glosses: bool = True,
) -> ExtrinsicIndex:
    """Index the object groups with their nouns (ExtrinSplat, CVPR 2026, Sec. 3.5).

    Each group G_i becomes one object map (G_i, Q_i), Q_i the encoder's embeddings of its nouns.

    Parameters
    ----------
    groups : ObjectGroups
        The groups: members (O, N) CSR, levels, labels, object_ids, key_views(o, n) and
        view_names.
    hypotheses : mapping or VLM
        {object id: [nouns]}; every object needs at least one noun unless `allow_missing`
        (objects without nouns are kept but never match a query). Or a VLM (anything with
        ``describe(images, prompt) -> str``, see `extrinsplat.semantics`), which is then asked
        for `n_nouns` nouns per object about its `n_key_views` key views, the object outlined in
        green.
    encoder : TextEncoder
        Embeds all nouns in one call (name, dim, encode); stored as float16.
    gaussians : Gaussians or (N, 3) array, optional
        The scene, for the fingerprint `scene_hash`; without it `ExtrinsicIndex.check_scene`
        checks only the Gaussian count.
    n_key_views : int, default 3
        Key views kept per object (and shown to the VLM).
    allow_missing : bool, default False
        Index objects without nouns (or that the VLM failed on) instead of raising.
    images, masks : sequence or callable, optional
        With a VLM: per view index the (H, W, 3) photo and the (L, H, W) label images the
        groups came from.
    n_nouns : int, default 5
        Nouns asked of the VLM per object.
    vlm_cache : str or os.PathLike, optional
        A directory keeping the VLM's answers, so that a rerun asks nothing twice.
    glosses : bool, default True
        Also keep each noun's dictionary definition and its embedding
        (`extrinsplat.semantics.lexicon.choose_glosses`), which the relative query rule reads for
        use queries ("something to cut bread with"); the paper's rule never reads them.

    Returns
    -------
    ExtrinsicIndex
        The index.

    Raises
    ------
    KeyError
        When `hypotheses` names objects that are not in the groups.
    ValueError
        When objects have no nouns (or the VLM failed on them) and not `allow_missing`, or the
        encoder returns the wrong shape or non-finite values.
    TypeError
        When `hypotheses` is neither a mapping nor a VLM, its nouns are not lists of str, or a
        VLM comes without `images` and `masks`.
    SceneMismatchError
        When `gaussians` has another N than the groups.
    """
    if not isinstance(hypotheses, Mapping):
        if not callable(getattr(hypotheses, "describe", None)):
            raise TypeError(
                f"hypotheses must be a mapping {{object id: [nouns]}} or a VLM (with a describe method), "
                f"got {type(hypotheses).__name__}"
            )
        hypotheses = _ask_vlm(groups, hypotheses, images, masks, n_key_views, n_nouns, vlm_cache, allow_missing)
    object_ids = tuple(groups.object_ids)
    unknown = sorted(set(hypotheses) - set(object_ids))
    if unknown:
        raise KeyError(f"hypotheses name {len(unknown)} objects that are not in the groups: {unknown[:5]}")
    nouns = tuple(_clean_nouns(o, hypotheses.get(o, ())) for o in object_ids)
    missing = [o for o, ns in zip(object_ids, nouns) if not ns]
    if missing and not allow_missing:
        raise ValueError(
            f"{len(missing)} objects have no nouns: {missing[:5]}; "
            "add them to the hypotheses or pass allow_missing=True"
        )
    flat = [n for ns in nouns for n in ns]
    vectors = np.asarray(encoder.encode(flat), np.float32)
    if vectors.shape != (len(flat), encoder.dim) or not np.all(np.isfinite(vectors)):
        raise ValueError(
            f"encoder {encoder.name} returned shape {vectors.shape} (or non-finite values), "
            f"expected ({len(flat)}, {encoder.dim})"
        )
    offsets = np.concatenate([[0], np.cumsum([len(ns) for ns in nouns])]).astype(np.int64)
    gloss_fields = {}
    if glosses:
        per_object = [vectors[offsets[o] : offsets[o + 1]] for o in range(len(nouns))]
        texts, gloss_vectors, gloss_offsets = choose_glosses(nouns, per_object, encoder)
        gloss_fields = dict(
            glosses=texts, gloss_embeddings=gloss_vectors.astype(np.float16), gloss_offsets=gloss_offsets
        )
    n = int(groups.n_gaussians)
    means_sha256 = ""
    if gaussians is not None:
        means = _means_of(gaussians)
        if len(means) != n:
            raise SceneMismatchError(f"the groups are over {n:,} Gaussians, the scene given has {len(means):,}")
        means_sha256 = scene_hash(means)
    names = tuple(groups.view_names)
    key_views = tuple(tuple(names[v] for v in groups.key_views(o, n_key_views)) for o in range(len(object_ids)))
    return ExtrinsicIndex(
        object_ids=object_ids,
        levels=np.asarray(groups.levels, np.int32).copy(),
        labels=np.asarray(groups.labels, np.int32).copy(),
        nouns=nouns,
        key_views=key_views,
        embeddings=vectors.astype(np.float16),
        noun_offsets=offsets,
        encoder_name=str(encoder.name),
        dim=int(encoder.dim),
        n_gaussians=n,
        means_sha256=means_sha256,
        groups=encode_groups(groups.members),
        **gloss_fields,
    )


def _ask_vlm(groups, vlm, images, masks, n_key_views: int, n_nouns: int, cache, allow_missing: bool) -> dict:
    """build_index's hypotheses from a VLM: every object's key views, outlined, then its nouns."""
    from extrinsplat.semantics.hypotheses import ask_hypotheses
    from extrinsplat.semantics.keyviews import key_view_images

    if images is None or masks is None:
        raise TypeError(
            "with a VLM for hypotheses, build_index needs images= and masks= (per view photos and label images)"
        )
    views = key_view_images(groups, images, masks, n_key_views)
    result = ask_hypotheses(groups, vlm, views, n_nouns, cache=cache)
    if result.failures and not allow_missing:
        shown = "; ".join(f"{f.object_id}: {f.error}" for f in result.failures[:3])
        raise ValueError(
            f"the VLM gave no nouns for {len(result.failures)} of {len(groups.object_ids)} objects ({shown}); "
            "pass allow_missing=True to index them without nouns, or vlm_cache= to keep the answers and retry"
        )
    return result.hypotheses
