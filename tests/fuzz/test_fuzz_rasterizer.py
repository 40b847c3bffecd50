"""The rasterizer fuzz harness (tests/fuzz/fuzz_rasterizer.py) on a fixed seed list, in child
processes: 0 crashes, 0 hangs, 0 non-finite outputs without an exception, 0 disagreements with the
oracle, every invalid input rejected with ValueError/TypeError. The long run is on demand:
``python tests/fuzz/fuzz_rasterizer.py --cases 1200``."""
import time

import fuzz_rasterizer as fz

SEEDS = list(range(120))  # about 5 s of cases on one core, plus the child's start


def test_fixed_seed_list():
    t0 = time.perf_counter()
    report = fz.run_fuzz(SEEDS, timeout=60.0)
    s = report["summary"]
    bad = [r for r in report["results"] if r["status"] not in fz.PASSING]
    assert not bad, f"{len(bad)} failing cases, e.g. {bad[:3]}"
    assert s["crashes"] == 0 and s["hangs"] == 0 and s["nonfinite_without_exception"] == 0
    assert s["oracle_disagreements"] == 0
    # The list exercises what it should: every kind, many oracle comparisons, real renders.
    kinds = s["by_kind"]
    assert kinds["invalid"].get("rejected", 0) >= 10
    assert s["compared_with_oracle"] >= 80 and s["nonempty_renders"] >= 60
    assert kinds["extreme"].get("ok", 0) >= 20
    assert time.perf_counter() - t0 < 120


def test_cases_are_deterministic():
    a, b = fz.make_case(17), fz.make_case(17)
    assert a["kind"] == b["kind"] and a["notes"] == b["notes"]
    for k, v in a["args"].items():
        w = b["args"][k]
        assert (v is None and w is None) or (hasattr(v, "shape") and (v == w).all()) or v == w


def test_harness_catches_crash_and_hang():
    report = fz.run_fuzz([0, fz.SELFTEST_CRASH, 1, fz.SELFTEST_HANG, 2], timeout=5.0)
    status = [r["status"] for r in report["results"]]
    assert status[1] == "crash" and report["results"][1]["returncode"] != 0
    assert status[3] == "hang"
    assert all(st in fz.PASSING for st in (status[0], status[2], status[4]))  # a fresh worker after each
    assert report["summary"]["crashes"] == 1 and report["summary"]["hangs"] == 1
