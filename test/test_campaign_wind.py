"""The campaign's wind-and-gust base (config/scenarios/realistic_wind.yaml): the air it draws
(a steady wind of 0 to 8 m/s toward any azimuth, gusts of 0 to 2 m/s), the same draws as the
calm base otherwise, the air in the flights' scenario and in every row."""

from pathlib import Path

import numpy as np
import pytest

from reach_ca import campaign as cm
from reach_ca.campaign.report import AIR_COLUMNS, CSV_COLUMNS
from reach_ca.campaign.sampling import distribution_for, distribution_of
from reach_ca.core.base.errors import InvalidInput

WIND_BASE = str(Path(__file__).resolve().parents[1] / "config" / "scenarios" / "realistic_wind.yaml")


def test_the_wind_base_draws_its_air_and_everything_else_as_the_calm_base():
    windy, calm = cm.CampaignSettings(base=WIND_BASE), cm.CampaignSettings()
    dist = distribution_for(windy)
    assert dist.wind_speed == (0.0, 8.0) and dist.gust_sigma == (0.0, 2.0)
    specs = [cm.sample_encounter(5, i, 5.0, windy) for i in range(400)]
    speed = np.array([s.wind_speed for s in specs])
    toward = np.array([s.wind_direction_deg for s in specs])
    gust = np.array([s.gust_sigma for s in specs])
    assert 0.0 <= speed.min() and speed.max() <= 8.0 and speed.max() - speed.min() > 7.0
    assert np.all(np.array([s.wind[2] for s in specs]) == 0.0)                 # horizontal
    assert np.histogram(toward, bins=8, range=(0, 360))[0].min() > 25          # from every side
    assert 0.0 <= gust.min() and gust.max() <= 2.0 and gust.max() - gust.min() > 1.8
    for i, s in enumerate(specs[:50]):
        c = cm.sample_encounter(5, i, 5.0, calm)
        assert c.wind == (0.0, 0.0, 0.0) and c.gust_sigma == 0.0
        assert (c.ego_speed, c.position_noise, c.intruders) == (s.ego_speed, s.position_noise, s.intruders)


def test_the_encounter_flies_in_the_drawn_air_and_its_row_says_so():
    settings = cm.CampaignSettings(base=WIND_BASE)
    spec = cm.sample_encounter(0, 2, 5.0, settings)
    base = cm.sampling._base_dict(settings.base)
    placed = cm.place_intruders(spec, np.array([0.0, 10.0]), np.array([[0.0, 0.0, 20.0],
                                                                        [10 * spec.ego_speed, 0.0, 20.0]]))
    scenario = cm.scenario_for(spec, placed, *base, 10.0, settings)
    np.testing.assert_allclose(scenario.simulation.wind, spec.wind)
    gusts = scenario.simulation.gusts
    assert gusts.sigma == spec.gust_sigma and gusts.seed == spec.flight_seed
    assert gusts.scale == pytest.approx(116.06, abs=0.01)                      # L_u at 20 m
    row = cm.flight._spec_row(spec)
    assert (row["wind_speed"], row["wind_direction_deg"], row["gust_sigma"]) == \
        (spec.wind_speed, spec.wind_direction_deg, spec.gust_sigma)
    assert list(CSV_COLUMNS[7:10]) == list(AIR_COLUMNS)


@pytest.mark.parametrize("value, message", [
    ([0.0], "expected [low, high] in m/s"),
    ([3.0, 1.0], "expected 0 <= low <= high"),
    ([-1.0, 2.0], "expected 0 <= low <= high"),
])
def test_bad_air_ranges_are_refused(value, message):
    with pytest.raises(InvalidInput) as err:
        distribution_of({"campaign": {"wind_speed": value}})
    assert "campaign.wind_speed" in str(err.value) and message in str(err.value)
