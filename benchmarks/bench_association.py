"""Cost of mask association per view against one contributions pass (its baseline), on
synthetic scenes whose mask ids are renumbered at random in every view.

    .venv/bin/python benchmarks/bench_association.py            # prints the table
    .venv/bin/python -m pytest benchmarks/bench_association.py --benchmark-only

Per workload: contributions pass per view (ms, median over the views), association per view
(Associator.add_view given that view's contributions: the sparse products, the assignment and
the update; ms, median), their ratio, the final merge pass and relabelling (ms, once), the
adjusted Rand index per level against the true ids, and the process's peak memory.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pytest

import extrinsplat as xs
from extrinsplat.masks.association import Associator, adjusted_rand_index, proximity_order
from extrinsplat.testing import synthetic as sy
from machine import machine_line, peak_rss_mb


def renumbered(labels: np.ndarray, rng) -> np.ndarray:
    """Label images (L, H, W) with each level's ids replaced by random distinct ids."""
    out = np.zeros_like(labels)
    for level, layer in enumerate(labels):
        ids = np.unique(layer[layer > 0])
        lut = np.zeros(int(layer.max()) + 1, np.int32)
        lut[ids] = rng.choice(np.arange(1, 50 * len(ids) + 2), size=len(ids), replace=False)
        out[level] = lut[layer]
    return out


def workloads(quick: bool):
    """(name, scene) pairs: a table-top scene and a furnished room."""
    yield "scene 6 objects, 15k G, 24 views 256x192", sy.make_scene(n_objects=6, n_views=24, seed=0)
    n, views, size = (100_000, 12, (480, 360)) if quick else (300_000, 24, (640, 480))
    room = sy.make_room(n_gaussians=n, n_objects=40, n_views=views, width=size[0], height=size[1], seed=0, levels=3)
    yield f"room 40 objects, {n // 1000}k G, {views} views {size[0]}x{size[1]}", room


def run(name: str, scene) -> dict:
    g, cams = scene.gaussians, scene.cameras
    rng = np.random.default_rng(0)
    truth = [sy.render_label_images(scene, c) for c in cams]
    local = [renumbered(t, rng) for t in truth]
    order = proximity_order(cams)
    xs.contributions(g, cams[0], local[0])  # compile / warm
    assoc = Associator(len(g), truth[0].shape[0])
    t_contrib, t_assoc = [], []
    for v in order:
        t0 = time.perf_counter()
        c = xs.contributions(g, cams[v], local[v])
        t1 = time.perf_counter()
        assoc.add_view(int(v), c, local[v])
        t2 = time.perf_counter()
        t_contrib.append(t1 - t0)
        t_assoc.append(t2 - t1)
    t0 = time.perf_counter()
    result = assoc.result(lambda v: local[v], len(cams))
    t_final = time.perf_counter() - t0
    ari = []
    for level in range(truth[0].shape[0]):
        t = np.concatenate([x[level].ravel() for x in truth])
        p = np.concatenate([result[v][level].ravel() for v in range(len(cams))])
        ari.append(adjusted_rand_index(t[t > 0], p[t > 0]))
    contrib_ms, assoc_ms = 1e3 * np.median(t_contrib), 1e3 * np.median(t_assoc)
    return dict(
        name=name,
        contrib_ms=contrib_ms,
        assoc_ms=assoc_ms,
        ratio=assoc_ms / contrib_ms,
        final_ms=1e3 * t_final,
        ari=ari,
        objects=result.n_objects.tolist(),
        true=[len(np.unique(x[x > 0])) for x in scene.labels],
        peak_mb=peak_rss_mb(),
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="a smaller room")
    args = ap.parse_args(argv)
    print(machine_line())
    print(f"baseline peak memory after imports: {peak_rss_mb():.0f} MB")
    head = (
        f"{'workload':<44} {'contrib':>8} {'assoc':>7} {'a/c':>5} {'final':>7} "
        f"{'ARI per level':>22} {'objects/true':>18} {'peak MB':>8}"
    )
    print(head)
    for name, scene in workloads(args.quick):
        r = run(name, scene)
        ari = " ".join(f"{a:.4f}" for a in r["ari"])
        objs = " ".join(f"{o}/{t}" for o, t in zip(r["objects"], r["true"]))
        print(
            f"{r['name']:<44} {r['contrib_ms']:>6.1f}ms {r['assoc_ms']:>5.1f}ms {r['ratio']:>5.2f} "
            f"{r['final_ms']:>5.0f}ms {ari:>22} {objs:>18} {r['peak_mb']:>8.0f}"
        )
    return 0


# -- pytest-benchmark ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def small():
    scene = sy.make_scene(n_objects=6, n_views=24, seed=0)
    rng = np.random.default_rng(0)
    local = [renumbered(sy.render_label_images(scene, c), rng) for c in scene.cameras]
    contribs = [xs.contributions(scene.gaussians, c, m) for c, m in zip(scene.cameras, local)]
    return scene, local, contribs


def test_contributions_pass(benchmark, small):
    scene, local, _ = small
    benchmark(lambda: xs.contributions(scene.gaussians, scene.cameras[1], local[1]))


def test_association_of_all_views(benchmark, small):
    scene, local, contribs = small

    def associate():
        assoc = Associator(len(scene.gaussians), local[0].shape[0])
        for v in proximity_order(scene.cameras):
            assoc.add_view(int(v), contribs[v], local[v])
        return assoc.result(lambda v: local[v], len(local))

    benchmark(associate)


if __name__ == "__main__":
    raise SystemExit(main())
