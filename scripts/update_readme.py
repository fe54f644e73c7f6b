#!/usr/bin/env python3
"""Copy the paper arc's comparison table (results/paper_arc/comparison.md) into README.md.

Run after ``eqplan compare``; tests/test_committed_results.py checks that both
agree with what the current code computes (timing columns aside).
"""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
START, END = "<!-- comparison:start -->", "<!-- comparison:end -->"


def table_of(markdown: str) -> str:
    return "\n".join(line for line in markdown.splitlines() if line.startswith("|")) + "\n"


def main() -> int:
    readme = ROOT / "README.md"
    text = readme.read_text()
    table = table_of((ROOT / "results" / "paper_arc" / "comparison.md").read_text())
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    readme.write_text(f"{head}{START}\n{table}{END}{tail}")
    print(f"updated {readme}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
