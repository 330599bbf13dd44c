"""The command line of the generators (docgen, composegen): write the generated file, or with
`--check` only say whether it is current (exit 1 when stale)."""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Callable


def main(render: Callable[[], str], out: Path, argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    text = render()
    if argv and argv[0] == "--check":
        return 0 if out.exists() and out.read_text() == text else 1
    out.write_text(text)
    print(f"wrote {out}")
    return 0
