"""The documentation stays true to the code.

- docs/api.md documents every exported name, and only names that exist, with signature blocks
  that match the code (docs/make_api.py --check);
- every relative link in docs/*.md and README.md points to an existing file (and heading);
- every `extrinsplat` command of docs/quickstart.md parses with the real argument parser, and
  the blocks marked `<!-- run: kitchen -->` run, in page order, on a tiny synthetic scene laid
  out as the page describes (the VLM ones against a local server speaking the OpenAI API).
"""

from __future__ import annotations

import importlib.util
import json
import re
import shlex
from pathlib import Path

import numpy as np
import pytest

from helpers import ChatServer, write_inria_scene

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"


def _load_make_api():
    spec = importlib.util.spec_from_file_location("make_api", DOCS / "make_api.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


make_api = _load_make_api()


# ------------------------------------------------------------------------------ api.md


def test_api_md_documents_every_exported_name_with_current_signatures():
    assert make_api.problems((DOCS / "api.md").read_text(encoding="utf-8")) == []


def test_the_api_check_finds_a_missing_name_an_unknown_name_a_wrong_alias_and_a_stale_block():
    text = (DOCS / "api.md").read_text(encoding="utf-8")
    without = text.replace("<!-- api: extrinsplat.edit.tint -->", "")
    assert "extrinsplat.edit.tint: exported but not documented" in make_api.problems(without)
    unknown = text + "\n<!-- api: extrinsplat.edit.no_such_function -->\n"
    assert any("no_such_function" in p for p in make_api.problems(unknown))
    alias = text.replace(
        "<!-- api: extrinsplat.load_index -->", "<!-- api: extrinsplat.load_index, extrinsplat.load_ply -->"
    )
    assert any("not the same object" in p for p in make_api.problems(alias))
    stale = text.replace(
        "remove(g: Gaussians, ids) -> Gaussians", "remove(g: Gaussians, ids, everything=True) -> Gaussians"
    )
    assert stale != text and make_api.problems(stale) == ["signature blocks are stale: run python docs/make_api.py"]


def test_every_exported_name_resolves_and_edit_pipeline_names_are_their_own():
    names = make_api.exported_names()
    assert "extrinsplat.edit.remove" in names and "extrinsplat.build.pipeline.build_scene_index" in names
    assert (
        "extrinsplat.edit.np" not in names and "extrinsplat.build.pipeline.load_ply" not in names
    )  # imports are not exports
    for name in names:
        make_api.resolve(name)


# ------------------------------------------------------------------------------ links

LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def _prose(text: str) -> str:
    """The text without fenced code blocks and inline code (their brackets are not links)."""
    text = re.sub(r"^```.*?^```", "", text, flags=re.M | re.S)
    return re.sub(r"`[^`\n]*`", "", text)


def github_anchor(heading: str) -> str:
    """The anchor GitHub gives a heading: lowercase, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*_]|\[([^\]]*)\]\([^)]*\)", r"\1", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text, flags=re.UNICODE)
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    text = re.sub(r"^```.*?^```", "", path.read_text(encoding="utf-8"), flags=re.M | re.S)
    out, seen = set(), {}
    for heading in re.findall(r"^#{1,6}\s+(.+?)\s*#*\s*$", text, flags=re.M):
        slug = github_anchor(heading)
        n = seen.get(slug, 0)
        out.add(slug if n == 0 else f"{slug}-{n}")
        seen[slug] = n + 1
    return out


def broken_links(path: Path) -> list[str]:
    """'target (why)' for every relative link of a Markdown file that leads nowhere."""
    out = []
    for target in LINK.findall(_prose(path.read_text(encoding="utf-8"))):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, flags=re.I):  # http:, https:, mailto:
            continue
        file_part, _, anchor = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        if not dest.exists():
            out.append(f"{target} (no such file)")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            out.append(f"{target} (no heading #{anchor})")
    return out


@pytest.mark.parametrize("page", sorted(DOCS.glob("*.md")) + [REPO / "README.md"], ids=lambda p: p.name)
def test_relative_links_point_to_existing_files(page):
    assert broken_links(page) == []


def test_the_link_check_finds_broken_links_and_ignores_code(tmp_path):
    (tmp_path / "there.md").write_text("# A `Heading`, here\n\n## Twice\n\n## Twice\n")
    page = tmp_path / "page.md"
    page.write_text(
        "[ok](there.md) [anchor](there.md#a-heading-here) [second](there.md#twice-1) [web](https://example.com/x)\n"
        "[gone](missing.md) [bad anchor](there.md#nowhere) ![img](images/none.png)\n"
        "`W[v](g)` and\n```\n[not a link](nowhere.md)\n```\n"
    )
    assert broken_links(page) == [
        "missing.md (no such file)",
        "there.md#nowhere (no heading #nowhere)",
        "images/none.png (no such file)",
    ]


# ------------------------------------------------------------------------- quickstart

BLOCK = re.compile(r"(?:^<!-- (?P<mark>[^>]*?) -->\n)?^```(?P<lang>\w*)\n(?P<body>.*?)^```", re.M | re.S)


def quickstart_blocks() -> list[tuple[str, str, str]]:
    """(marker, language, body) of every fenced block of docs/quickstart.md, in page order."""
    text = (DOCS / "quickstart.md").read_text(encoding="utf-8")
    return [(m.group("mark") or "", m.group("lang"), m.group("body")) for m in BLOCK.finditer(text)]


def shell_commands(body: str) -> list[str]:
    """The commands of a bash block: comments dropped, backslash continuations joined."""
    joined = re.sub(r"\\\n\s*", " ", body)
    return [
        line.split(" #")[0].strip()
        for line in joined.splitlines()
        if line.strip() and not line.lstrip().startswith("#")
    ]


def test_every_quickstart_command_parses_with_the_real_options():
    from extrinsplat.cli.app import build_parser

    parser = build_parser()
    commands = [c for mark, lang, body in quickstart_blocks() if lang == "bash" for c in shell_commands(body)]
    ours = [c for c in commands if c.startswith("extrinsplat ")]
    assert len(ours) >= 10
    for command in ours:
        parser.parse_args(shlex.split(command)[1:])  # SystemExit (a failure) on an unknown option
    others = {c.split()[0] for c in commands if not c.startswith("extrinsplat ")}
    assert others <= {"python3", ".venv/bin/pip", "source", "echo"}, others


def test_quickstart_marks_only_known_actions():
    marks = {mark for mark, _, _ in quickstart_blocks() if mark}
    assert marks <= {"check: cli", "run: kitchen", "run: kitchen, vlm", "write: nouns.json"}, marks
    langs = {lang for mark, lang, _ in quickstart_blocks() if mark.startswith("run")}
    assert langs == {"bash", "python"}


def run_shell_block(body: str, capsys) -> str:
    """Run a bash block of the page in-process: `extrinsplat ...` through cli.main, `echo 'X' > F`
    as written; anything else is an error (the page may only show commands the test runs)."""
    from extrinsplat.cli.app import main

    printed = []
    for command in shell_commands(body):
        echo = re.fullmatch(r"echo '([^']*)' > (\S+)", command)
        if echo:
            Path(echo.group(2)).write_text(echo.group(1) + "\n")
            continue
        assert command.startswith("extrinsplat "), command
        rc = main(shlex.split(command)[1:])
        out = capsys.readouterr()
        assert rc == 0, f"{command}\n{out.out}\n{out.err}"
        printed.append(out.out)
    return "".join(printed)


@pytest.mark.slow
def test_the_quickstart_runs_on_a_synthetic_kitchen(tmp_path, monkeypatch, capsys):
    pytest.importorskip("onnxruntime")
    for name in ("EXTRINSPLAT_VLM_API", "EXTRINSPLAT_VLM_URL", "EXTRINSPLAT_VLM_MODEL", "EXTRINSPLAT_VLM_API_KEY"):
        monkeypatch.delenv(name, raising=False)
    # the layout of the quickstart: output/kitchen (PLY, cameras.json, cfg_args naming the source), data/kitchen
    write_inria_scene(
        tmp_path, source="data/kitchen", output="output/kitchen", early_iteration=False, nouns=False, resolution=False
    )
    monkeypatch.chdir(tmp_path)
    server = ChatServer("mug/cup/coffee mug/teacup/beaker")
    printed, ran = [], []
    try:
        for mark, lang, body in quickstart_blocks():
            if mark == "write: nouns.json":
                from extrinsplat.semantics.hypotheses import validate_hypotheses

                validate_hypotheses(json.loads(body), "nouns.json")
                Path("nouns.json").write_text(body)
                continue
            if not mark.startswith("run: kitchen"):
                continue
            if "vlm" in mark:
                assert "http://localhost:11434/v1" in body
                body = body.replace("http://localhost:11434/v1", server.url)
            if lang == "bash":
                printed.append(run_shell_block(body, capsys))
            else:
                exec(compile(body, "quickstart.md", "exec"), {"__name__": "__quickstart__"})
                printed.append(capsys.readouterr().out)
            ran.append(lang)
    finally:
        server.close()
    assert ran.count("bash") >= 6 and ran.count("python") == 3
    # the two VLM blocks asked each object once, with its key views: one answer cached per request
    cached = [p for idx in ("kitchen_idx", "kitchen_vlm_idx") for p in (tmp_path / idx / "vlm_cache").glob("*/*.json")]
    assert len(server.requests) == len(cached) > 0
    assert all(r == ("/v1/chat/completions", "qwen2.5vl:7b", r[2]) and 1 <= r[2] <= 3 for r in server.requests)
    out = "".join(printed)
    # What the page says the commands print and write.
    assert "1,125 Gaussians, SH degree 0" in out
    # the printed example of step 4 (scores may differ in the last digit between machines)
    assert re.search(
        r"'coffee cup': 1 object, (\d+) Gaussians \(rule relative\)\n  L0_1 +0\.8\d\d  margin \+0\.\d+  coffee mug ",
        out,
    )
    assert re.search(
        r"'mug handle': 2 objects, (\d+) Gaussians \(rule relative\)\n  L1_2 +1\.000  margin \+0\.\d+  mug handle .*\n"
        r"  L0_1 +0\.8\d\d  margin \+0\.\d+  mug ",
        out,
    )
    assert "'mug handle': 1 object" in out  # --top-k 1
    query_dir = tmp_path / "kitchen_idx" / "queries"
    for name in ("ids.npy", "ids.txt", "selection.json"):
        for folder in (query_dir / "coffee_cup", query_dir / "mug_handle", tmp_path / "handle_only" / "mug_handle"):
            assert (folder / name).is_file(), folder / name
    assert len(list((query_dir / "coffee_cup").glob("*_highlight.png"))) == 1
    from extrinsplat import load_ply

    whole = load_ply(tmp_path / "output" / "kitchen" / "point_cloud" / "iteration_30000" / "point_cloud.ply")
    mug = np.load(query_dir / "coffee_cup" / "ids.npy")
    handle = np.load(tmp_path / "handle_only" / "mug_handle" / "ids.npy")
    assert np.array_equal(np.load(query_dir / "mug_handle" / "ids.npy"), mug)  # the union is the whole mug
    assert 0 < len(handle) < len(mug) and np.isin(handle, mug).mean() > 0.9  # the part lies in its whole
    blue = load_ply(tmp_path / "kitchen_blue_handle.ply")
    changed = np.flatnonzero(np.any(blue.sh != whole.sh, axis=(1, 2)))
    assert np.array_equal(changed, handle)  # --top-k 1 recoloured the handle alone
    assert len(load_ply(tmp_path / "kitchen_no_mug.ply")) == len(whole) - len(mug)
    assert len(load_ply(tmp_path / "no_mug.ply")) == len(whole) - len(mug)
    for name in (
        "kitchen_blue_handle.ply",
        "kitchen_mug_up.ply",
        "blue_handle.ply",
        "coffee_cup.png",
        "kitchen.index.npz",
    ):
        assert (tmp_path / name).is_file(), name
    for name in (
        "index.npz",
        "encoder.json",
        "index.html",
        "hypotheses.json",
        "groups.npz",
        "keyviews",
        "vlm_cache",
        "timings.json",
        "manifest.json",
        "scene.json",
        "contact_sheet",
    ):
        assert (tmp_path / "kitchen_idx" / name).exists(), name  # the table of "Where the outputs are"
    assert json.loads((tmp_path / "kitchen_idx" / "hypotheses.json").read_text())["L1_2"] == ["mug handle", "handle"]


def test_the_contributions_example_of_concepts_prints_what_its_comments_say(capsys):
    """The worked example in concepts.md: every printed value its comments show is printed."""
    text = (DOCS / "concepts.md").read_text(encoding="utf-8")
    block = next(
        body
        for mark, lang, body in [(m.group("mark"), m.group("lang"), m.group("body")) for m in BLOCK.finditer(text)]
        if lang == "python" and "xs.contributions" in body
    )
    exec(compile(block, "concepts.md", "exec"), {"__name__": "__concepts__"})
    printed = capsys.readouterr().out
    shown = [
        c.split(":")[0].strip()
        for c in re.findall(r"#\s?(.*)$", block, flags=re.M)
        if c.lstrip().startswith(("[", "("))
    ]
    assert len(shown) >= 6
    for value in shown:
        assert value in printed, value


def test_the_documentation_map_links_every_page():
    linked = {t.partition("#")[0] for t in LINK.findall(_prose((DOCS / "index.md").read_text(encoding="utf-8")))}
    pages = {p.name for p in DOCS.glob("*.md")} - {"index.md"}
    assert pages <= linked, sorted(pages - linked)
