"""`io.provenance.git_commit` in a checkout of its own: '+dirty' for a changed tracked file of
the code, not for one under results/ (a study rewrites its committed study.json while its
cells train, and those cells' code is the commit's)."""

import importlib.util
import os
import shutil
import subprocess
from pathlib import Path

import npvdqn.io.provenance as provenance

GIT = {"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t",
       "GIT_COMMITTER_EMAIL": "t@t"}


def _git(checkout: Path, *args: str) -> str:
    """`git ARGS` in `checkout`, its output."""
    return subprocess.run(["git", *args], cwd=checkout, check=True, capture_output=True,
                          text=True, env={**os.environ, **GIT}).stdout.strip()


def _checkout(tmp_path: Path):
    """A git checkout holding a copy of provenance.py where the package keeps it and a
    results file; the copy loaded as a module, so that it looks at this checkout."""
    module_path = tmp_path / "src" / "npvdqn" / "io" / "provenance.py"
    module_path.parent.mkdir(parents=True)
    shutil.copy(provenance.__file__, module_path)
    (tmp_path / "results" / "study").mkdir(parents=True)
    (tmp_path / "results" / "study" / "study.json").write_text("{}\n")
    for args in (("init", "-q"), ("add", "-A"), ("commit", "-q", "-m", "first")):
        _git(tmp_path, *args)
    spec = importlib.util.spec_from_file_location("provenance_copy", module_path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module, module_path, _git(tmp_path, "rev-parse", "HEAD")


def test_a_clean_checkout_is_its_commit(tmp_path):
    module, _, head = _checkout(tmp_path)
    assert module.git_commit() == head


def test_a_changed_results_file_is_not_dirty(tmp_path):
    module, _, head = _checkout(tmp_path)
    (tmp_path / "results" / "study" / "study.json").write_text('{"cells": 1}\n')
    assert module.git_commit() == head


def test_a_changed_code_file_is_dirty(tmp_path):
    module, module_path, head = _checkout(tmp_path)
    module_path.write_text(module_path.read_text() + "\n# changed\n")
    assert module.git_commit() == head + "+dirty"


def test_a_changed_file_beside_results_is_dirty(tmp_path):
    """Only the results folder itself is left out, not every path that starts with it."""
    module, _, head = _checkout(tmp_path)
    (tmp_path / "results_notes.md").write_text("a\n")
    _git(tmp_path, "add", "results_notes.md")
    _git(tmp_path, "commit", "-q", "-m", "notes")
    head = _git(tmp_path, "rev-parse", "HEAD")
    (tmp_path / "results_notes.md").write_text("b\n")
    assert module.git_commit() == head + "+dirty"
