"""Dryden gusts in the simulator (reach_ca.core.sim.gusts): the realised process has the
handbook's variance, autocovariance and spectrum, it repeats for a seed, the airframe feels it
through its drag, and bad `simulation.gusts` sections are refused."""

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.integrate import quad
from scipy.linalg import expm

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.scenarios.scenario import load_scenario, scenario_from_dict
from reach_ca.core.sim.closed_loop import FlightSettings, fly
from reach_ca.core.sim.gusts import Dryden, GustField, isotropic, low_altitude, realise
from reach_ca.core.sim.world import World

ROOT = Path(__file__).resolve().parents[1]
HEAD_ON = ROOT / "config" / "scenarios" / "realistic_head_on.yaml"
MODELS = [isotropic(1.5, 40.0, 5.0), low_altitude(0.8, 20.0, 4.0)]

# Periodogram ordinates of a Hann-windowed segment: adjacent ones correlate with |rho|^2 = 4/9,
# the next with 1/36, so the mean of M consecutive ordinates has variance (1 + 8/9 + 1/18) S^2 / M.
HANN_VARIANCE_FACTOR = 1.0 + 8.0 / 9.0 + 1.0 / 18.0


def test_the_handbook_low_altitude_parameters():
    """MIL-HDBK-1797 at 20 m (65.6 ft), worked in feet: L_w = h / 2, L_u = 2 L_v =
    h / (0.177 + 0.000823 h)^1.2, sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4."""
    h = 20.0 / 0.3048
    f = 0.177 + 0.000823 * h
    m = low_altitude(1.0, 20.0, 5.0)
    assert m.lengths[0] == pytest.approx(h / f**1.2 * 0.3048, rel=1e-12)
    assert m.lengths[1] == pytest.approx(m.lengths[0] / 2, rel=1e-12)
    assert m.lengths[2] == pytest.approx(10.0, rel=1e-12)
    assert m.sigma[0] == m.sigma[1] == pytest.approx(1.0 / f**0.4, rel=1e-12)
    assert m.sigma[2] == 1.0
    assert low_altitude(1.0, 0.0, 5.0).lengths[2] == pytest.approx(5 * 0.3048)    # clamped at 10 ft


@pytest.mark.parametrize("model", MODELS)
def test_the_filters_realise_the_closed_form_autocovariance_and_spectrum(model):
    """C e^{A tau} P C' (the filters' stationary autocovariance) is the handbook's closed form,
    and the PSD integrates to sigma^2."""
    a, _, c = model.filters()
    _, _, _, p = model.discrete(0.01)
    taus = np.array([0.0, 0.5, 3.0, 10.0, 30.0])
    got = np.array([np.diag(c @ expm(a * t) @ p @ c.T) for t in taus])
    np.testing.assert_allclose(got, model.autocovariance(taus), rtol=1e-9, atol=1e-12)
    for i in range(3):
        total = quad(lambda w, i=i: model.psd([w])[0, i], 0, np.inf, limit=400)[0]
        assert total == pytest.approx(model.sigma[i] ** 2, rel=1e-6)


@pytest.mark.parametrize("dt", [0.01, 0.5])
def test_the_realised_variance_is_sigma_squared(dt):
    """Over many seeded realisations, mean(x^2) per axis is sigma^2 within 4 standard errors of
    the estimator: Var = 2 sigma^4 int rho(tau)^2 dtau / (duration * count) (rho from the closed
    form, by quadrature), at a fine and a coarse step (the discretisation is exact: no Euler bias)."""
    model = isotropic(1.5, 40.0, 5.0)
    duration, count = 400.0, 64
    x = realise(model, dt, int(round(duration / dt)), seed=3, count=count)
    var = np.mean(x**2, axis=(0, 1))
    for i in range(3):
        rho2 = 2 * quad(lambda t, i=i: (model.autocovariance([t])[0, i] / model.sigma[i] ** 2) ** 2, 0, np.inf)[0]
        se = model.sigma[i] ** 2 * math.sqrt(2 * rho2 / (duration * count))
        assert abs(var[i] - model.sigma[i] ** 2) < 4 * se, (i, var[i], se)


def _band_misfits(truth_model, x: np.ndarray, dt: float) -> np.ndarray:
    """(6, 3): per band and axis, |mean periodogram / closed-form PSD - 1| over the allowed error
    (4 standard errors of that mean, from the periodogram's own variance S^2 per ordinate and
    HANN_VARIANCE_FACTOR for the window, plus 3 % for the window's leakage and aliasing). Bands:
    six, geometric, from 4 bins up to 2 / T_min; x (count, n, 3) realisations every dt s."""
    count, n, _ = x.shape
    win = np.hanning(n)
    spec = np.abs(np.fft.rfft(x * win[None, :, None], axis=1)) ** 2
    omega = 2 * np.pi * np.fft.rfftfreq(n, dt)
    # One-sided in omega: var = int_0^inf Phi domega, Phi ~ 2 dt |X|^2 / (2 pi sum(win^2)).
    est = spec.mean(axis=0) * 2 * dt / (2 * np.pi * np.sum(win**2))
    truth = truth_model.psd(omega)
    edges = np.geomspace(4 * omega[1], 2.0 / min(truth_model.time_constants), 7)
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (omega >= lo) & (omega < hi)
        ratio = (est[sel] / truth[sel]).mean(axis=0)
        out.append(np.abs(ratio - 1) / (4 * math.sqrt(HANN_VARIANCE_FACTOR / (int(sel.sum()) * count)) + 0.03))
    return np.array(out)


@pytest.mark.parametrize("model", MODELS)
def test_the_sample_spectrum_is_the_dryden_psd(model):
    """Hann-windowed periodograms of 200 independent 40 T_u realisations, averaged in six bands,
    against the closed-form Dryden PSD: every band's mean ratio within its tolerance (_band_misfits)."""
    dt = 0.05
    n = int(round(40 * model.time_constants[0] / dt))
    misfit = _band_misfits(model, realise(model, dt, n - 1, seed=11, count=200), dt)
    assert np.all(misfit < 1.0), misfit


def test_a_wrong_spectrum_fails_the_same_comparison():
    """The spectrum test can fail: gusts of the right variance but a scale 50 % longer miss it
    on every axis."""
    model, wrong = isotropic(1.5, 40.0, 5.0), isotropic(1.5, 60.0, 5.0)
    dt = 0.05
    n = int(round(40 * model.time_constants[0] / dt))
    misfit = _band_misfits(model, realise(wrong, dt, n - 1, seed=11, count=200), dt)
    assert np.all(misfit.max(axis=0) > 1.0), misfit


def test_the_sampled_autocovariance_matches_at_lags():
    """The realised autocovariance at lags 0 to 2 T_v, pooled over realisations, within 5 % of
    sigma^2 of the closed form (its standard error here is below 2 %)."""
    model = isotropic(1.5, 40.0, 5.0)
    dt = 0.1
    x = realise(model, dt, 4000, seed=5, count=64)
    for lag_s in (0.0, 2.0, 4.0, 8.0, 16.0):
        k = int(round(lag_s / dt))
        got = np.mean(x[:, k:] * x[:, : x.shape[1] - k], axis=(0, 1))
        np.testing.assert_allclose(got, model.autocovariance([lag_s])[0], atol=0.05 * 1.5**2)


def test_a_seed_repeats_its_gusts_and_another_seed_does_not():
    model = low_altitude(1.0, 20.0, 5.0, heading=0.7)
    a, b, c = GustField(model, 4), GustField(model, 4), GustField(model, 5)
    seq = []
    for _ in range(200):
        seq.append((a.gust(), b.gust(), c.gust()))
        for f in (a, b, c):
            f.step(0.01)
    seq = np.array(seq)
    np.testing.assert_array_equal(seq[:, 0], seq[:, 1])
    assert np.max(np.abs(seq[:, 0] - seq[:, 2])) > 0.1
    # The mean-wind frame: u along the heading, w vertical.
    x = realise(model, 0.01, 0, seed=4)[0, 0]
    np.testing.assert_allclose(seq[0, 0], model.rotation() @ x, atol=1e-12)


def _scenario(**gusts):
    data = yaml.safe_load(HEAD_ON.read_text())
    data.pop("campaign")
    data["simulation"] = {**data["simulation"], "wind": [0.0, 3.0, 0.0], "gusts": gusts}
    return scenario_from_dict(data, HEAD_ON.parent, "test")


def test_the_world_flies_in_the_gusts_and_its_drag_acts_against_them():
    """A World with gusts: air() is wind plus gust (seeded by the section), and the airframe's
    drag acts against v - air: one step from rest differs from the calm step by exactly D gust dt
    in the velocity to first order."""
    sc = _scenario(sigma=1.0, seed=2)
    w1, w2 = World(sc), World(sc)
    assert w1.gusts is not None and w1.gusts.model.heading == pytest.approx(math.pi / 2)
    airs = []
    for _ in range(50):
        airs.append(w1.air())
        np.testing.assert_array_equal(w1.air(), w2.air())
        w1.step(0.01, np.zeros(3))
        w2.step(0.01, np.zeros(3))
    assert np.std(np.array(airs)[:, 0]) > 0
    calm = World(_scenario(sigma=0.0))
    gusty = World(sc)
    gust = gusty.air() - gusty.wind
    calm.step(0.01, np.zeros(3))
    gusty.step(0.01, np.zeros(3))
    drag = np.asarray(sc.vehicle.drag)
    np.testing.assert_allclose(gusty.ego[3:6] - calm.ego[3:6], drag * gust * 0.01, rtol=2e-2, atol=1e-9)


def test_the_core_loop_with_the_same_seed_flies_the_same_gusts():
    """Two flights of the closed loop with one gust seed meet the same air; another seed not."""
    def air_of(seed):
        seen = []
        fly(_scenario(sigma=1.0, scale=30.0, seed=seed), FlightSettings(avoid=False, duration=0.5),
            on_step=lambda world, t: seen.append(world.air()) and False)
        return np.array(seen)

    a, b, c = air_of(1), air_of(1), air_of(2)
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - c)) > 0.01


@pytest.mark.parametrize("gusts, message", [
    ({"scale": 10.0}, "missing key 'sigma'"),
    ({"sigma": -1.0}, "simulation.gusts.sigma"),
    ({"sigma": 1.0, "scale": 0.0}, "simulation.gusts.scale"),
    ({"sigma": 1.0, "seed": 1.5}, "simulation.gusts.seed: expected an integer"),
    ({"sigma": 1.0, "intensity": 2.0}, "unknown keys ['intensity']"),
    ({"sigma": 1.0, "airspeed": 0.0}, "simulation.gusts.airspeed"),
    ({"sigma": "strong"}, "simulation.gusts.sigma"),
])
def test_bad_gust_sections_are_refused(gusts, message):
    with pytest.raises(InvalidInput) as err:
        _scenario(**gusts)
    assert message in str(err.value)


def test_a_gust_section_that_is_not_a_mapping_is_refused():
    data = yaml.safe_load(HEAD_ON.read_text())
    data["simulation"]["gusts"] = 1.5
    with pytest.raises(InvalidInput, match="simulation.gusts: expected a mapping"):
        scenario_from_dict(data, HEAD_ON.parent, "test")


def test_the_gusts_default_to_the_simulation_seed_and_shipped_files_have_none():
    data = yaml.safe_load(HEAD_ON.read_text())
    data["simulation"]["gusts"] = {"sigma": 1.0}
    data["simulation"]["seed"] = 7
    assert scenario_from_dict(data, HEAD_ON.parent, "test").simulation.gusts.seed == 7
    assert load_scenario(HEAD_ON).simulation.gusts is None
    with pytest.raises(InvalidInput, match="Dryden lengths"):
        Dryden((1.0, 1.0, 1.0), (10.0, 0.0, 5.0), 3.0)


def _cli(argv):
    import contextlib
    import io

    from reach_ca.commands import cli

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli.main(argv)
        except SystemExit as exc:          # argparse's refusals
            code = exc.code
    return code, err.getvalue()


@pytest.mark.parametrize("option, value, message", [
    ("--wind", "3,1", "expected three finite numbers X,Y,Z"),
    ("--wind", "3,a,0", "expected three numbers X,Y,Z"),
    ("--wind", "3,nan,0", "expected three finite numbers"),
    ("--gusts", "-1", "expected a number >= 0"),
    ("--gusts", "strong", "expected a number >= 0, got 'strong'"),
])
def test_demo_refuses_bad_wind_and_gusts(option, value, message):
    code, err = _cli(["demo", str(HEAD_ON), option, value])
    assert code == 2 and message in err and option in err


def test_demo_wind_and_gusts_are_for_one_vehicle():
    code, err = _cli(["demo", str(ROOT / "config" / "fleets" / "swap_2.yaml"), "--gusts", "0"])
    assert code == 2 and "--gusts is for one vehicle" in err


def test_demo_flies_the_scenario_with_the_air_changed(tmp_path):
    """--wind and --gusts write DIR/scenario.yaml: the scenario with that air, the rest as it was
    (its vehicle read from where the original's is), the gusts seeded with --seed."""
    from reach_ca.commands.demo import windy_scenario_file

    path = windy_scenario_file(str(HEAD_ON), tmp_path, (1.0, -4.0, 0.5), 1.5, 3)
    got, original = load_scenario(path), load_scenario(HEAD_ON)
    assert got.simulation.wind == (1.0, -4.0, 0.5)
    assert got.simulation.gusts.sigma == 1.5 and got.simulation.gusts.seed == 3
    assert got.simulation.gusts.scale is None
    assert got.vehicle.mass == original.vehicle.mass and got.settings.separation == original.settings.separation
    assert windy_scenario_file(str(HEAD_ON), tmp_path, None, 0.5, None) and \
        load_scenario(tmp_path / "scenario.yaml").simulation.wind == original.simulation.wind


def test_a_fleets_vehicles_meet_different_gusts_seeded_seed_plus_member():
    sc = _scenario(sigma=1.0, scale=30.0, seed=4)
    first, second = World(sc, member=0), World(sc, member=1)
    again = GustField(second.gusts.model, 5)
    assert np.max(np.abs(first.air() - second.air())) > 1e-3
    np.testing.assert_allclose(second.air() - second.wind, again.gust(), rtol=0, atol=1e-12)
