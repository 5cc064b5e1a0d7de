"""``lqgobs check`` (``feasibility.check_scenario``) and a moving world: it checks the static
obstacles only and lists each moving one, known or tracked, in one line (not a warning)."""

from lqgobs_drake import load_scenario
from lqgobs_drake.feasibility import check_scenario


def test_each_moving_obstacle_is_listed_as_unchecked_in_one_line():
    tracked = check_scenario(load_scenario("crossing-tracked"))
    known = check_scenario(load_scenario("crossing"))
    (line,) = tracked.unchecked
    assert "obstacles[8]" in line and "tracked" in line and "\n" not in line
    (line,) = known.unchecked
    assert "obstacles[8]" in line and "known" in line
    # Not a warning: both are feasible, with the same static checks.
    assert tracked.feasible and known.feasible
    assert [s.to_dict() for s in tracked.segments] == [s.to_dict() for s in known.segments]
    assert tracked.stop is None and known.stop is None
    assert f"not checked: {tracked.unchecked[0]}" in tracked.lines()
    assert tracked.to_dict()["unchecked"] == list(tracked.unchecked)
    assert check_scenario(load_scenario("l-corridor")).unchecked == ()
