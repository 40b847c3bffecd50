"""One summary line of a test run, read from the runner's own closing line (used by run_tests.sh).

    python tests/suite_summary.py pytest|ctest LOG EXIT_CODE

prints ``NAME: P passed, F failed[, S skipped]`` (errors count as failed; `` (exit N)`` follows when
the runner failed) or ``NAME: no result (exit N)`` when the log has no closing line.
"""
from __future__ import annotations

import re
import sys

_PYTEST_KINDS = r"(\d+) (passed|failed|skipped|errors?|xfailed|xpassed|deselected)"


def counts(runner: str, text: str):
    """(passed, failed, skipped) from a pytest or ctest log, or None when it has no closing line."""
    if runner == "pytest":
        closing = [line for line in text.splitlines()
                   if re.search(r"=+ .*\b(passed|failed|errors?|skipped|no tests ran)\b.* =+$|"
                                r"^\d+ (passed|failed|errors?|skipped)\b.* in [\d.]+s|^no tests ran in", line)]
        if not closing:
            return None
        found = {kind: int(n) for n, kind in re.findall(_PYTEST_KINDS, closing[-1])}
        return (found.get("passed", 0) + found.get("xpassed", 0),
                found.get("failed", 0) + found.get("error", 0) + found.get("errors", 0),
                found.get("skipped", 0) + found.get("xfailed", 0))
    if runner == "ctest":
        # "100% tests passed out of 2" (newer ctest, none failed) or "67% tests passed, 1 tests failed out of 3"
        match = re.findall(r"\d+% tests passed(?:, (\d+) tests? failed)? out of (\d+)", text)
        if not match:
            return None
        failed, total = int(match[-1][0] or 0), int(match[-1][1])
        return total - failed, failed, 0
    raise ValueError(f"runner must be 'pytest' or 'ctest', got {runner!r}")


def summary_line(runner: str, text: str, exit_code: int) -> str:
    """The one-line summary run_tests.sh prints for a suite."""
    found = counts(runner, text)
    if found is None:
        return f"{runner}: no result (exit {exit_code})"
    passed, failed, skipped = found
    line = f"{runner}: {passed} passed, {failed} failed" + (f", {skipped} skipped" if skipped else "")
    if exit_code == 5 and runner == "pytest":
        return line + " (exit 5: no test ran)"
    return line + (f" (exit {exit_code})" if exit_code else "")


def main(argv: list[str]) -> int:
    if len(argv) != 3:
        raise SystemExit("usage: suite_summary.py pytest|ctest LOG EXIT_CODE")
    runner, log, code = argv
    with open(log, encoding="utf-8", errors="replace") as handle:
        print(summary_line(runner, handle.read(), int(code)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
