"""Write docs/api.md, the page of the curated entry points, from their docstrings.

    .venv/bin/python tools/api_docs.py            # rewrite docs/api.md
    .venv/bin/python tools/api_docs.py --check    # exit 1 if docs/api.md is not current

One section per name of ``opticap.__all__``, in its order (the pipeline's): the
signature as :func:`inspect.signature` gives it, where the name is defined, and
the first paragraph of its docstring. tests/test_api.py checks that the page is
what this script writes.
"""

from __future__ import annotations

import enum
import inspect
import re
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
PAGE = ROOT / "docs" / "api.md"

import numpy as np  # noqa: E402

from opticap.model import arrays  # noqa: E402

#: The short array names of :mod:`opticap.model.arrays`, as the page spells them.
ARRAY_NAMES = {
    name: f"NDArray[np.{np.dtype(getattr(arrays, name).__args__[1].__args__[0]).name}]"
    for name in arrays.__all__
}

#: Signatures longer than this are written one parameter a line.
WIDTH = 88

HEADER = """\
# Python API

The entry points a Python user needs, importable from the package itself
(`from opticap import Rig, track_take`). `import opticap` stays cheap: each
name is imported on first use. Short examples that run: [python.md](python.md);
the command line does the same work (`opticap --help`). Everything else is in
the modules named below, whose docstrings give shapes, units and frames.

This page is written by `tools/api_docs.py` from the docstrings; edit those and
run the script (a test checks the page is current).
"""


def _markdown(text: str) -> str:
    """reST roles and literals of a docstring as Markdown code."""
    text = re.sub(r":\w+:`~?([^`<]*?)`", lambda m: f"`{m.group(1).rsplit('.', 1)[-1]}`", text)
    return text.replace("``", "`")


def _first_paragraph(obj: Any) -> str:
    doc = inspect.getdoc(obj) or ""
    paragraph = doc.strip().split("\n\n", 1)[0]
    return _markdown(" ".join(line.strip() for line in paragraph.splitlines()))


def _default(value: Any) -> str:
    text = repr(value)
    if " at 0x" in text or len(text) > 40:  # addresses change between runs; long ones hide
        return f"{type(value).__name__}(...)" if not isinstance(value, str | tuple) else "..."
    return text


def _annotation(annotation: Any) -> str:
    """An annotation as written, with the short array names spelled out for the reader."""
    text = annotation if isinstance(annotation, str) else repr(annotation)
    return re.sub(r"\b(" + "|".join(ARRAY_NAMES) + r")\b", lambda m: ARRAY_NAMES[m.group(1)], text)


def _parameter(p: inspect.Parameter) -> str:
    text = p.name
    if p.kind is p.VAR_POSITIONAL:
        text = "*" + text
    elif p.kind is p.VAR_KEYWORD:
        text = "**" + text
    if p.annotation is not p.empty:
        text += ": " + _annotation(p.annotation)
    if p.default is not p.empty:
        text += " = " + _default(p.default)
    return text


def signature(name: str, obj: Any) -> str:
    """``opticap.<name>(...)`` with the parameters of ``obj``, wrapped when long."""
    if isinstance(obj, type) and issubclass(obj, enum.Enum):
        members = ", ".join(f"{m.name} = {m.value!r}" for m in obj)
        return f"opticap.{name}: {members}"
    sig = inspect.signature(obj)
    parts: list[str] = []
    params = list(sig.parameters.values())
    for k, p in enumerate(params):
        before = params[k - 1] if k else None
        if p.kind is p.KEYWORD_ONLY and (before is None or before.kind is p.POSITIONAL_OR_KEYWORD):
            parts.append("*")
        parts.append(_parameter(p))
        if p.kind is p.POSITIONAL_ONLY and (
            k + 1 == len(params) or params[k + 1].kind is not p.POSITIONAL_ONLY
        ):
            parts.append("/")
    returns = ""
    if sig.return_annotation is not sig.empty and not isinstance(obj, type):
        returns = " -> " + _annotation(sig.return_annotation)
    one_line = f"opticap.{name}({', '.join(parts)}){returns}"
    if len(one_line) <= WIDTH:
        return one_line
    return f"opticap.{name}(\n" + "".join(f"    {p},\n" for p in parts) + f"){returns}"


def _anchor(name: str) -> str:
    return name.lower()


def render() -> str:
    """The text of docs/api.md."""
    import opticap

    names = [n for n in opticap.__all__ if n != "__version__"]
    objects = {name: getattr(opticap, name) for name in names}
    lines = [HEADER, "| name | what it is | defined in |", "| --- | --- | --- |"]
    for name, obj in objects.items():
        first = _first_paragraph(obj).split(". ")[0].rstrip(".")
        lines.append(f"| [`{name}`](#{_anchor(name)}) | {first} | `{obj.__module__}` |")
    for name, obj in objects.items():
        kind = "class" if isinstance(obj, type) else "function"
        home = f"{obj.__module__}.{obj.__qualname__}"
        where = (
            f"The {kind} `{home}`."
            if obj.__qualname__ == name
            else f"The {kind} `{home}`, under the name `{name}` here."
        )
        lines += [
            "",
            f"## `{name}`",
            "",
            "```python",
            signature(name, obj),
            "```",
            "",
            where,
            "",
            _first_paragraph(obj),
        ]
    return "\n".join(lines) + "\n"


def main(argv: list[str]) -> int:
    text = render()
    if "--check" in argv:
        current = PAGE.read_text(encoding="utf-8") if PAGE.is_file() else ""
        if current != text:
            print(f"{PAGE} is not current: run tools/api_docs.py", file=sys.stderr)
            return 1
        return 0
    PAGE.write_text(text, encoding="utf-8")
    print(f"wrote {PAGE} ({len(text.splitlines())} lines)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
