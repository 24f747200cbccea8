"""Every command block of README.md, and what CI does with each: runs it, or says why not.

    python tests/readme_commands.py        # list the blocks and what CI does with each

`blocks()` reads the README's ```bash and ```python blocks; `PLAN` says, for each block (by
its first line), whether CI runs it (`run`: quick, in a temporary folder, by
tests/test_readme.py) or where else it is covered and why it is not run there. A block that
PLAN does not list fails tests/test_readme.py, so a new README command is never unchecked.
"""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"
RUN = "run"

# First line of a block -> "run", or why CI does not run it (and what covers it instead).
PLAN = {
    "git clone REPOSITORY-URL npvdqn && cd npvdqn":
        "setup: CI itself starts from a fresh clone and a fresh virtual environment",
    "# the paper's experiments, figures and verdicts: 13 runs of 10 seeds x 100,000 steps":
        "the 15-minute job and the test command: CI runs the second (.ci/run: the same "
        "install and pytest); the first's pipeline is the quick reproduction below",
    "npvdqn reproduce --quick --out /tmp/smoke":
        "covered: tests/test_reproduce.py runs `reproduce --out DIR --quick` (the quick_out "
        "fixture) and checks its runs, figures and report; not run twice",
    "python -m pip install -e '.[sweep,gymnax]'                       "
    "# Ray and gymnax, which it needs":
        "the second study itself (11 hours of one core): tests/test_powered.py runs its whole "
        "pipeline with --quick, rebuilds the report with `npvdqn report` and checks that a "
        "second call trains nothing; tests/test_two_nodes.py runs the core study's quick "
        "form through the same --address path on a two-node Ray cluster; "
        "tests/test_committed_reports.py rebuilds results/study2/report.md",
    "npvdqn bench --rounds 5 --repeats 1 --no-family --matmul-repeats 3 --purejaxrl PATH/dqn.py "
    "--purejaxrl-python VENV/bin/python":
        "a 45-minute timing on a quiet machine, with PureJaxRL's script and its own venv: "
        "tests/test_bench.py runs `npvdqn bench --quick`, and checks the peers' settings and "
        "the one-line errors",
    "import npvdqn": RUN,
    "npvdqn train --env gridworld --algo npv --gamma-short 0.7 --seeds 2 --steps 10000 \\": RUN,
}


@dataclass(frozen=True)
class Block:
    language: str  # "bash" or "python"
    text: str
    line: int  # of the opening fence, 1-based

    @property
    def first_line(self) -> str:
        return self.text.splitlines()[0]

    @property
    def plan(self) -> str | None:
        return PLAN.get(self.first_line)


def blocks(readme: Path = README) -> list[Block]:
    """The README's ```bash and ```python blocks, in order."""
    found = []
    fence = re.compile(r"^```(\w+)\n(.*?)^```$", re.MULTILINE | re.DOTALL)
    text = readme.read_text()
    for match in fence.finditer(text):
        if match.group(1) in ("bash", "python"):
            line = text.count("\n", 0, match.start()) + 1
            found.append(Block(match.group(1), match.group(2), line))
    return found


if __name__ == "__main__":
    for block in blocks():
        what = "CI runs it" if block.plan == RUN else block.plan or "NOT LISTED in PLAN"
        print(f"README.md:{block.line} ({block.language}) {block.first_line}\n    {what}")
    sys.exit(0 if all(block.plan for block in blocks()) else 1)
