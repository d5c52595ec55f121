#!/usr/bin/env python3
"""Print a numbered command of README.md's quick start, exactly as the README writes it.

The quick start is the first fenced code block under the ``## Quick start`` heading; command N
is the line (with its ``\\`` continuations) that follows the comment ``# N. ...``. CI runs
them from here so that what it runs is what a new user copies, never a retyped variant.

    python3 .ci/readme_commands.py 1       # prints command 1
    python3 .ci/readme_commands.py --list  # every numbered command, one per line
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def quick_start_commands(text: str) -> dict[int, str]:
    """{N: command} of the quick start block of README text."""
    section = re.search(r"^## Quick start\s*$(.*?)(?=^## |\Z)", text, re.S | re.M)
    if section is None:
        raise SystemExit("README.md has no '## Quick start' section")
    block = re.search(r"^```[a-z]*\n(.*?)^```", section.group(1), re.S | re.M)
    if block is None:
        raise SystemExit("README.md's quick start has no fenced code block")
    commands: dict[int, str] = {}
    number: int | None = None
    lines: list[str] = []
    for line in block.group(1).splitlines():
        head = re.match(r"#\s*(\d+)\.", line.strip())
        if head:
            number, lines = int(head.group(1)), []
            continue
        if number is None or not line.strip():
            continue
        lines.append(line.rstrip())
        if not line.rstrip().endswith("\\"):
            commands[number] = "\n".join(lines)
            number = None
    return commands


def main(argv: list[str]) -> int:
    commands = quick_start_commands(README.read_text(encoding="utf-8"))
    if argv == ["--list"]:
        for n in sorted(commands):
            print(f"{n}: {commands[n]}")
        return 0
    if len(argv) != 1 or not argv[0].isdigit() or int(argv[0]) not in commands:
        print(f"usage: readme_commands.py N|--list (README has {sorted(commands)})", file=sys.stderr)
        return 2
    print(commands[int(argv[0])])
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
