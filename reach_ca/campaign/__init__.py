"""Monte Carlo encounter campaign: random encounters, each flown nominal and mitigated (no ROS).

    reach-ca campaign [--encounters N] [--seed S] [--first I] [--workers W | --scheduler tcp://HOST:PORT]
                      [--out DIR | --resume DIR] [--overwrite] [--time-limit SEC] [--rate HZ]
                      [--refine-iterations R] [--verify-samples S] [--deadline SEC] [--cpa-min SEC]
                      [--cpa-max SEC] [--tail SEC] [--extra SEC] [--base SCENARIO] [--fly-to-goal]
                      [--progress auto|bar|lines|none] [--progress-every N] [--quiet]
    reach-ca campaign report DIR [DIR ...] [--out DIR]   (one summary over campaign directories)
    reach-ca campaign --seed S --replay I           (fly encounter I again, print every plan)
    reach-ca campaign --from-csv FILE [FILE ...] --out DIR   (summary and plot from CSVs, merged)

The encounters fly on Dask distributed: an embedded LocalCluster of W worker processes (default
2), an existing cluster (--scheduler), or serially in this process (--workers 0). Rows stream to
DIR/encounters.csv as encounters finish (append-only, fsync'ed, each index once) and --resume DIR
continues a stopped or crashed campaign; docs/campaign.md says how (engine.py, store.py).

Every encounter is flown twice on the core's own closed loop (reach_ca.core.sim.closed_loop.fly: the
nonlinear quadrotor, the intruders, the avoider and the MPC on one clock, no DDS) with the same
seed: once without the avoider (nominal: the same MPC inside the plain bound Ubar) and once with
it (mitigated). Results go to DIR (default out/campaign): campaign.json (what the campaign is),
encounters.csv (one row per encounter, in the order they finished), summary.json and summary.png.
docs/campaign.md says how to read them and how to run the campaign on a cluster.

The encounter distribution (every draw independent unless said; encounter i uses the generator
numpy.random.default_rng([seed, i]), so a run is reproducible whatever the number of workers):

  ego            starts at the origin flying +x at v_e ~ U(0.1, 0.3) m/s, level; its goal is
                 (10 s * v_e, 0, 0). Its nominal path is what the MPC flies toward that goal
                 (it speeds up a little), measured by the nominal flight itself.
  intruders      J = 1, 2, 3 with probabilities 0.5, 0.3, 0.2; each one independently:
  class          head-on 0.25, crossing 0.40, overtaking 0.15, vertical 0.20:
                   head-on     relative course chi (intruder course minus the ego's)
                               |chi| ~ U(165, 180) deg, random side; level
                   crossing    |chi| ~ U(15, 165) deg, random side; level
                   overtaking  |chi| ~ U(0, 15) deg, random side; level; the along-track speed
                               difference |v_i - v_e| >= 0.15 m/s (speed redrawn until it is)
                   vertical    chi ~ U(-180, 180) deg, climbing or descending at
                               |gamma| ~ U(15, 45) deg
  speed          v_i ~ U(0.1, 0.6) m/s (the intruder's speed along its 3-D course)
  closest time   t_c ~ U(3.5, 5.0) s: the time at which the nominal paths are closest, inside
                 the 5 s horizon of the first plan (--cpa-min, --cpa-max)
  miss vector    at t_c the intruder is at the ego's nominal position plus a miss vector
                 perpendicular to the relative velocity, of length r ~ U(0, 1.5 separation) and
                 angle psi ~ U(0, 360) deg about the relative velocity (psi = 0: horizontal, to
                 the relative velocity's right; 90: above), so most encounters have a vertical
                 offset; r < separation (probability 2/3 per intruder) is a nominal conflict
  start range    an intruder that would start less than 1.5 separations from the ego (judged
                 against a straight ego path at v_e) is redrawn within its class (at most 200
                 times, then its class is drawn again): the class mix is as stated, but within a
                 class slow closers are thinned (a 15 deg crossing at equal speeds closes at
                 0.05 m/s), and overtaking in practice means an intruder overtaking the ego from
                 behind at least 0.3 m/s faster. summary.json ("realised") gives the realised mix,
                 relative speeds and crossing angles.
  track noise    position sigma ~ U(0.005, 0.03) m, velocity sigma ~ U(0.002, 0.01) m/s: the
                 standard deviations of the published ego estimate and intruder tracks (world.py;
                 the covariance published is exactly that), and of the initial tracks
  intruder model constant velocity, accel_sigma 0.01 m/s^2 (the prediction's bound; the simulated
                 intruders fly straight)

Everything not drawn (vehicle, Ubar, separation, dt, horizon, weights, confidence) comes from the
base scenario (--base, default config/scenarios/realistic_head_on.yaml). The distribution stated
above is the paper's (`--base config/scenarios/head_on.yaml`); a base with a `campaign:` section,
as the default is, draws the realistic one with that section's ranges instead (docs/campaign.md);
config/scenarios/realistic_wind.yaml draws it in air: a steady wind of U(0, 8) m/s toward an
azimuth U(0, 360) deg and isotropic Dryden gusts of U(0, 2) m/s (core.sim.gusts), from their own
generator (default_rng([seed, index, 1])) so that every other draw is the calm base's; each row
records wind_speed, wind_direction_deg and gust_sigma (0 in calm air).

Campaign settings (chosen for speed, and stated in summary.json): estimates at --rate 4 Hz and a
plan on every estimate (one plan per tube step of 0.25 s), refine_iterations 1, verify_samples 2
(the avoider's own tube check: 2 samples per step), physics step 0.05 s (RK4 with 2 substeps on
the nonlinear model; against 0.025 s the minimum distances agree to 0.1 mm and it is 14 percent
faster), the avoider's default warm_refine_iterations (0), and designs budgeted in solves
(max_solves 30, more than the 10 that one round and the four perpendicular starts can take) with
no wall-clock deadline, where the node has 0.2 s: no row depends on the machine's load (the plan
times are recorded, and the share of plans over 0.2 s is reported; --deadline sets a wall-clock
one). The nominal ego path does not depend on where the intruders are (without
the avoider nothing reads them), so the nominal flight is flown once with as many far-away stand-ins
(the track noise comes from the same generator) and the intruders are placed against its path
afterwards, their nominal positions stepped as world.IntruderState.step steps them (test_campaign
checks that this equals fly(avoid=False) on the final scenario). A mitigated flight ends when
the encounter is over: every intruder past its closest time, receding, and beyond the reach of the
ego's full-bound tube over the horizon (its computed alert 'none'), at the latest once the ego is
at its goal and every intruder clear by 1 m and opening for 1 s; --fly-to-goal flies it on to
that end for the cost_* columns (docs/campaign.md, "When an encounter is over").

Distances are centre to centre, minimised over the piecewise-linear path between physics steps. An
encounter is a violation when that minimum is below the separation. Plans are classified:
"declared unsafe in advance" = some plan at level ERROR with a negative verified margin before the
mitigated closest approach; "reported safe" = every plan at level OK (designed or bound, verified
margin >= 0). Statistics: Clopper-Pearson (exact) intervals; the risk ratio (mitigated over
nominal violation rate) with the Katz log interval (0.5 added to each cell when a count is zero,
Haldane-Anscombe) and a paired bootstrap over encounters (percentile, 2000 resamples); for the
reported-safe encounters the one-sided exact 95 percent upper bound of the violation rate
(1 - 0.05^(1/n), about 3/n, when there are none).

Exit code: 0 when no reported-safe encounter lost separation and none raised; 1 when a
reported-safe encounter lost separation; 2 for a bad option (or a --resume that does not match the
stored campaign); 3 when an encounter raised (the row says what), the cluster could not fly the
campaign, or encounters were given up after their workers died; 130 when interrupted (Ctrl-C: the
rows on disk stay, --resume continues).
"""

# The modules: settings (CampaignSettings), sampling (the distribution above), flight (one
# encounter, nominal and mitigated, measured), statistics (intervals, risk ratio, the summary),
# report (CSV, JSON, figure, text), store (the campaign directory: manifest, streamed rows, merge),
# engine (serial or Dask), progress (bar or lines), runner (a campaign, resume, re-summaries, report,
# replay), slice (the classification of a fixed slice under both ends of a flight), command (CLI).

from reach_ca.campaign.flight import run_encounter, segment_min_distance
from reach_ca.campaign.report import CSV_COLUMNS, format_summary, plot_summary, write_csv
from reach_ca.campaign.engine import DaskEngine, EngineError, SerialEngine, fly_one
from reach_ca.campaign.runner import CampaignStopped, campaign, replay, report, resummarise
from reach_ca.campaign.sampling import (
    COUNT_PROBS, KIND_PROBS, KINDS, RANGES, EncounterSpec, IntruderSpec, place_intruders, sample_encounter,
    scenario_for,
)
from reach_ca.campaign.settings import CampaignSettings
from reach_ca.campaign.store import OUTCOME_COLUMNS, merge_rows, read_manifest, read_rows
from reach_ca.campaign.statistics import (clopper_pearson, clopper_pearson_upper, paired_bootstrap_ratio, risk_ratio_katz,
                                          summarise)

__all__ = [
    "CampaignSettings", "IntruderSpec", "EncounterSpec", "KINDS", "KIND_PROBS",
    "COUNT_PROBS", "sample_encounter", "place_intruders", "scenario_for", "run_encounter", "segment_min_distance",
    "clopper_pearson", "clopper_pearson_upper", "risk_ratio_katz", "paired_bootstrap_ratio", "summarise",
    "write_csv", "plot_summary", "format_summary", "campaign", "resummarise", "replay", "CSV_COLUMNS", "RANGES",
    "report", "CampaignStopped", "DaskEngine", "SerialEngine", "EngineError", "fly_one", "OUTCOME_COLUMNS",
    "merge_rows", "read_manifest", "read_rows",
]
