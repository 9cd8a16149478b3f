"""The search methods, generation by generation (ask a population, evaluate it, tell its
objectives), and the rare-event estimators (docs/campaign.md, "Falsification", gives the update
rules).

Every method works in the search space's standard normal coordinates z (space.py): uniform
random sampling draws z ~ N(0, I), which is the campaign's distribution; CMA-ES (the `cma`
package) starts there (mean 0, step 1); the cross-entropy method keeps a diagonal Gaussian
N(mu, diag sigma^2) fitted to the elites. Each is deterministic for its seed, so a search replayed
with the stored objectives asks the same generations again (how --resume continues it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import norm

from reach_ca.campaign.statistics import clopper_pearson

METHODS = ("random", "cma", "cem")


@dataclass(frozen=True)
class MethodSettings:
    """population: points per generation; elite: the cross-entropy method's elite fraction rho;
    smoothing: its alpha (new = alpha * fitted + (1 - alpha) * old); min_sigma: its floor on each
    sigma; sigma0: CMA-ES's initial step (in standard deviations of the nominal distribution);
    adapt: with estimate, the share of the budget the cross-entropy stages may use before the
    final estimation stage."""

    population: int = 12
    elite: float = 0.2
    smoothing: float = 0.7
    min_sigma: float = 0.05
    sigma0: float = 1.0
    adapt: float = 0.5


class RandomSearch:
    """Uniform sampling of the campaign's distribution: z ~ N(0, I), independent of the results."""

    def __init__(self, dim: int, seed: int, settings: MethodSettings = MethodSettings()):
        self.dim, self.s = dim, settings
        self.rng = np.random.default_rng([int(seed), 0x5A4D])

    def ask(self, remaining: int) -> np.ndarray:
        return self.rng.standard_normal((min(self.s.population, remaining), self.dim))

    def tell(self, z: np.ndarray, f: np.ndarray) -> None:
        pass

    def log_weights(self, z: np.ndarray) -> np.ndarray:
        return np.zeros(len(z))


class CMASearch:
    """CMA-ES (cma.CMAEvolutionStrategy) from mean 0 with step sigma0. cma draws from numpy's
    global generator; its state is kept here and swapped in around every call, so nothing else
    in the process moves it."""

    def __init__(self, dim: int, seed: int, settings: MethodSettings = MethodSettings()):
        import cma
        saved = np.random.get_state()
        self.es = cma.CMAEvolutionStrategy(np.zeros(dim), settings.sigma0,
                                           {"popsize": settings.population, "seed": int(seed) + 1, "verbose": -9})
        self.state = np.random.get_state()
        np.random.set_state(saved)

    def _swapped(self, call):
        saved = np.random.get_state()
        np.random.set_state(self.state)
        try:
            return call()
        finally:
            self.state = np.random.get_state()
            np.random.set_state(saved)

    def ask(self, remaining: int) -> np.ndarray:
        z = np.array(self._swapped(self.es.ask))
        return z[:remaining]

    def tell(self, z: np.ndarray, f: np.ndarray) -> None:
        if len(z) == self.es.popsize:           # a truncated last generation is not told
            self._swapped(lambda: self.es.tell(list(z), list(map(float, f))))


class CrossEntropySearch:
    """The cross-entropy method on N(mu, diag sigma^2), from the nominal N(0, I). Optimisation
    (estimate False): the elites are the ceil(rho n) lowest objectives of a generation. Rare
    events (estimate True, the event: objective < 0): the elites are the points at or below the
    level gamma = max(rho-quantile, 0), and their likelihood-ratio (p/q) weighted mean becomes the
    proposal's mean (its sigma stays 1: a mean shift of the nominal); once gamma reaches 0 or
    the adaptation budget (adapt of the budget) is spent, the proposal is frozen and the rest of
    the budget is the final stage the estimate is taken on."""

    def __init__(self, dim: int, seed: int, settings: MethodSettings = MethodSettings(), estimate: bool = False,
                 budget: int = 0):
        self.dim, self.s, self.estimate = dim, settings, estimate
        self.rng = np.random.default_rng([int(seed), 0xCE])
        self.mu, self.sigma = np.zeros(dim), np.ones(dim)
        self.adapt_left = int(settings.adapt * budget) if estimate else 0
        self.frozen = False
        self.levels: list[float] = []

    def ask(self, remaining: int) -> np.ndarray:
        n = min(self.s.population, remaining)
        return self.mu + self.sigma * self.rng.standard_normal((n, self.dim))

    def log_weights(self, z: np.ndarray) -> np.ndarray:
        """log p(z) - log q(z), p = N(0, I), q the current proposal."""
        return gaussian_log_ratio(z, self.mu, self.sigma)

    def tell(self, z: np.ndarray, f: np.ndarray) -> None:
        if self.frozen or len(z) < self.s.population:
            return
        f = np.asarray(f, float)
        if self.estimate:
            self.adapt_left -= len(z)
            gamma = max(float(np.quantile(f, self.s.elite)), 0.0)
            self.levels.append(gamma)
            elite = f <= gamma
            w = np.exp(self.log_weights(z)[elite])
            self._fit(z[elite], w, mean_only=True)
            self.frozen = gamma <= 0.0 or self.adapt_left < self.s.population
        else:
            k = max(2, math.ceil(self.s.elite * len(z)))
            self._fit(z[np.argsort(f, kind="stable")[:k]], np.ones(k))

    def _fit(self, elite: np.ndarray, w: np.ndarray, mean_only: bool = False) -> None:
        if len(elite) == 0 or not np.all(np.isfinite(w)) or w.sum() <= 0:
            return
        w = w / w.sum()
        mu = w @ elite
        if mean_only:
            # The rare-event stages shift the mean only (sigma stays the nominal's 1): fitting the
            # spread too collapses it, since each stage's elites lie in a thin shell beyond the
            # level (measured on a Gaussian tail: the levels stall short of the event).
            self.mu = mu
            return
        sigma = np.sqrt(np.maximum(w @ (elite - mu) ** 2, 0.0))
        a = self.s.smoothing
        self.mu = a * mu + (1 - a) * self.mu
        self.sigma = np.maximum(a * sigma + (1 - a) * self.sigma, self.s.min_sigma)


def estimate_stage_floor(dim: int, elite: float) -> int:
    """The fewest points a rare-event stage needs in `dim` dimensions: the elites' mean (rho n
    points) carries a noise of variance 1 / (rho n) in every coordinate, the ones the event does
    not depend on included, which adds about dim / (rho n) to the variance of the log weights;
    above about 0.5 the final stage's estimate is biased low and its interval stops covering
    (bench/bench_falsify_estimate.py: in 43 dimensions, 3 to 45 percent coverage with stages of 12
    to 250 points, 90 to 95 percent with 500). So n >= 2 dim / rho."""
    return math.ceil(2.0 * dim / elite)


def make_method(name: str, dim: int, seed: int, settings: MethodSettings = MethodSettings(),
                estimate: bool = False, budget: int = 0):
    if name == "random":
        return RandomSearch(dim, seed, settings)
    if name == "cma":
        return CMASearch(dim, seed, settings)
    if name == "cem":
        return CrossEntropySearch(dim, seed, settings, estimate, budget)
    raise ValueError(f"method: expected one of {METHODS}, got {name!r}")


def gaussian_log_ratio(z: np.ndarray, mu: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """(n,) log N(z; 0, I) - log N(z; mu, diag sigma^2) of the rows of z (n, d)."""
    z = np.atleast_2d(z)
    return (norm.logpdf(z).sum(axis=1) - norm.logpdf((z - mu) / sigma).sum(axis=1) + np.log(sigma).sum())


def importance_estimate(log_w: np.ndarray, hit: np.ndarray, confidence: float = 0.95, scale: float = 1.0) -> dict:
    """The importance-sampling estimate of P = E_p[1{event}] from n draws of a proposal q:
    mean(w 1{hit}) with w = p/q, and its normal (CLT) interval mean +- z_(1+c)/2 sd / sqrt(n),
    divided by `scale` (P(feasible), for the conditional probability). With no hit the estimate
    and the interval are 0: the interval then says nothing (`degenerate`)."""
    y = np.exp(np.asarray(log_w, float)) * np.asarray(hit, float)
    n = len(y)
    if n == 0:
        return {"estimate": None, "interval": None, "n": 0, "hits": 0, "degenerate": True}
    m = float(y.mean())
    se = float(y.std(ddof=1) / math.sqrt(n)) if n > 1 else math.inf
    zq = float(norm.ppf(0.5 + confidence / 2))
    hits = int(np.count_nonzero(hit))
    w = np.exp(np.asarray(log_w, float))
    ess = float(w.sum() ** 2 / (w ** 2).sum()) if n else 0.0
    return {"estimate": m / scale, "interval": [max(0.0, m - zq * se) / scale, (m + zq * se) / scale],
            "standard_error": se / scale, "n": n, "hits": hits, "degenerate": hits == 0,
            "effective_sample_size": ess}


def monte_carlo_estimate(hits: int, n: int, confidence: float = 0.95) -> dict:
    """Plain Monte Carlo: hits / n with the exact Clopper-Pearson interval."""
    return {"estimate": hits / n if n else None, "interval": list(clopper_pearson(hits, n, confidence)),
            "n": n, "hits": hits}
