"""The `extrinsplat` command: one subcommand per stage a user runs on a scene folder.

The parser and `main` are in `app`; what each subcommand does is in `commands` (demo, info,
render, build), `query_commands` (query, edit), `eval_commands` (eval lerf, scannet, views) and
`view_commands` (view, select). This room sits above every other: it may import any of them, and
none imports it.

    extrinsplat --help
"""

from extrinsplat.cli.app import build_parser, main

__all__ = ["build_parser", "main"]
