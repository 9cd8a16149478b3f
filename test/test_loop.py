"""The core's one loop (reach_ca.core.sim.loop): a single-vehicle flight is a fleet of one, every
path's intruder tracks honour `visible`, `on_plan` sees every plan, and the delay line. No ROS."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from reach_ca.core.scenarios.fleet_scenario import fleet_from_dict
from reach_ca.core.scenarios.scenario import load_scenario
from reach_ca.core.sim.closed_loop import FlightSettings, Pilot, avoider_for, flight_timing, fly
from reach_ca.core.sim.fleet import FleetSettings, fleet_craft, fleet_timing, fly_fleet
from reach_ca.core.sim.link import DelayLine
from reach_ca.core.sim.loop import Craft, Faults, fly_loop
from reach_ca.core.sim.world import IntruderState, World, intruder_tracks

ROOT = Path(__file__).resolve().parents[1]
HEAD_ON = ROOT / "config" / "scenarios" / "head_on.yaml"
SWAP_INTRUDER = ROOT / "config" / "fleets" / "swap_4_intruder.yaml"


@pytest.fixture(scope="module")
def head_on():
    return load_scenario(HEAD_ON)


def _faulty(scenario):
    settings = FlightSettings(duration=3.0, drop=0.2, track_delay=0.1, seed=11)
    return settings, fly(scenario, settings, avoider=avoider_for(scenario, deadline=10.0))


def test_the_single_vehicle_flight_repeats_the_loop_it_replaced(head_on):
    """Values of this faulty flight (loss and delay, so every kind of draw is in it) measured on
    the single-vehicle loop before the core had one loop for fleets and single vehicles: the
    same draws in the same order give the same flight to the last bit. Measured again when the
    MPC's program was condensed and handed to Clarabel directly (its optimum is CVXPY's form's to
    the solver's tolerance): the flight before that agrees to 3e-7 m (minimum distance
    1.1837946602451297 m, final position [-0.3701920393598127, 0.8993982773490095,
    -0.0040230452991319625])."""
    _, log = _faulty(head_on)
    assert log.min_distance == 1.1837946834873954 and log.closest_time == 2.96
    assert len(log.plans) == len(log.tubes) == 31 and all(p[1] == "OK" for p in log.plans)
    assert log.ego[-1].tolist() == [-0.3701922959121246, 0.8993980878532248, -0.004022923733533046]
    assert log.commands[-1].tolist() == [0.00044743321749062096, 3.729572645572874e-05, 1.968859614806457e-06]


def test_a_fleet_of_one_on_the_loop_is_the_single_vehicle_flight(head_on):
    """The scenario's vehicle as the one craft of fly_loop, with its intruders in its World,
    flies exactly what fly() flies: positions, intruders, commands and plans."""
    settings, log = _faulty(head_on)
    plans = []
    craft = Craft("ego", World(head_on), Pilot(head_on, settings.mpc), avoider_for(head_on, deadline=10.0))
    one = fly_loop([craft], flight_timing(head_on, settings), np.random.default_rng(settings.seed),
                   faults=Faults(0.2, int(round(0.1 / settings.physics_dt))),
                   on_plan=lambda t, k, plan: plans.append((t, plan.level, plan.source, plan.verified_margin)))
    assert one.positions.shape == (1,) + log.ego.shape
    assert np.array_equal(one.times, log.times) and np.array_equal(one.positions[0], log.ego)
    assert np.array_equal(one.intruders, log.intruders) and np.array_equal(one.commands[0], log.commands)
    assert plans == [p[:4] for p in log.plans] and one.intruder_ids == log.intruder_ids


def test_intruder_tracks_leave_out_the_invisible_ones():
    noise_rng = np.random.default_rng(0)
    seen = IntruderState("seen", np.zeros(3), np.ones(3))
    lost = IntruderState("lost", np.ones(3), np.ones(3), visible=False)
    world = World(load_scenario(HEAD_ON))
    tracks = intruder_tracks([lost, seen], 1.5, world.noise, noise_rng)
    assert [tr.track_id for tr in tracks] == ["seen"] and tracks[0].stamp == 1.5
    world.intruders[0].visible = False
    assert world.tracks(noise_rng) == []


def test_the_single_vehicle_path_hides_an_invisible_intruder_from_the_avoider(head_on):
    """Lost by the tracker from t = 1 s on: plans before know the intruder, plans after do not
    (its track times out), while it still flies and is recorded."""
    used = []

    def lose(world, t):
        if t >= 1.0:
            world.intruders[0].visible = False

    log = fly(head_on, FlightSettings(duration=3.0, seed=2), avoider=avoider_for(head_on, deadline=10.0),
              on_step=lose, on_plan=lambda t, k, plan: used.append((t, plan.tracks_used)))
    assert any(ids for t, ids in used if t < 1.0)
    assert not any(ids for t, ids in used if t >= 2.5)
    assert np.ptp(log.intruders[0, :, 0]) == pytest.approx(0.6)       # it flew on, 0.2 m/s for 3 s


def _small_fleet():
    data = yaml.safe_load(SWAP_INTRUDER.read_text())
    data["fleet"]["circle"].update(count=2)
    return fleet_from_dict(data, SWAP_INTRUDER.parent, "two with an intruder")


def test_the_fleet_path_hides_an_invisible_intruder_and_on_plan_sees_every_plan():
    """Two vehicles and the file's intruder, flown on the loop with the intruder invisible: no
    plan of either vehicle is designed against it, though each knows its peer; flown by
    fly_fleet (visible), it is. fly_fleet's on_plan sees each plan once, with its time and
    vehicle index, in the order of FleetLog.plans."""
    fleet = _small_fleet()
    settings = FleetSettings(duration=2.0, deadline=10.0)
    crafts = [fleet_craft(fleet, k, True, settings) for k in range(2)]
    intruders = [IntruderState(t.track_id, t.position.copy(), t.velocity.copy(), visible=False)
                 for t in fleet.intruders]
    used = []
    fly_loop(crafts, fleet_timing(fleet, settings), np.random.default_rng(0), intruders=intruders,
             link=fleet.link, cooperate=True, on_plan=lambda t, k, plan: used.append(set(plan.tracks_used)))
    hidden = {it.track_id for it in intruders}
    assert used and not any(ids & hidden for ids in used)
    assert any(set(fleet.ids) & ids for ids in used)

    seen, visible = [], []

    def record(t, k, plan):
        seen.append((t, k, plan.level, plan.source))
        visible.append(set(plan.tracks_used))

    log = fly_fleet(fleet, settings, on_plan=record)
    assert any(ids & hidden for ids in visible)                       # visible, it is designed against
    assert sorted(seen, key=lambda x: x[1]) == [(p[0], k, p[1], p[2]) for k in range(2) for p in log.plans[k]]


def test_on_plan_sees_every_plan_of_a_single_vehicle_flight(head_on):
    seen = []
    log = fly(head_on, FlightSettings(duration=2.0, plan_every=2), avoider=avoider_for(head_on, deadline=10.0),
              on_plan=lambda t, k, plan: seen.append((t, k, plan)))
    assert [t for t, _, _ in seen] == [p[0] for p in log.plans] and {k for _, k, _ in seen} == {0}
    assert [plan for _, _, plan in seen if plan.tube is not None] == [p for _, _, p in log.tubes]
    assert len(seen) == int(2.0 * head_on.simulation.rate / 2) + 1


def test_a_true_on_step_ends_the_flight_with_that_tick_recorded(head_on):
    log = fly(head_on, FlightSettings(duration=3.0, avoid=False), on_step=lambda world, t: t >= 1.0)
    assert log.stopped and log.times[-1] == pytest.approx(1.0)
    assert len(log.times) == len(log.ego) == len(log.commands) == log.intruders.shape[1]


def test_the_delay_line_counts_ticks_and_draws_the_loss_before_the_message():
    line = DelayLine(2, 0.5, np.random.default_rng(3))
    reference = np.random.default_rng(3)
    kept = [i for i in range(50) if line.send(i, "r", i)]
    assert kept == [i for i in range(50) if reference.uniform() >= 0.5]
    assert line.sent == 50 and line.lost == 50 - len(kept)
    assert line.due(kept[0] + 1) == [] and line.due(kept[0] + 2) == [("r", kept[0])]
