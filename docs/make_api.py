"""Regenerate the signature blocks of docs/api.md from the code.

    python docs/make_api.py            # rewrites the blocks in docs/api.md
    python docs/make_api.py --check    # exit 1 when a block is stale, a target is unknown, or an
                                       # exported name is not documented
    python docs/make_api.py --missing  # list the exported names api.md does not document yet

The descriptions in api.md are written by hand. Each entry has a marker line

    <!-- api: extrinsplat.masks.select_by_prompt, extrinsplat.select_by_prompt -->

followed by a ```python block that this script owns: the signature of the first name
(inspect.signature; a class shows its constructor and public methods, a constant its value,
a module its public names). Further names on the marker line are aliases of the same object
(re-exports), documented by the same entry.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import importlib
import inspect
import os
import re
import sys
import textwrap
import types
from pathlib import Path

HERE = Path(__file__).resolve().parent
API_MD = HERE / "api.md"
WIDTH = 96

# The modules whose public names api.md must document: their __all__, or else the functions
# and classes they define whose names do not start with "_".
MODULES = (
    "extrinsplat",
    "extrinsplat.io",
    "extrinsplat.masks",
    "extrinsplat.grouping",
    "extrinsplat.semantics",
    "extrinsplat.index",
    "extrinsplat.evaluation",
    "extrinsplat.evaluation.lerf",
    "extrinsplat.evaluation.scannet",
    "extrinsplat.edit",
    "extrinsplat.build.pipeline",
    "extrinsplat.viewer",
    "extrinsplat.hub",
)

MARKER = re.compile(r"^<!-- api: (?P<names>[\w., ]+?) -->[ \t]*\n(?:```python\n.*?\n```\n)?", re.M | re.S)


# ----------------------------------------------------------------------------- names


def public_names(module: types.ModuleType) -> list[str]:
    """The names a module exports (its __all__, else what it defines without a leading _)."""
    if hasattr(module, "__all__"):
        return list(module.__all__)
    return [
        n
        for n, v in vars(module).items()
        if not n.startswith("_")
        and (inspect.isfunction(v) or inspect.isclass(v))
        and getattr(v, "__module__", None) == module.__name__
    ]


def exported_names() -> list[str]:
    """Every qualified public name of MODULES, e.g. "extrinsplat.masks.load_label_folders"."""
    out = []
    for name in MODULES:
        module = importlib.import_module(name)
        out += [f"{name}.{n}" for n in public_names(module)]
    return out


def resolve(qualified: str):
    """The object a qualified name refers to; ValueError naming it when there is none."""
    module_name, _, attr = qualified.rpartition(".")
    try:
        module = importlib.import_module(module_name)
    except ImportError:
        raise ValueError(f"{qualified}: no module {module_name}") from None
    if not hasattr(module, attr):
        try:
            return importlib.import_module(qualified)
        except ImportError:
            raise ValueError(f"{qualified}: {module_name} has no attribute {attr!r}") from None
    return getattr(module, attr)


def entries(text: str) -> list[list[str]]:
    """The name lists of the markers of an api.md text, in order."""
    return [[n.strip() for n in m.group("names").split(",") if n.strip()] for m in MARKER.finditer(text)]


# ------------------------------------------------------------------------- signatures


def _default(value) -> str:
    from extrinsplat.raster import GSPLAT, INRIA

    if value is INRIA:
        return "INRIA"
    if value is GSPLAT:
        return "GSPLAT"
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        try:
            if value == type(value)():
                return f"{type(value).__name__}()"
        except TypeError:
            pass
    if inspect.isbuiltin(value) or inspect.isfunction(value):
        return f"{value.__module__}.{value.__name__}"
    return repr(value)


def _annotation(a) -> str:
    text = a if isinstance(a, str) else inspect.formatannotation(a)
    return text.replace("'", "").replace('"', "")  # forward references: 'Camera' -> Camera


def _params(fn, owner=None) -> tuple[list[str], str]:
    """(parameter strings, return annotation) of a callable, `self` and private fields left out."""
    sig = inspect.signature(fn)
    factories = {}
    if owner is not None and dataclasses.is_dataclass(owner):
        factories = {
            f.name: f.default_factory for f in dataclasses.fields(owner) if f.default_factory is not dataclasses.MISSING
        }
    out, star_done = [], False
    for p in sig.parameters.values():
        if p.name in ("self", "cls") or p.name.startswith("_"):
            continue
        if p.kind is p.KEYWORD_ONLY and not star_done:
            out.append("*")
            star_done = True
        if p.kind is p.VAR_POSITIONAL:
            star_done = True
            text = f"*{p.name}"
        elif p.kind is p.VAR_KEYWORD:
            text = f"**{p.name}"
        else:
            text = p.name
        if p.annotation is not p.empty:
            text += f": {_annotation(p.annotation)}"
        if p.name in factories:
            text += f" = {factories[p.name].__name__}()"
        elif p.default is not p.empty:
            text += f" = {_default(p.default)}" if p.annotation is not p.empty else f"={_default(p.default)}"
        out.append(text)
    ret = "" if sig.return_annotation is sig.empty else f" -> {_annotation(sig.return_annotation)}"
    return out, ret


def _call(prefix: str, params: list[str], ret: str, indent: str = "") -> list[str]:
    """`prefix(params) -> ret`, one parameter per line when it does not fit WIDTH."""
    one = f"{indent}{prefix}({', '.join(params)}){ret}"
    if len(one) <= WIDTH or not params:
        return [one]
    return [f"{indent}{prefix}("] + [f"{indent}    {p}," for p in params] + [f"{indent}){ret}"]


def _members(cls) -> list[tuple[str, object]]:
    """Public methods and properties of a class and of its bases in extrinsplat, own ones first."""
    seen, out = set(), []
    for klass in cls.__mro__:
        if klass is object or not klass.__module__.startswith("extrinsplat"):
            continue
        for name, value in vars(klass).items():
            if name.startswith("_") or name in seen:
                continue
            if isinstance(
                value, (property, functools.cached_property, classmethod, staticmethod)
            ) or inspect.isfunction(value):
                seen.add(name)
                out.append((name, value))
    return out


def _class_block(cls) -> list[str]:
    bases = [b.__name__ for b in cls.__bases__ if b is not object]
    is_protocol = any(b.__name__ in ("Protocol", "Generic") for b in cls.__mro__[1:])
    if issubclass(cls, BaseException):
        return [f"class {cls.__name__}({', '.join(bases)})"]
    lines = []
    if is_protocol:
        lines.append(f"class {cls.__name__}(Protocol)")
        for name, a in getattr(cls, "__annotations__", {}).items():
            lines.append(f"    {name}: {_annotation(a)}")
    else:
        params, _ = _params(cls, owner=cls)
        lines += _call(f"class {cls.__name__}", params, "")
    for name, value in _members(cls):
        if isinstance(value, (property, functools.cached_property)):
            ret = inspect.signature(value.fget if isinstance(value, property) else value.func).return_annotation
            lines.append(
                f"    .{name}" + ("" if ret is inspect.Signature.empty else f": {_annotation(ret)}") + "  # property"
            )
            continue
        fn = value.__func__ if isinstance(value, (classmethod, staticmethod)) else value
        params, ret = _params(fn)
        kind = (
            "classmethod "
            if isinstance(value, classmethod)
            else "staticmethod "
            if isinstance(value, staticmethod)
            else ""
        )
        lines += _call(f"{kind}.{name}", params, ret, indent="    ")
    return lines


def _constant_block(name: str, value) -> list[str]:
    if isinstance(value, str):
        chunks = textwrap.wrap(value, WIDTH - 8, drop_whitespace=False)
        return [f"{name}: str = ("] + [f"    {c!r}" for c in chunks] + [")"]
    text = f"{name} = {value!r}"
    if len(text) <= WIDTH:
        return [text]
    if isinstance(value, dict):  # one item a line
        return [f"{name} = {{"] + [f"    {k!r}: {v!r}," for k, v in value.items()] + ["}"]
    head, _, rest = text.partition("(")
    return [f"{head}("] + [f"    {p}," for p in rest[:-1].split(", ")] + [")"]


def signature_block(qualified: str) -> str:
    """The ```python block of one entry (without the marker line)."""
    obj = resolve(qualified)
    short = qualified.rpartition(".")[2]
    if isinstance(obj, types.ModuleType):
        names = public_names(obj)
        lines = [f"import {obj.__name__}  # {len(names)} public names:"]
        lines += ["# " + line for line in textwrap.wrap(", ".join(names), WIDTH - 2)]
    elif inspect.isclass(obj):
        lines = _class_block(obj)
    elif callable(obj):
        params, ret = _params(obj)
        lines = _call(short, params, ret)
    else:
        lines = _constant_block(short, obj)
    return "```python\n" + "\n".join(lines) + "\n```\n"


def render(text: str) -> str:
    """api.md with every signature block regenerated."""

    def one(m: re.Match) -> str:
        names = [n.strip() for n in m.group("names").split(",") if n.strip()]
        return f"<!-- api: {', '.join(names)} -->\n" + signature_block(names[0])

    return MARKER.sub(one, text)


# ------------------------------------------------------------------------------ checks


def problems(text: str) -> list[str]:
    """What is wrong with an api.md text: unknown names, aliases that are other objects, exported
    names not documented, names documented twice, stale signature blocks."""
    out, documented = [], {}
    for names in entries(text):
        try:
            first = resolve(names[0])
        except ValueError as e:
            out.append(str(e))
            continue
        for n in names:
            if n in documented:
                out.append(f"{n}: documented twice")
            documented[n] = True
            try:
                if resolve(n) is not first:
                    out.append(f"{n}: is not the same object as {names[0]}")
            except ValueError as e:
                out.append(str(e))
    out += [f"{n}: exported but not documented" for n in exported_names() if n not in documented]
    if not out and render(text) != text:
        out.append("signature blocks are stale: run python docs/make_api.py")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Regenerate the signature blocks of docs/api.md.")
    p.add_argument("--file", type=Path, default=API_MD)
    p.add_argument("--check", action="store_true", help="report problems, change nothing")
    p.add_argument("--missing", action="store_true", help="list exported names that are not documented")
    args = p.parse_args(argv)
    text = args.file.read_text(encoding="utf-8")
    if args.missing:
        documented = {n for names in entries(text) for n in names}
        for n in exported_names():
            if n not in documented:
                print(n)
        return 0
    if args.check:
        found = problems(text)
        for line in found:
            print(f"{args.file}: {line}", file=sys.stderr)
        return 1 if found else 0
    new = render(text)
    if new != text:
        tmp = args.file.with_name(f".{args.file.name}.tmp")
        tmp.write_text(new, encoding="utf-8")
        os.replace(tmp, args.file)
        print(f"wrote {args.file}")
    else:
        print(f"{args.file}: up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
