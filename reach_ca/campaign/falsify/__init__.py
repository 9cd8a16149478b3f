"""Falsification and rare-event estimation on the campaign's engine (`reach-ca falsify`).

space (the search space: standard normal coordinates -> an encounter), methods (uniform random,
CMA-ES from `cma`, the cross-entropy method; the importance-sampling and Monte Carlo estimators),
flight (one evaluation flown and its objective; a written case flown again), store (the search's
directory), run (the search, generation by generation, resumable), report (summary, the worst
encounters as scenario files and figures, the search figure). docs/campaign.md, "Falsification".
"""
