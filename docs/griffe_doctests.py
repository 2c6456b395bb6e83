"""A griffe extension for the API reference: doctests outside an ``Examples`` section are fenced
as code, so that their output (``['a', 'b']``) is not read as Markdown links."""

from __future__ import annotations

import griffe


def fence(text: str) -> str:
    """``text`` with every block of ``>>>`` lines and their output inside a code fence."""
    out: list[str] = []
    block: list[str] = []
    for line in [*text.split("\n"), ""]:
        stripped = line.strip()
        if block and not stripped:
            out += ["```pycon", *block, "```"]
            block = []
        if stripped.startswith(">>>") or (block and stripped):
            block.append(line)
        else:
            out.append(line)
    return "\n".join(out[:-1])


class FenceDoctests(griffe.Extension):
    """Fence the doctests of every docstring (numpydoc ``Examples`` sections stay as they are)."""

    def on_instance(self, *, obj: griffe.Object, **kwargs: object) -> None:
        doc = obj.docstring
        if doc is None or ">>>" not in doc.value:
            return
        head, sep, examples = doc.value.partition("\nExamples\n--------\n")
        doc.value = fence(head) + sep + examples
