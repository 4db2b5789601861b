"""Index size and speed: how many bytes the groups and the whole index file take, against the
information bound of the groups and the paper's ~3 MB of CLIP features.

Workload: a 1M-Gaussian scene (points uniform in a 10 x 4 x 8 room) with 131 objects, each with
five nouns: 90 wholes (level 0: three large ones of 250k / 150k / 80k Gaussians, the rest
log-normal around 3,000, clipped to [200, 60k]) made of the Gaussians nearest to a centre, and
41 parts (level 1), each 5-40 % of a whole, the part's Gaussians nearest to a point of the whole.
Gaussian ids in two orders:
  coherent  ids sorted along a Morton (Z-order) curve of the positions: neighbours in space get
            nearby ids, as in a spatially sorted or compressed PLY (SuperSplat, SPZ)
  random    a random permutation (the worst case: no order to exploit)
Embeddings: random unit vectors of the encoder's width, float16 (MiniLM: 384; CLIP ViT-B: 512).

Printed per order: members, the information bound sum_o log2 C(N, |G_o|), the stored groups
(payload, and payload + per-object fields as written in the file) as a ratio to the bound and in
bits per member, against two baselines of the same run (int32 id lists, and the groups coded
without part-in-whole); the whole file in bytes and as a ratio to 3 MB; build / save / load /
query times; the codec mix; the process's peak memory.

    python benchmarks/bench_index.py
    python benchmarks/bench_index.py --gaussians 200000 --json out.json
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from extrinsplat.grouping import ObjectGroups
from extrinsplat.index import build_index, load_index, query
from extrinsplat.index.codec import CODEC_NAMES, encode_groups, information_bound_bits
from machine import describe_machine, machine_line, peak_rss_mb

PAPER_CLIP_FEATURE_BYTES = 3e6


def morton_order(points: np.ndarray, bits: int = 10) -> np.ndarray:
    """Permutation sorting points along a 3D Z-order curve (bits per axis)."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    q = ((points - lo) / np.maximum(hi - lo, 1e-12) * (2**bits - 1)).astype(np.uint64)
    code = np.zeros(len(points), np.uint64)
    for b in range(bits):
        for axis in range(3):
            code |= ((q[:, axis] >> np.uint64(b)) & np.uint64(1)) << np.uint64(3 * b + axis)
    return np.argsort(code, kind="stable")


def object_sizes(rng: np.random.Generator, n: int) -> tuple[list[int], list[tuple[int, float]]]:
    """Sizes of the 90 wholes (scaled to n) and, for the 41 parts, (whole, fraction)."""
    scale = n / 1_000_000
    big = [250_000, 150_000, 80_000]
    small = np.clip(rng.lognormal(np.log(3000), 1.0, size=87), 200, 60_000).astype(int).tolist()
    wholes = [max(1, int(s * scale)) for s in big + small]
    parts = [(int(rng.integers(0, 30)), float(rng.uniform(0.05, 0.4))) for _ in range(41)]
    return wholes, parts


def scene_groups(n: int, seed: int = 0) -> tuple[np.ndarray, list[np.ndarray], list[int]]:
    """Positions (n, 3) and the member ids (in position order) of 131 objects with their levels."""
    rng = np.random.default_rng(seed)
    points = (rng.random((n, 3)) * np.array([10.0, 4.0, 8.0])).astype(np.float32)
    wholes, parts = object_sizes(rng, n)
    rows, levels = [], []
    for k in wholes:
        centre = points[rng.integers(n)]
        d = np.einsum("ij,ij->i", points - centre, points - centre)
        rows.append(np.sort(np.argpartition(d, k - 1)[:k]))
        levels.append(0)
    for whole, fraction in parts:  # parts of the 30 largest wholes
        members = rows[whole]
        k = max(1, int(fraction * len(members)))
        centre = points[members[rng.integers(len(members))]]
        d = np.einsum("ij,ij->i", points[members] - centre, points[members] - centre)
        rows.append(np.sort(members[np.argpartition(d, k - 1)[:k]]))
        levels.append(1)
    return points, rows, levels


def reorder(rows: list[np.ndarray], permutation: np.ndarray) -> list[np.ndarray]:
    """Member ids after the Gaussians are renumbered: new id of old id i is rank[i]."""
    rank = np.empty_like(permutation)
    rank[permutation] = np.arange(len(permutation))
    return [np.sort(rank[r]) for r in rows]


def make_groups(rows: list[np.ndarray], levels: list[int], n: int) -> ObjectGroups:
    indptr = np.concatenate([[0], np.cumsum([len(r) for r in rows])]).astype(np.int64)
    members = sp.csr_matrix((np.ones(int(indptr[-1]), bool), np.concatenate(rows), indptr), shape=(len(rows), n))
    levels = np.array(levels, np.int32)
    labels = np.zeros(len(rows), np.int32)
    for lv in np.unique(levels):
        labels[levels == lv] = np.arange(1, int((levels == lv).sum()) + 1)
    areas = sp.csr_matrix(np.random.default_rng(1).integers(0, 5000, size=(len(rows), 8)).astype(np.int64))
    return ObjectGroups(members, levels, labels, areas, tuple(f"frame_{v:05d}" for v in range(8)), n)


class RandomEncoder:
    """Unit vectors from a seeded generator: the width and dtype of a real encoder, nothing more."""

    def __init__(self, dim: int):
        self.dim, self.name, self.default_threshold = dim, f"random-{dim}", 0.9

    def encode(self, texts):
        rng = np.random.default_rng(len(texts))
        v = rng.normal(size=(len(texts), self.dim)).astype(np.float32)
        return v / np.linalg.norm(v, axis=1, keepdims=True)


def hypotheses(groups: ObjectGroups) -> dict[str, list[str]]:
    return {o: [f"{o} noun {i}" for i in range(5)] for o in groups.object_ids}


def stored_bytes(path: Path, prefix: str) -> int:
    """Bytes in the file (zip entries with their headers) of the arrays named prefix*."""
    with zipfile.ZipFile(path) as z:
        return sum(
            i.compress_size + 30 + len(i.filename) + len(i.extra) for i in z.infolist() if i.filename.startswith(prefix)
        )


def measure(order: str, points: np.ndarray, rows: list[np.ndarray], levels: list[int], dim: int, tmp: Path) -> dict:
    n = len(points)
    groups = make_groups(rows, levels, n)
    sizes = groups.sizes()
    members = int(sizes.sum())
    bound_bytes = information_bound_bits(sizes.tolist(), n) / 8
    encoder = RandomEncoder(dim)
    t0 = time.perf_counter()
    idx = build_index(groups, hypotheses(groups), encoder, gaussians=points)
    build_s = time.perf_counter() - t0
    plain = encode_groups(groups.members, relative=False)
    path = tmp / f"{order}-{dim}.xsi"
    t0 = time.perf_counter()
    idx.save(path, overwrite=True)
    save_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    loaded = load_index(path)  # decodes and checks every group
    load_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    sel = query(loaded, "object noun", encoder, top_k=10)
    query_s = time.perf_counter() - t0
    file_bytes = path.stat().st_size
    group_stored = stored_bytes(path, "group_")
    codecs = np.bincount(idx.groups.codecs, minlength=len(CODEC_NAMES))
    return dict(
        order=order,
        dim=dim,
        n_gaussians=n,
        objects=len(groups),
        members=members,
        bound_bytes=bound_bytes,
        payload_bytes=int(idx.groups.payload.nbytes),
        payload_over_bound=idx.groups.payload.nbytes / bound_bytes,
        groups_stored_bytes=group_stored,
        groups_stored_over_bound=group_stored / bound_bytes,
        bits_per_member=8 * group_stored / members,
        bound_bits_per_member=8 * bound_bytes / members,
        no_part_in_whole_payload_over_bound=plain.payload.nbytes / bound_bytes,
        int32_lists_over_bound=4 * members / bound_bytes,
        parts_coded_inside_wholes=int((idx.groups.parents >= 0).sum()),
        codecs={CODEC_NAMES[c]: int(k) for c, k in enumerate(codecs) if k},
        embeddings_stored_bytes=stored_bytes(path, "embeddings"),
        file_bytes=file_bytes,
        file_over_paper_clip_features=file_bytes / PAPER_CLIP_FEATURE_BYTES,
        build_s=build_s,
        save_s=save_s,
        load_s=load_s,
        query_top10_s=query_s,
        query_union=len(sel.gaussians),
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--gaussians", type=int, default=1_000_000)
    ap.add_argument("--dims", type=int, nargs="+", default=[384, 512])
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    machine = describe_machine()
    print(machine_line(machine))
    print(f"peak memory after imports: {peak_rss_mb():.0f} MB")
    points, rows, levels = scene_groups(args.gaussians)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for order, permutation in (
            ("coherent", morton_order(points)),
            ("random", np.random.default_rng(2).permutation(len(points))),
        ):
            renumbered = reorder(rows, permutation)
            for dim in args.dims:
                results.append(measure(order, points[permutation], renumbered, levels, dim, Path(tmp)))
    for r in results:
        print(
            f"\n{r['order']} order, dim {r['dim']}: {r['objects']} objects, {r['members']:,} members of "
            f"{r['n_gaussians']:,} Gaussians"
            f"\n  information bound       {r['bound_bytes']:>12,.0f} B  "
            f"({r['bound_bits_per_member']:.2f} bits/member)"
            f"\n  groups payload          {r['payload_bytes']:>12,} B  {r['payload_over_bound']:.3f} x bound"
            f"  (without part-in-whole {r['no_part_in_whole_payload_over_bound']:.3f} x; "
            f"int32 lists {r['int32_lists_over_bound']:.2f} x)"
            f"\n  groups as stored        {r['groups_stored_bytes']:>12,} B  "
            f"{r['groups_stored_over_bound']:.3f} x bound,"
            f" {r['bits_per_member']:.2f} bits = {r['bits_per_member'] / 8:.3f} bytes per member"
            f"\n  coded inside a larger group {r['parts_coded_inside_wholes']} (41 parts by construction,"
            f" and small wholes that lie inside large ones); codecs {r['codecs']}"
            f"\n  embeddings (float16)    {r['embeddings_stored_bytes']:>12,} B"
            f"\n  whole file              {r['file_bytes']:>12,} B  "
            f"{r['file_over_paper_clip_features']:.3f} x the paper's 3 MB of CLIP features"
            f"\n  build {r['build_s']:.2f} s, save {r['save_s']:.3f} s, load+check {r['load_s']:.3f} s,"
            f" top-10 query {r['query_top10_s'] * 1e3:.1f} ms ({r['query_union']:,} Gaussians)"
        )
    print(f"\npeak memory: {peak_rss_mb():.0f} MB")
    if args.json:
        args.json.write_text(json.dumps(dict(machine=machine, results=results), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
