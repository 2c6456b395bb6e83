"""Pages generated when the site is built, so they cannot drift from the code.

- ``cli.md``: every sub-command's ``--help``, from :func:`gridswarm.cli.build_parser`;
- ``reference/<package>/<module>.md``: one mkdocstrings page per module of the five packages;
- ``screenshots/``: the viewers' screenshots, which live beside the viewers.
"""

from __future__ import annotations

import argparse
import os
import pathlib

import mkdocs_gen_files

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGES = ("gridswarm", "bus", "plant", "agents", "selector")


def _cli_page() -> str:
    from gridswarm.cli import _COMMANDS, build_parser

    os.environ["COLUMNS"] = "100"
    parser = build_parser()
    out = ["# Command line", "",
           "Generated from the argparse parsers of `gridswarm.cli` when the site is built.", "",
           "```text", parser.format_help().rstrip(), "```", ""]
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name in _COMMANDS:
        out += [f"## gridswarm {name}", "", "```text", sub.choices[name].format_help().rstrip(),
                "```", ""]
    return "\n".join(out)


def _reference() -> list[str]:
    nav = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            if any(p.startswith("_") for p in parts):
                continue
            ident = ".".join(parts)
            doc = pathlib.Path("reference", *parts).with_suffix(".md")
            with mkdocs_gen_files.open(doc, "w") as f:
                f.write(f"# `{ident}`\n\n::: {ident}\n")
            indent = "    " * (len(parts) - 1)
            nav.append(f"{indent}- [{parts[-1]}]({doc.relative_to('reference')})")
    return nav


with mkdocs_gen_files.open("cli.md", "w") as f:
    f.write(_cli_page())
with mkdocs_gen_files.open("reference/SUMMARY.md", "w") as f:
    f.write("\n".join(_reference()) + "\n")
for png in sorted((ROOT / "viewers" / "screenshots").glob("*.png")):
    with mkdocs_gen_files.open(f"screenshots/{png.name}", "wb") as f:
        f.write(png.read_bytes())
