"""The simulated driver: an advice acted on a reaction time late, the speed held within a band."""

import math

import pytest

from train_advisory.sim.driver import AdviceFollower


def test_an_advice_is_acted_on_a_reaction_time_after_it_is_shown():
    driver = AdviceFollower(reaction_delay_s=1.0, speed_band_mps=0.0, speed_gain_per_mps=0.0)
    assert driver.command(0.0, 0.0) is None
    driver.show(10.0, 1.0, 20.0)
    assert driver.command(10.5, 20.0) is None          # not taken in yet
    assert driver.command(11.0, 20.0) == 1.0
    driver.show(12.0, -0.4, 20.0)
    assert driver.command(12.9, 20.0) == 1.0           # still the advice before
    assert driver.command(13.0, 20.0) == -0.4
    driver.show(13.5, 0.0, 20.0)
    driver.show(14.0, 0.3, 20.0)
    assert driver.command(15.2, 20.0) == 0.3           # the latest one due, the ones before it passed
    assert driver.acted_on(15.2).time_s == 14.0


def test_the_speed_is_corrected_only_outside_the_band():
    driver = AdviceFollower(reaction_delay_s=0.0, speed_band_mps=0.5, speed_gain_per_mps=0.1)
    driver.show(0.0, 0.2, 30.0)
    assert driver.command(0.0, 30.4) == pytest.approx(0.2)            # inside the band: as advised
    assert driver.command(0.0, 29.6) == pytest.approx(0.2)
    assert driver.command(0.0, 28.5) == pytest.approx(0.2 + 0.1 * 1.0)   # 1.5 m/s slow, 1.0 outside
    assert driver.command(0.0, 32.0) == pytest.approx(0.2 - 0.1 * 1.5)
    assert driver.command(0.0, 0.0) == 1.0                              # clipped to the command range
    driver.show(1.0, -1.0, 0.0)
    assert driver.command(1.0, 40.0) == -1.0


def test_the_speed_is_held_against_the_target_shown_now_not_the_one_acted_on():
    driver = AdviceFollower(reaction_delay_s=1.0, speed_band_mps=0.0, speed_gain_per_mps=0.1)
    driver.show(0.0, 1.0, 20.0)
    driver.show(0.5, 1.0, 20.5)     # accelerating: the target rises
    # acting on the first advice's command, holding against the latest target (20.5 m/s)
    assert driver.command(1.2, 20.5) == 1.0
    driver.show(1.5, -0.5, 19.0)    # braking now
    assert driver.command(1.6, 19.0) == pytest.approx(1.0)           # still the command of 0.5 s
    assert driver.command(2.5, 20.0) == pytest.approx(-0.5 - 0.1)    # 1 m/s over the target shown


def test_a_clock_going_back_drops_what_was_shown_after_it_and_clear_forgets_all():
    driver = AdviceFollower(reaction_delay_s=1.0, speed_band_mps=0.0, speed_gain_per_mps=0.0)
    driver.show(10.0, 1.0, 0.0)
    driver.show(20.0, -1.0, 0.0)
    driver.show(5.0, 0.5, 0.0)                          # the clock went back to 5 s
    assert driver.command(6.0, 0.0) == 0.5 and driver.command(30.0, 0.0) == 0.5
    driver.clear()
    assert driver.command(30.0, 0.0) is None


@pytest.mark.parametrize("name, value", [("reaction_delay_s", -1.0), ("speed_band_mps", math.nan),
                                         ("speed_gain_per_mps", math.inf)])
def test_a_bad_driver_setting_is_refused_by_name(name, value):
    with pytest.raises(ValueError, match=name):
        AdviceFollower(**{name: value})


@pytest.mark.parametrize("lead_s, shown", [(1.0, 1.0), (0.0, 0.0), (10.0, 10.0), (-1.0, 0.0), (math.nan, 0.0),
                                           (math.inf, 0.0), (10.5, 0.0), ("1", 1.0), ("soon", 0.0), (None, 0.0)])
def test_an_advice_lead_that_is_not_a_number_in_range_shows_the_change_at_its_point(lead_s, shown):
    from train_advisory.sim.driver import shown_lead_s
    assert shown_lead_s(lead_s) == shown
