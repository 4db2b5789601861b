"""Plug in your own vision-language model: any object with describe(images, prompt) -> str.

    python examples/own_vlm.py                                   # offline, with a STAND-IN (not a VLM)
    python examples/own_vlm.py --vlm-url http://localhost:11434/v1 --vlm-model qwen2.5vl:7b   # Ollama
    python examples/own_vlm.py --vlm-url http://localhost:8000/v1 --vlm-model Qwen/Qwen2.5-VL-7B-Instruct  # vLLM
    python examples/own_vlm.py --vlm-api gemini --vlm-model gemini-2.0-flash     # key in GEMINI_API_KEY
    python examples/own_vlm.py --from-env                        # EXTRINSPLAT_VLM_URL / _MODEL / _API_KEY

extrinsplat asks a VLM for five nouns per object, shown the object's key views (the views where
its mask is largest) with its mask outlined in green. The VLM is anything with

    class MyVLM:
        model = "my-model-v1"                  # names its answers in the cache
        def describe(self, images, prompt):    # images: JPEG/PNG bytes or (H, W, 3) uint8 arrays
            return my_api.chat(prompt, images) # e.g. "plush doll/doll/toy/snowman/figure"

(FunctionVLM below wraps a plain function the same way), or one of the HTTP clients of
extrinsplat.semantics: OpenAICompatibleVLM (OpenAI, vLLM, Ollama's /v1, llama.cpp server,
LM Studio), GeminiVLM (Gemini's native API), OllamaVLM (Ollama's /api/chat). Keys come from the
environment (EXTRINSPLAT_VLM_API_KEY, or the provider's own variable for its own host), never
from the command line.

The script builds the index of a small synthetic scene (ground-truth masks, as in
query_scene.py) with nouns from your VLM, through build_scene_index(..., vlm=...): every answer
is cached in OUT/index/vlm_cache/, so a run that stops resumes without asking again. It then
asks once more through ask_hypotheses with the same cache (no request reaches the VLM), shows
one raw answer and how parse_nouns reads it, and runs a query with the VLM's nouns.

Without --vlm-model or --from-env the VLM is a STAND-IN that understands nothing: it finds the
green outline in each image and names the mean colour inside it ("blue object/blue thing/...").
It is there so that the plumbing runs offline; its nouns are colours, not objects.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

import extrinsplat as xs
from extrinsplat.build import PipelineError, open_built
from extrinsplat.io.files import write_atomically
from extrinsplat.semantics import (
    DEFAULT_PROMPT,
    GeminiVLM,
    OllamaVLM,
    OpenAICompatibleVLM,
    VLMCache,
    VLMError,
    ask_hypotheses,
    parse_nouns,
    vlm_from_env,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from query_scene import add_synthetic_options, build_synthetic_index, prepare_out

CLIENTS = {"openai": OpenAICompatibleVLM, "gemini": GeminiVLM, "ollama": OllamaVLM}


class FunctionVLM:
    """Any Python function f(images, prompt) -> str as a VLM (a local model, another client
    library, ...). `model` names its answers in the cache: change it when the function changes.
    Counts its calls, so the script can show what the cache saved."""

    def __init__(self, function, model: str):
        self.function, self.model, self.calls = function, model, 0

    def describe(self, images, prompt: str) -> str:
        self.calls += 1
        return self.function(images, prompt)


class Counting:
    """A VLM that counts the requests passed on to another one (keeps its `model` name and URL,
    so the cache keys are the wrapped client's)."""

    def __init__(self, vlm):
        self.vlm, self.calls = vlm, 0
        self.model = getattr(vlm, "model", type(vlm).__name__)
        self.base_url = getattr(vlm, "base_url", None)

    def describe(self, images, prompt: str) -> str:
        self.calls += 1
        return self.vlm.describe(images, prompt)

    def __repr__(self) -> str:
        return repr(self.vlm)


# -- the stand-in -------------------------------------------------------------------------------


def as_array(image) -> np.ndarray:
    """(H, W, 3) uint8 from JPEG/PNG bytes or an array."""
    if isinstance(image, (bytes, bytearray)):
        with Image.open(io.BytesIO(image)) as im:
            return np.asarray(im.convert("RGB"))
    return np.asarray(image, np.uint8)


def outlined_colour(image: np.ndarray) -> np.ndarray | None:
    """Median RGB in [0, 1] of the pixels enclosed by the bright green outline (away from the
    outline itself when the object is wide enough), None if there is no outline."""
    rgb = image.astype(np.int16)
    green = (rgb[..., 1] > 180) & (rgb[..., 0] < 110) & (rgb[..., 2] < 110)  # JPEG blurs pure (0, 255, 0)
    contours, _ = cv2.findContours(green.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    filled = np.zeros(green.shape, np.uint8)
    cv2.drawContours(filled, contours, -1, 1, thickness=-1)
    for width in (5, 3, 1):  # thin objects: get closer to the outline
        near = cv2.dilate(green.astype(np.uint8), np.ones((width, width), np.uint8)).astype(bool)
        inside = filled.astype(bool) & ~near
        if inside.sum() >= 4:
            return np.median(image[inside], axis=0) / 255.0
    return None


def colour_name(rgb: np.ndarray) -> str:
    """A basic colour name for an RGB colour in [0, 1]."""
    hsv = cv2.cvtColor(np.float32(rgb).reshape(1, 1, 3), cv2.COLOR_RGB2HSV)[0, 0]  # H in degrees, S, V in [0, 1]
    hue, sat, val = float(hsv[0]), float(hsv[1]), float(hsv[2])
    if val < 0.15:
        return "black"
    if sat < 0.2:
        return "white" if val > 0.8 else "grey"
    if 10 <= hue < 45 and val < 0.6:
        return "brown"
    for limit, name in ((15, "red"), (45, "orange"), (70, "yellow"), (160, "green"), (200, "cyan"), (260, "blue"),
                        (300, "purple"), (345, "pink")):  # fmt: skip
        if hue < limit:
            return name
    return "red"


def stand_in_answer(images, prompt: str) -> str:
    """What the stand-in says: the colour inside the green outline, as five 'nouns'."""
    colours = [c for c in (outlined_colour(as_array(im)) for im in images) if c is not None]
    if not colours:  # an outline with nothing inside it
        return "thin object/thin thing/object/thing/item"
    name = colour_name(np.median(colours, axis=0))
    return f"{name} object/{name} thing/{name} item/object/thing"


# -- the script ---------------------------------------------------------------------------------


def make_vlm(args):
    """(the VLM, a line saying what it is)."""
    if args.vlm_model:
        vlm = CLIENTS[args.vlm_api or "openai"](model=args.vlm_model, base_url=args.vlm_url)
        return vlm, f"{vlm!r}"
    if args.from_env:
        vlm = vlm_from_env()
        if vlm is None:
            raise ValueError("--from-env: EXTRINSPLAT_VLM_URL / EXTRINSPLAT_VLM_MODEL are not set")
        return vlm, f"{vlm!r} (from the environment)"
    vlm = FunctionVLM(stand_in_answer, model="stand-in: colour inside the green outline")
    return vlm, "STAND-IN, not a VLM: it names the colour inside the green outline (pass --vlm-model to use a real one)"


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--out", type=Path, default=Path("out/own_vlm"), help="output folder (default: %(default)s)")
    p.add_argument(
        "--overwrite", action="store_true", help="write into a non-empty --out (a finished build there is reused)"
    )
    p.add_argument("--vlm-url", help="base URL of the server (default for --vlm-api openai: https://api.openai.com/v1)")
    p.add_argument("--vlm-model", help="model name the server knows; without it the stand-in answers")
    p.add_argument("--vlm-api", choices=sorted(CLIENTS), help="which API the server speaks (default: openai)")
    p.add_argument(
        "--from-env", action="store_true", help="the VLM that EXTRINSPLAT_VLM_* in the environment describes"
    )
    p.add_argument(
        "--queries", help="comma-separated query texts (default: the first noun of the largest object, and 'giraffe')"
    )
    add_synthetic_options(p)
    args = p.parse_args(argv)
    if (args.vlm_url or args.vlm_api) and not args.vlm_model:
        p.error("--vlm-model is required with --vlm-url / --vlm-api")
    if args.from_env and args.vlm_model:
        p.error("give --vlm-model or --from-env, not both")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    out: Path = args.out
    problem = prepare_out(out, args.overwrite)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    try:
        vlm, what = make_vlm(args)
        counted = Counting(vlm)
        print(f"VLM: {what}")
        folder = out / "index"
        build_synthetic_index(
            folder,
            n_objects=args.objects,
            gaussians_per_object=args.gaussians_per_object,
            n_views=args.synthetic_views,
            size=args.size,
            seed=args.seed,
            vlm=counted,
        )
        hypotheses = json.loads((folder / "hypotheses.json").read_text())
        cache = VLMCache(folder / "vlm_cache")
        print(
            f"build: {len(hypotheses)} objects described, {counted.calls} requests to the VLM, "
            f"{len(cache)} answers cached in {cache.directory}"
        )
        for oid, nouns in hypotheses.items():
            print(f"  {oid:<7} {' / '.join(nouns)}")

        # The same question again, through ask_hypotheses and the cache: nothing reaches the VLM.
        views = json.loads((folder / "keyviews" / "keyviews.json").read_text())

        def key_views(oid: str) -> list[bytes]:
            return [(folder / "keyviews" / name).read_bytes() for name in views.get(oid, [])]

        before = counted.calls
        again = ask_hypotheses(list(hypotheses), counted, key_views, 5, cache=cache)
        same = sum(again.hypotheses.get(o) == n for o, n in hypotheses.items())
        print(
            f"asked again with the cache: {counted.calls - before} requests, "
            f"{same} of {len(hypotheses)} answers identical"
        )

        # One raw answer, and what parse_nouns makes of it.
        first = next(iter(hypotheses))
        raw = counted.describe(key_views(first), DEFAULT_PROMPT)
        print(f"prompt: {DEFAULT_PROMPT}")
        print(
            f"raw answer for {first} ({len(key_views(first))} key views): {raw!r} -> parse_nouns: {parse_nouns(raw, 5)}"
        )

        built = open_built(folder)
        sizes = dict(zip(built.index.object_ids, built.index.sizes()))
        wholes = [o for o in hypotheses if o.startswith("L0_")] or list(hypotheses)
        largest = max(wholes, key=lambda o: sizes[o])
        texts = [t.strip() for t in args.queries.split(",")] if args.queries else [hypotheses[largest][0], "giraffe"]
        for sel in xs.query(built.index, texts, built.encoder):
            found = (
                ", ".join(f"{o} {s:.3f} ({n!r})" for o, s, n in zip(sel.object_ids, sel.scores, sel.nouns))
                or "no object"
            )
            print(f"query {sel.text!r}: {found}; {len(sel.gaussians):,} Gaussians")
    except VLMError as e:
        print(f"error: the VLM failed: {e}", file=sys.stderr)
        return 2
    except (PipelineError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    summary = {"vlm": what, "requests": counted.calls, "cached": len(cache), "hypotheses": hypotheses, "queries": texts}
    data = json.dumps(summary, indent=1).encode()
    write_atomically(out / "own_vlm.json", lambda f: f.write(data), overwrite=True)
    print(
        f"index, key views, answers and contact sheet in {folder} (open index.html); summary in {out / 'own_vlm.json'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
