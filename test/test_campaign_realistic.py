"""The campaign's default base, the realistic one (config/scenarios/realistic_head_on.yaml): its
distribution is what the sampler draws, and an encounter flies at the attitude level."""

import numpy as np

from reach_ca import campaign as cm
from reach_ca.campaign.sampling import REALISTIC_RANGES, distribution_for


def test_the_default_base_is_realistic_and_the_sampler_draws_from_it():
    settings = cm.CampaignSettings()
    dist = distribution_for(settings)
    assert dist.name == "realistic" and dist.cruise and dist.cpa == (5.0, 8.0)
    specs = [cm.sample_encounter(3, i, 5.0, settings) for i in range(300)]
    speeds = np.array([s.ego_speed for s in specs])
    assert REALISTIC_RANGES["ego_speed"][0] <= speeds.min() and speeds.max() <= REALISTIC_RANGES["ego_speed"][1]
    assert speeds.max() - speeds.min() > 4.0                       # the range is used, not a corner of it
    intr = [it for s in specs for it in s.intruders]
    assert all(2.0 <= it.speed <= 10.0 and 5.0 <= it.cpa_time <= 8.0 for it in intr)
    assert all(0.05 <= s.position_noise <= 0.3 and 0.02 <= s.velocity_noise <= 0.15 for s in specs)
    climbs = [abs(it.climb) for it in intr if it.kind == "vertical"]
    assert climbs and min(climbs) >= 10.0 and max(climbs) <= 30.0


def test_a_realistic_encounter_flies_at_the_attitude_level_with_the_drawn_cruise():
    settings = cm.CampaignSettings()
    spec = cm.sample_encounter(0, 0, 5.0, settings)
    base = cm.sampling._base_dict(settings.base)
    placed = cm.place_intruders(spec, np.array([0.0, 10.0]), np.array([[0.0, 0.0, 20.0],
                                                                        [10 * spec.ego_speed, 0.0, 20.0]]))
    scenario = cm.scenario_for(spec, placed, *base, 10.0, settings)
    assert scenario.level == "attitude"
    assert scenario.cruise_speed == spec.ego_speed
    assert scenario.tracks[0].accel_sigma == 0.3
    row = cm.run_encounter(spec, settings)
    assert row["error"] == ""
    assert row["separation"] == 5.0
    assert row["plans"] > 0
