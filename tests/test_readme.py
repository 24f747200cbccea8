"""The README's commands work after the README's install: each quick block runs in a temporary
folder with this environment's `npvdqn` and `python`; each other block says why not
(tests/readme_commands.py)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from readme_commands import PLAN, README, RUN, blocks

RUNS = [block for block in blocks() if block.plan == RUN]


def test_every_block_is_planned_and_every_plan_is_a_block():
    found = [block.first_line for block in blocks()]
    assert [line for line in found if line not in PLAN] == []
    assert [line for line in PLAN if line not in found] == []  # no plan of a deleted block


def test_every_doc_the_readme_links_exists():
    text = README.read_text()
    for target in set(re.findall(r"\]\(([^)#]+)\)", text)):
        assert (README.parent / target).exists(), target


@pytest.mark.parametrize("block", RUNS, ids=[f"README.md:{b.line}" for b in RUNS])
def test_a_quick_readme_block_runs(block, tmp_path):
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    command = (["bash", "-euo", "pipefail", "-c", block.text] if block.language == "bash"
               else [sys.executable, "-c", block.text])
    done = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.strip(), "a README example prints what it did"
