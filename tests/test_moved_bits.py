"""The rule for changes that move committed runs' bits (docs/bits.md), kept: every change in
results/moved_bits.json keeps it (`npvdqn.io.committed.change_problems`: a commit that says so,
committed runs that exist, a check that learning did not move), results/paper was trained after
the newest one, and the run CI trains again (tests/test_committed_runs.py) is not one a change
moved; the rule's checker itself is pinned on entries made up here, good and bad."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from npvdqn.io.committed import ROOT, change_problems, in_history, moved_by, moved_changes

PAPER = ROOT / "results" / "paper"
RUN = "results/study2/runs/catch/dqn"  # a committed cell of 23 seeds
SUBJECT = "A faster step; moves the bits of DQN's separate layout"


def check(**changes) -> dict:
    """A check file's content that keeps the rule, with `changes` applied."""
    cells = [{"cell": cell, "seeds": 23, "same_bytes": False, "d_final": 0.0, "d_auc": 0.0}
             for cell in ("catch/dqn", "gridworld/dqn", "frozenlake/dqn")]
    test = {"D": 0.001, "ci95": [-0.01, 0.01], "p_difference": 0.8, "p_tost": 0.0001,
            "equivalent": True}
    return {"study": "results/study2", "commit": "a" * 40, "margin": 0.05, "cells": cells,
            "tests": {"final": test, "auc": dict(test)}, **changes}


def entry(tmp_path: Path, content: dict, **changes) -> dict:
    """A registered change whose check (in tmp_path, under the real repository's runs)."""
    (tmp_path / "check.json").write_text(json.dumps(content))
    return {"commit": "a" * 40, "subject": SUBJECT, "what": "made up", "runs": [RUN],
            "checks": [str(tmp_path / "check.json")], **changes}


def test_a_change_that_keeps_the_rule_has_no_problem(tmp_path):
    assert change_problems(entry(tmp_path, check())) == []


@pytest.mark.parametrize(("changes", "content", "problem"), [
    ({"subject": "A faster step"}, {}, "says it moves the bits"),
    ({"subject": "A faster step", "says": "It is faster."}, {}, "says it moves the bits"),
    ({"runs": []}, {}, "no committed run"),
    ({"runs": ["results/study2/runs/nowhere/dqn"]}, {}, "nowhere/dqn: no config.json"),
    ({"checks": []}, {}, "no check"),
    ({}, {"commit": "b" * 40}, "not at the change"),
    ({}, {"margin": 0.1}, "at most 0.05"),
    ({}, {"cells": check()["cells"][:2]}, "at least 3"),
    ({}, {"cells": [dict(c, seeds=10) for c in check()["cells"]]}, "not all"),
    ({}, {"tests": {"final": dict(check()["tests"]["final"], p_tost=0.2, equivalent=False),
                    "auc": check()["tests"]["auc"]}}, "final not shown equivalent"),
])
def test_a_change_that_breaks_the_rule_is_named(tmp_path, changes, content, problem):
    problems = change_problems(entry(tmp_path, check(**content), **changes))
    assert any(problem in p for p in problems), problems


def test_the_words_that_say_it_moves_bits_are_read_from_the_commit_itself():
    # 9d1f96e (the prioritized-replay fix) says so in its body, not in its subject.
    commit = "9d1f96efe99ca60dccdf1fe37bc912beacfb3f27"
    here = in_history(commit)
    subject = ("Prioritized replay: a draw never lands on a slot of zero mass (fixes NaN "
               "divergence)")
    base = {"commit": commit, "subject": subject, "runs": [RUN], "checks": []}
    said = change_problems(dict(base, says="It moves the bits of the three committed diverged "
                                           "runs above"))
    assert not [p for p in said if "moves the bits" in p or "message" in p], said
    made_up = change_problems(dict(base, says="It moves the bits of every run"))
    assert any("does not say" in p for p in made_up) == here, made_up


def test_every_registered_change_keeps_the_rule():
    for change in moved_changes():
        assert change_problems(change) == [], change["what"]


def test_the_paper_reproduction_was_trained_after_the_newest_change():
    commits = {json.loads(p.read_text())["git_commit"] for p in PAPER.glob("**/config.json")}
    assert commits, "results/paper holds no run"
    if not moved_changes():
        return
    newest = moved_changes()[-1]["commit"]
    ordered = in_history(newest)
    for commit in commits:
        assert commit and not commit.endswith("+dirty"), commit
        if not ordered:  # a shallow clone: the order of commits cannot be read
            continue
        ancestor = subprocess.run(["git", "merge-base", "--is-ancestor", newest, commit],
                                  cwd=ROOT, capture_output=True)
        assert commit == newest or ancestor.returncode == 0, (
            f"results/paper has a run of {commit}, not after the change {newest}")


def test_the_run_ci_trains_again_was_not_moved():
    from test_committed_runs import RUN as CI_RUN  # tests/ is on the path (rootdir conftest)

    assert moved_by(CI_RUN) is None
