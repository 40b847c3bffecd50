"""tests/suite_summary.py: the per-suite summary line run_tests.sh prints, read from real pytest runs."""
import subprocess
import sys

import pytest

from script_loader import load_script

suite_summary = load_script("tests/suite_summary.py")


def _run_pytest(folder, body: str, *extra):
    (folder / "test_sample.py").write_text(body)
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *extra, str(folder)],
                          capture_output=True, text=True, cwd=folder)
    return done.stdout + done.stderr, done.returncode


def test_counts_of_a_real_pytest_run_with_failures_errors_and_skips(tmp_path):
    body = ("import pytest\n"
            "def test_ok(): pass\n"
            "def test_ok_too(): pass\n"
            "def test_bad(): assert 1 == 2\n"
            "@pytest.fixture\ndef broken(): raise RuntimeError('x')\n"
            "def test_error(broken): pass\n"
            "@pytest.mark.skip\ndef test_skipped(): pass\n")
    for extra in ((), ("--durations=3",), ("-rA",)):
        log, code = _run_pytest(tmp_path, body, *extra)
        assert code == 1
        assert suite_summary.summary_line("pytest", log, code) == "pytest: 2 passed, 2 failed, 1 skipped (exit 1)"


def test_a_green_run_and_a_run_that_collected_nothing(tmp_path):
    log, code = _run_pytest(tmp_path, "def test_ok(): pass\n")
    assert (code, suite_summary.summary_line("pytest", log, code)) == (0, "pytest: 1 passed, 0 failed")
    log, code = _run_pytest(tmp_path, "x = 1\n")
    assert code == 5
    assert suite_summary.summary_line("pytest", log, code) == "pytest: 0 passed, 0 failed (exit 5: no test ran)"


def test_ctest_closing_line_and_missing_results():
    log = "1/3 Test #1: a ... Passed\n...\n67% tests passed, 1 tests failed out of 3\n\nTotal Test time (real) = 1 sec\n"
    assert suite_summary.summary_line("ctest", log, 8) == "ctest: 2 passed, 1 failed (exit 8)"
    assert suite_summary.summary_line("ctest", "100% tests passed, 0 tests failed out of 12\n", 0) == \
        "ctest: 12 passed, 0 failed"
    # ctest 3.2x's own words when nothing failed (seen from tests/cpp/run_ctest.sh here)
    log = "2/2 Test #2: kernels_native ...   Passed    1.22 sec\n\n100% tests passed out of 2\n\nTotal Test time (real) =   2.39 sec\n"
    assert suite_summary.summary_line("ctest", log, 0) == "ctest: 2 passed, 0 failed"
    assert suite_summary.summary_line("ctest", "CMake Error: no compiler\n", 2) == "ctest: no result (exit 2)"
    assert suite_summary.summary_line("pytest", "ImportError while loading conftest\n", 4) == "pytest: no result (exit 4)"
    with pytest.raises(ValueError, match="runner must be"):
        suite_summary.counts("nose", "")
