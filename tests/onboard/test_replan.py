"""The replan's choice between the previous plan's continuation and what the search found."""

import math

from train_advisory.onboard.replan import RESERVE_WORTH_J, previous_is_better

KWH = 3.6e6


def test_a_continuation_that_keeps_the_aim_is_kept_unless_the_search_found_cheaper():
    assert previous_is_better(500 * KWH, 1136.0, 501 * KWH, aim_arrival_s=1137.0)
    assert previous_is_better(500 * KWH, 1137.0, 500 * KWH, aim_arrival_s=1137.0)
    assert not previous_is_better(500 * KWH, 1136.0, 499 * KWH, aim_arrival_s=1137.0)


def test_winning_the_reserve_back_is_worth_a_little_energy_not_a_lot():
    # the continuation arrives 2 s after the aim (inside the schedule's tolerance)
    late = 1139.0
    assert not previous_is_better(500 * KWH, late, 500 * KWH + 0.5 * RESERVE_WORTH_J, aim_arrival_s=1137.0)
    assert previous_is_better(500 * KWH, late, 500 * KWH + 2 * RESERVE_WORTH_J, aim_arrival_s=1137.0)
    # 66 kWh more for the same journey (seen in a demo): the continuation stays
    assert previous_is_better(43.9 * KWH, late, 109.9 * KWH, aim_arrival_s=1137.0)
    # negative energies (regeneration) compare the same way
    assert previous_is_better(-90 * KWH, late, -60 * KWH, aim_arrival_s=1137.0)
    assert not previous_is_better(-90 * KWH, late, -95 * KWH, aim_arrival_s=1137.0)
    # a continuation that does not stop has no arrival: only a much dearer search loses to it
    assert not previous_is_better(500 * KWH, math.inf, 500.5 * KWH, aim_arrival_s=1137.0)
