"""The paper's premise on the default simulator (the fast version of benchmarks/premise.py).

Every check of :func:`rararl_jax.premise.checks` must hold with fewer episodes
than the benchmark's (256 against 512); the table is printed for the log.
"""

import pytest

from rararl_jax import premise


@pytest.fixture(scope="module")
def results():
    # the old wall's rows are not checked, only shown (benchmarks/premise.py has them)
    return premise.measure([r for r in premise.rows() if r.wall == "new"], episodes=256)


def test_premise_rows_cover_paces_perturbers_and_reflexes():
    rows = premise.rows()
    assert [r.pace for r in rows[: len(premise.PACES)]] == list(premise.PACES)
    assert {r.perturber for r in rows} == set(premise.PERTURBERS)
    assert {(r.reflex, r.threshold) for r in rows if r.reflex != "none"} == set(premise.REFLEX_ROWS)
    riders = {(r.pace, r.wall) for r in rows if r.pace > 1.0}
    assert riders == {(p, w) for p in premise.RIDER_PACES for w in premise.WALLS}


@pytest.mark.parametrize("check", range(8))
def test_premise_check_holds(results, check):
    verdicts = premise.checks(results)
    assert len(verdicts) == 8
    print(premise.format_table(results))
    v = verdicts[check]
    assert v["holds"], f"{v['name']}: {v['detail']}"


def test_checks_detect_a_missing_trade_off(results):
    """The checks can fail: a table whose cautious driver is as fast as the limit driver fails two."""
    flat = [dict(r) for r in results]
    limit = next(r for r in flat if r["pace"] == premise.PACES[-1] and r["perturber"] == "none"
                 and r["reflex"] == "none")
    for r in flat:
        if r["reflex"] == "none" and r["perturber"] == "none":
            r["total_progress"] = limit["total_progress"]
    failed = {v["name"] for v in premise.checks(flat) if not v["holds"]}
    assert "progress rises with pace" in failed
    assert any(name.startswith("a cautious driver") for name in failed)


def test_checks_detect_a_wall_that_is_a_guide_rail(results):
    """The wall-rider check can fail: under the old wall the riders kept 91-96% of the limit driver's
    reward (benchmarks/premise.py, 512 episodes); riders at 95% of it fail the check."""
    old = [dict(r) for r in results]
    limit = next(r for r in results if r["pace"] == premise.PACES[-1] and r["perturber"] == "none"
                 and r["reflex"] == "none" and r["wall"] == "new")
    for r in old:
        if r["wall"] == "new" and r["pace"] in premise.RIDER_PACES:
            r["reward"] = 0.95 * limit["reward"]
    verdict = premise.checks(old)[-1]
    assert verdict["name"].startswith("the wall rider") and not verdict["holds"]
