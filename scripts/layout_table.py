#!/usr/bin/env python
"""Print (or write) the package part of docs/development.md's layout table: each module's first docstring line.

    python scripts/layout_table.py           # print the table
    python scripts/layout_table.py --write   # put it between the layout markers of docs/development.md
    python scripts/layout_table.py --check   # exit 1 when the document and the package disagree

Folders come in the order of the plugin's layers and of the core's rooms (tests/core/test_architecture.py, bottom
to top); modules in name order. A module without a docstring is an error: every module says what it is for.
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "development.md"
BEGIN, END = "<!-- layout table: scripts/layout_table.py writes it -->", "<!-- end of the layout table -->"
TOPS = ("nodes", "gtex_core", "headless")
ROOMS = ("support", "geometry", "gltf", "loading", "render", "uv", "diffusion", "refine", "export", "evaluation")
NAME_COLUMN = 28


def first_line(path: Path) -> str:
    doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8")))
    if not doc:
        raise SystemExit(f"{path.relative_to(REPO)} has no docstring: say in one line what the module is for")
    return doc.strip().splitlines()[0]


def _order(folder: Path) -> list[Path]:
    subs = [p for p in folder.iterdir() if p.is_dir() and (p / "__init__.py").is_file()]
    rank = {name: i for i, name in enumerate(ROOMS)}
    subs.sort(key=lambda p: (rank.get(p.name, len(rank)), p.name))
    files = sorted(p for p in folder.glob("*.py") if p.name != "__init__.py")
    return files + subs


def _row(indent: int, name: str, text: str) -> list[str]:
    label = " " * indent + name
    return [(label.ljust(NAME_COLUMN) if len(label) < NAME_COLUMN else label + " ") + text]


def rows(folder: Path, indent: int = 0) -> list[str]:
    out = _row(indent, folder.name + "/", first_line(folder / "__init__.py"))
    for entry in _order(folder):
        if entry.is_dir():
            out += rows(entry, indent + 2)
        else:
            out += _row(indent + 2, entry.name, first_line(entry))
    return out


def table() -> str:
    return "\n".join(line for top in TOPS for line in rows(REPO / top))


def document_table(text: str) -> str:
    if BEGIN not in text or END not in text:
        raise SystemExit(f"{DOC.relative_to(REPO)} has no layout markers ({BEGIN} ... {END})")
    return text.split(BEGIN, 1)[1].split(END, 1)[0].strip("\n").removeprefix("```\n").removesuffix("\n```")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--write", action="store_true")
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args(argv)
    new = table()
    if args.write:
        text = DOC.read_text(encoding="utf-8")
        head, rest = text.split(BEGIN, 1)
        tail = rest.split(END, 1)[1]
        DOC.write_text(f"{head}{BEGIN}\n```\n{new}\n```\n{END}{tail}", encoding="utf-8")
    elif args.check:
        if document_table(DOC.read_text(encoding="utf-8")) != new:
            print(f"{DOC.relative_to(REPO)}'s layout table differs from the package: python scripts/layout_table.py "
                  "--write", file=sys.stderr)
            return 1
    else:
        print(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
