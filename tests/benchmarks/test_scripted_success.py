"""benchmarks/scripted_success.py: the script's success per case."""

from tests.benchmarks.helpers import load_script


def test_a_case_reports_the_solved_share_and_the_first_success_step():
    script = load_script("scripted_success")
    rate, median, limit = script.run_case(2, True, {}, episodes=3, seed=0, noise=0.0)
    assert limit == 100 and rate >= 2 / 3, (rate, median)
    assert 20 < median < 100, "a 2-block tower takes tens of steps, within the limit"
    assert [case[0] for case in script.CASES][:4] == [
        "1 block, stack False",
        "2-block tower",
        "3-block tower",
        "4-block tower",
    ]
