"""Regenerate the hand-checked masks of the Snow Miku scene (labels.png per held-out photo).

Every mask was made from the seeds below and then looked at, over the photo, and corrected by
adding seeds until its boundary followed the object within a few pixels at 248x186:

* the doll: OpenCV GrabCut at 2x (496x372) inside a box, with strokes of sure background
  ("bg") and sure doll ("fg") where the colour models alone went wrong;
* the wooden door: a polygon (its edges are straight), less the doll in front of it;
* the bed (the grey duvet, not the red throw on it nor the floor): GrabCut inside a box with
  strokes, saturated pixels (HSV saturation > 0.3) sure background, less the doll and door.

The label image is then reduced to 248x186 (the training resolution) by area: a pixel takes
the label that covers at least half of it, or 0. Labels: 0 none, 1 doll, 2 door, 3 bed.
``split`` marks views used while developing the method ("tune") and views never looked at
while tuning ("holdout"); both are held-out photos of the scene (never training input).

    python benchmarks/data/snowmiku_masks/make_masks.py [--data ../shared/data/snowmiku] [--sheet /tmp/masks.png]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
from PIL import Image
from scipy import ndimage

HERE = Path(__file__).resolve().parent
SIZE = (248, 186)
S = 2  # GrabCut runs at S x SIZE
LABELS = {"doll": 1, "door": 2, "bed": 3}

# Seeds, in pixels at 248x186: box (x0, y0, x1, y1); strokes are polylines [(x, y), ...] drawn
# 3 px wide (at 248x186); polygons closed.
DOLL = {
    "20240212_003919": dict(box=(62, 28, 196, 152), bg=[[(150, 30), (160, 30)], [(160, 5), (160, 25)]]),
    "20240212_003927": dict(box=(82, 0, 178, 170), bg=[[(170, 150), (178, 160)]]),
    "20240212_003936": dict(
        box=(60, 0, 170, 186),
        bg=[
            [(62, 5), (100, 8)],
            [(68, 12), (76, 48)],
            [(82, 20), (92, 52)],
            [(60, 50), (95, 56)],
            [(120, 178), (165, 180)],
            [(160, 90), (160, 135)],  # the red throw right of the doll
            [(153, 128), (165, 100)],
            [(150, 150), (166, 150)],  # the duvet below it and under the feet
            [(102, 168), (162, 168)],
            [(105, 160), (140, 160)],
        ],
    ),
    "20240212_003946": dict(
        box=(35, 0, 212, 166),
        bg=[[(40, 5), (65, 5)], [(40, 20), (60, 60)], [(70, 160), (140, 166)], [(150, 178), (200, 178)]],
    ),
    "20240212_003956": dict(
        box=(3, 0, 245, 186),
        bg=[
            [(5, 5), (40, 5), (40, 40)],
            [(235, 5), (245, 60)],
            [(5, 170), (60, 170)],
            [(3, 125), (3, 184)],  # the red throw and the duvet, bottom left
            [(10, 130), (45, 130)],
            [(45, 160), (70, 160)],
            [(100, 181), (140, 181)],  # the duvet between the feet
            [(106, 171), (134, 171)],
            [(62, 182), (73, 182)],
            [(239, 150), (239, 182)],
        ],
    ),
    "20240212_004006": dict(
        box=(78, 0, 248, 186),
        bg=[
            [(80, 5), (80, 120)],
            [(205, 3), (246, 3)],
            [(222, 9), (232, 25)],
            [(241, 8), (241, 40)],
            [(246, 5), (246, 80)],
        ],
    ),  # the dark dresser behind the head, top right
    "20240212_004014": dict(box=(35, 0, 248, 186), bg=[[(37, 5), (37, 80)], [(40, 175), (150, 180)]]),
    "20240212_004023": dict(
        box=(28, 0, 248, 186),
        bg=[[(30, 5), (30, 100)], [(238, 5), (246, 80)], [(230, 2), (247, 2)], [(232, 5), (232, 60)]],
    ),
    "20240212_004037": dict(box=(48, 36, 202, 186), bg=[[(195, 40), (200, 120)]]),
    "20240212_004053": dict(box=(94, 6, 234, 168), bg=[[(230, 10), (230, 60)]]),
    "20240212_004107": dict(box=(76, 27, 211, 161), bg=[[(200, 30), (205, 80)]]),
    "20240212_004121": dict(
        box=(100, 15, 180, 177),
        # the wall; the red throw between the doll and the door; the duvet's shadow below
        bg=[
            [(102, 20), (120, 20)],
            [(102, 40), (115, 60)],
            [(166, 95), (166, 128)],
            [(150, 172), (161, 160)],
            [(128, 170), (148, 158)],
        ],
    ),
    "20240212_004138": dict(box=(55, 8, 180, 175), bg=[[(178, 20), (178, 120)]]),
}
DOOR = {
    "20240212_003927": dict(polygon=[(170, 0), (248, 0), (248, 168), (173, 172)]),
    "20240212_003936": dict(polygon=[(168, 0), (248, 0), (248, 186), (168, 186)]),
    # the strip of wood above the doll's head (x 144-176: left of it the plain wall, right the blinds)
    "20240212_004107": dict(polygon=[(144, 0), (176, 0), (176, 115), (144, 115)]),
    # the wood from x 176-174 (the wall left of it above the doll's hood), lower down in the doll's
    # shadow to its left edge at x 162
    "20240212_004121": dict(polygon=[(176, 0), (248, 0), (248, 186), (162, 186), (162, 100), (172, 58), (174, 30)]),
    # the lower edge: where the duvet in front of the door meets its wood, from under the sleeve
    "20240212_004138": dict(polygon=[(133, 0), (242, 0), (241, 176), (213, 177), (166, 145), (133, 145)]),
}
BED = {
    "20240212_003919": dict(box=(0, 105, 225, 186), bg=[[(2, 115), (40, 120)]]),
    "20240212_003927": dict(box=(0, 60, 175, 186), bg=[]),
    "20240212_003936": dict(box=(0, 35, 170, 186), bg=[]),
    "20240212_004053": dict(box=(0, 110, 248, 186), bg=[]),
    "20240212_004107": dict(box=(0, 110, 225, 186), bg=[]),
    "20240212_004121": dict(box=(0, 40, 215, 186), bg=[]),
}
TUNE = {
    "20240212_003919",
    "20240212_003936",
    "20240212_003956",
    "20240212_004014",
    "20240212_004037",
    "20240212_004107",
    "20240212_004138",
}


def _strokes(mask: np.ndarray, strokes, value: int) -> None:
    for line in strokes:
        pts = np.round(np.asarray(line, np.float64) * S).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(mask, [pts], False, int(value), thickness=3 * S)


def grabcut(photo: np.ndarray, seed: dict, sure_bg: np.ndarray | None = None) -> np.ndarray:
    """(2H, 2W) bool mask from a box and strokes."""
    h, w = photo.shape[:2]
    x0, y0, x1, y1 = (int(round(b * S)) for b in seed["box"])
    m = np.full((h, w), cv2.GC_BGD, np.uint8)
    m[y0:y1, x0:x1] = cv2.GC_PR_FGD
    _strokes(m, seed.get("bg", []), cv2.GC_BGD)
    _strokes(m, seed.get("fg", []), cv2.GC_FGD)
    if sure_bg is not None:
        m[sure_bg] = cv2.GC_BGD
    bgd, fgd = np.zeros((1, 65)), np.zeros((1, 65))
    cv2.setRNGSeed(0)
    cv2.grabCut(np.ascontiguousarray(photo[:, :, ::-1]), m, None, bgd, fgd, 8, cv2.GC_INIT_WITH_MASK)
    return (m == cv2.GC_FGD) | (m == cv2.GC_PR_FGD)


def whole(mask: np.ndarray) -> np.ndarray:
    """The largest connected part of a mask with its holes filled (the doll is one blob: eyes and mouth are its)."""
    n, comp = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return mask
    keep = comp == 1 + int(np.argmax(np.bincount(comp.ravel())[1:]))
    return ndimage.binary_fill_holes(keep)


def polygon(shape, pts) -> np.ndarray:
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [np.round(np.asarray(pts, np.float64) * S).astype(np.int32)], 1)
    return m.astype(bool)


def labels_of(photo: np.ndarray, name: str) -> np.ndarray:
    """(186, 248) uint8 label image of one photo (photo at 2x)."""
    shape = photo.shape[:2]
    lab = np.zeros(shape, np.uint8)
    doll = whole(grabcut(photo, DOLL[name])) if name in DOLL else np.zeros(shape, bool)
    if name in DOOR:
        lab[polygon(shape, DOOR[name]["polygon"]) & ~doll] = LABELS["door"]
    if name in BED:
        hsv = cv2.cvtColor(photo, cv2.COLOR_RGB2HSV)  # the duvet is grey: saturated pixels (floor, red throw) are not
        bed = grabcut(photo, BED[name], sure_bg=doll | (lab == LABELS["door"]) | (hsv[..., 1] > 0.3 * 255))
        lab[bed & ~doll & (lab == 0)] = LABELS["bed"]
    lab[doll] = LABELS["doll"]
    onehot = np.stack([lab == k for k in range(4)]).astype(np.float32)
    area = np.stack([cv2.resize(o, SIZE, interpolation=cv2.INTER_AREA) for o in onehot])
    out = area.argmax(0).astype(np.uint8)
    out[area.max(0) < 0.5] = 0
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, default=HERE.parents[2].parent / "shared" / "data" / "snowmiku")
    p.add_argument("--out", type=Path, default=HERE)
    p.add_argument("--sheet", type=Path, help="also write a contact sheet of the outlines (PNG)")
    args = p.parse_args(argv)
    names = sorted(set(DOLL) | set(DOOR) | set(BED))
    index, tiles = {}, []
    for name in names:
        full = Image.open(args.data / "images" / f"{name}.jpg").convert("RGB")
        photo = np.asarray(full.resize((SIZE[0] * S, SIZE[1] * S), Image.LANCZOS))
        lab = labels_of(photo, name)
        Image.fromarray(lab).save(args.out / f"{name}.png", optimize=True)
        index[name] = {
            "objects": [o for o, k in LABELS.items() if (lab == k).any()],
            "split": "tune" if name in TUNE else "holdout",
        }
        if args.sheet is not None:
            small = np.asarray(full.resize(SIZE, Image.LANCZOS)).copy()
            big = cv2.resize(small, (SIZE[0] * 3, SIZE[1] * 3), interpolation=cv2.INTER_NEAREST)
            for k, colour in ((1, (255, 0, 80)), (2, (255, 255, 0)), (3, (0, 255, 255))):
                m = cv2.resize((lab == k).astype(np.uint8), (SIZE[0] * 3, SIZE[1] * 3), interpolation=cv2.INTER_NEAREST)
                cnt, _ = cv2.findContours(m, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
                cv2.drawContours(big, cnt, -1, colour, 1)
            cv2.putText(big, name[9:], (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1)
            tiles.append(big)
    meta = {"size": list(SIZE), "labels": LABELS, "views": index}
    (args.out / "masks.json").write_text(json.dumps(meta, indent=1) + "\n")
    if args.sheet is not None:
        while len(tiles) % 2:
            tiles.append(np.zeros_like(tiles[0]))
        rows = [np.concatenate(tiles[i : i + 2], 1) for i in range(0, len(tiles), 2)]
        Image.fromarray(np.concatenate(rows, 0)).save(args.sheet)
    print(f"{len(names)} label images in {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
