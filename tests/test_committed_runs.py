"""A committed run trained again gives its committed files byte for byte.

A change to the step that is meant to keep every result (a faster program, a refactor) must
pass this; `python benchmarks/committed_bits.py` checks one committed run of every kind of
config in the same way (about 25 minutes on 2 cores), and a change should pass that too before
it lands. The run here is the cheapest one of the compiled runner: NPV-DQN with a shared trunk,
the intent rule and the gap measure, an update every 10 steps (the second study's pilot on
bsuite's Catch, 5 seeds of 10,000 steps). On a machine whose arithmetic differs from the one
that trained it, the run must give that machine's recorded hashes instead
(`npvdqn.io.committed`, `results/bits_by_machine.json`).
"""

from __future__ import annotations

import json
from pathlib import Path

from npvdqn.api import train
from npvdqn.config import Config
from npvdqn.io.committed import keeps_its_bits
from npvdqn.io.tables import CSV_FILES

RUN = Path(__file__).resolve().parents[1] / "results" / "study2" / "pilot" / "catch" / "npv"


def test_a_committed_run_trained_again_is_byte_for_byte_the_same(tmp_path):
    config = Config.from_dict(json.loads((RUN / "config.json").read_text())["config"])
    train(config, out=tmp_path / "run")
    differing = keeps_its_bits(RUN, tmp_path / "run", CSV_FILES)
    assert not differing, (
        f"{', '.join(differing)} of {RUN.relative_to(RUN.parents[3])} differ when its config is "
        "trained again, from the committed bytes and from every machine's recorded hashes: "
        "the change alters committed results (or this machine's arithmetic is new: see "
        "npvdqn.io.committed)")
