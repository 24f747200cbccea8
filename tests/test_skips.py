"""The skip policy of tests/conftest.py: `--strict-skips` fails a run on an unlisted skip, lets a
listed one pass, and `requires` skips only a package that is not installed at all."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import allowed_skips, requires

pytest_plugins = ["pytester"]

CONFTEST = Path(__file__).with_name("conftest.py").read_text()
TESTS = """
import pytest

def test_runs():
    pass

def test_skips():
    pytest.skip("no reason")
"""


def _run(pytester, allowed: str, *args):
    pytester.makeconftest(CONFTEST)
    pytester.makefile(".txt", allowed_skips=allowed)
    pytester.makepyfile(test_sample=TESTS)
    return pytester.runpytest_subprocess("-rs", *args)


def test_an_unlisted_skip_fails_a_strict_run(pytester):
    result = _run(pytester, "# nothing allowed\n", "--strict-skips")
    assert result.ret == pytest.ExitCode.TESTS_FAILED
    result.stdout.fnmatch_lines(["*--strict-skips: 1 test(s) skipped*",
                                 "*test_sample.py::test_skips"])


def test_a_listed_skip_passes_and_without_the_flag_any_skip_passes(pytester):
    assert _run(pytester, "test_sample.py::test_skips | it may\n", "--strict-skips").ret == 0
    assert _run(pytester, "", ).ret == 0


def test_an_allow_list_line_needs_a_reason(tmp_path):
    path = tmp_path / "allowed_skips.txt"
    path.write_text("# comment\ntests/test_a.py::test_b | the reason\n")
    assert allowed_skips(path) == {"tests/test_a.py::test_b": "the reason"}
    path.write_text("tests/test_a.py::test_b\n")
    with pytest.raises(pytest.UsageError, match="allowed_skips.txt:1"):
        allowed_skips(path)


def test_requires_skips_only_an_absent_package():
    assert requires("json", "none").args == (False,)
    assert requires("no_such_package_xyz.sub", "none").args == (True,)


def test_the_repository_allow_list_parses():
    allowed_skips()
