"""Shared test policy: optional extras skip only when absent, and `--strict-skips` (CI) fails a
run in which any test skipped that `tests/allowed_skips.txt` does not list with its reason."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ALLOWED_SKIPS = Path(__file__).with_name("allowed_skips.txt")


def requires(module: str, extra: str) -> pytest.MarkDecorator:
    """Skip where the package of `module` is not installed at all; where it is installed but
    broken, the test imports it and fails, so a broken install is never a silent skip."""
    missing = importlib.util.find_spec(module.split(".")[0]) is None
    return pytest.mark.skipif(missing, reason=f"{module} is not installed "
                                              f"(pip install -e '.[{extra}]')")


def allowed_skips(path: Path = ALLOWED_SKIPS) -> dict[str, str]:
    """`node id prefix -> reason` from the allow-list; a line without a reason is an error."""
    allowed = {}
    for number, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        node, _, reason = (part.strip() for part in line.partition("|"))
        if not node or not reason:
            raise pytest.UsageError(f"{path}:{number}: expected 'node id prefix | reason'")
        allowed[node] = reason
    return allowed


def pytest_addoption(parser):
    parser.addoption("--strict-skips", action="store_true",
                     help=f"fail the run if a test skips that {ALLOWED_SKIPS.name} does not list")


_skipped: list[str] = []


def _record(report) -> None:
    if report.skipped and not hasattr(report, "wasxfail"):
        _skipped.append(report.nodeid or str(report.fspath))


def pytest_runtest_logreport(report):
    _record(report)


def pytest_collectreport(report):
    _record(report)


def pytest_sessionfinish(session, exitstatus):
    if not session.config.getoption("--strict-skips"):
        return
    allowed = allowed_skips()
    unlisted = sorted({node for node in _skipped
                       if not any(node.startswith(prefix) for prefix in allowed)})
    if unlisted:
        reporter = session.config.pluginmanager.get_plugin("terminalreporter")
        reporter.write_line(f"--strict-skips: {len(unlisted)} test(s) skipped that "
                            f"{ALLOWED_SKIPS.name} does not allow:", red=True)
        for node in unlisted:
            reporter.write_line(f"  {node}", red=True)
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
