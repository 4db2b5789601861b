"""The benchmark room seen by its cameras (the free band along the walls, since round 10) and by
the circle the room used before (radius min(hx, hy) - 0.4 m, through the objects), with the same
code in one process: how much of the room's figures is the workload's.

    python benchmarks/room_cameras.py            # render and contributions, 8 views each, 2 threads
    python benchmarks/room_cameras.py --teatime  # also bench_grouping's teatime case on the circle

The two sets of views alternate three times; times are medians per view of those 24 calls.
"""

from __future__ import annotations

import argparse
import time

import numba
import numpy as np

import extrinsplat as xs
from extrinsplat.testing import synthetic
from machine import machine_line


def circle_cameras(scene: synthetic.SyntheticScene, n: int) -> list:
    """The room's cameras before round 10: a circle inside the walls, at 1.4, 1.8 and 2.2 m."""
    hi = scene.gaussians.means.max(axis=0)  # the walls: the room is [-hx, hx] x [-hy, hy]
    return synthetic.orbit_cameras(
        scene.center, min(hi[0], hi[1]) - 0.4, [1.4, 1.8, 2.2], n, width=986, height=728, fov_x_deg=70.0
    )


def compare(scene: synthetic.SyntheticScene, passes: int = 3) -> dict:
    g = scene.gaussians
    sets = {"band": scene.cameras, "circle": circle_cameras(scene, len(scene.cameras))}
    labels = {k: [synthetic.render_label_images(scene, c) for c in cams] for k, cams in sets.items()}
    for k, cams in sets.items():  # warm-up
        xs.render(g, cams[0])
        xs.contributions(g, cams[0], labels[k][0])
    rows = {k: {"render": [], "contributions": [], "visible": [], "evaluated": []} for k in sets}
    for _ in range(passes):
        for k, cams in sets.items():
            for cam, lab in zip(cams, labels[k]):
                t0 = time.perf_counter()
                r = xs.render(g, cam)
                t1 = time.perf_counter()
                xs.contributions(g, cam, lab)
                t2 = time.perf_counter()
                rows[k]["render"].append(t1 - t0)
                rows[k]["contributions"].append(t2 - t1)
                rows[k]["visible"].append(int(xs.project(g, cam).visible.sum()))
                rows[k]["evaluated"].append(r.n_evaluated)
    return {k: {name: float(np.median(values)) for name, values in row.items()} for k, row in rows.items()}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--teatime", action="store_true", help="also the 180-view teatime case on the circle")
    args = ap.parse_args(argv)
    numba.set_num_threads(args.threads)
    print(machine_line())
    scene = synthetic.make_room(n_gaussians=1_000_000, n_views=args.views, seed=0)
    n = len(scene.gaussians)
    for k, m in compare(scene).items():
        print(
            f"{k:7s} render {1e3 * m['render']:6.1f} ms  contributions {1e3 * m['contributions']:6.1f} ms  "
            f"c/r {m['contributions'] / m['render']:.2f}  "
            f"visible {m['visible']:,.0f} ({100 * m['visible'] / n:.0f} %)  "
            f"evaluations {m['evaluated'] / 1e6:.1f} M"
        )
    if args.teatime:
        import bench_grouping

        room, _ = bench_grouping.room(n, 180)
        r = bench_grouping.case_teatime(room, circle_cameras(room, 180))
        print(
            f"teatime on the circle: objects per level {r['objects_per_level']}: matching {r['matching_s']:.1f} s "
            f"(contributions {r['contributions_s']:.1f} s, grouping {r['grouping_s']:.1f} s; masks "
            f"{r['mask_rendering_s_excluded']:.1f} s excluded), peak RSS {r['peak_rss_mb']:.0f} MB"
        )


if __name__ == "__main__":
    main()
