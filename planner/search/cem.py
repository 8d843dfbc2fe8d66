"""The cross-entropy method over a vector of numbers, with no knowledge of what it scores.

Each iteration samples around a Gaussian (its mean always among the samples), keeps the elites
(the best of the new samples and of the elites so far: a scored candidate is never lost) and
refits the Gaussian to them. As MuJoCo MPC's and hydrax's sampling planners, on a fixed seed.
"""

from __future__ import annotations

import numpy as np

from planner.search.config import MIN_SIGMA_FRACTION


class CrossEntropy:
    def __init__(self, sigma0: np.ndarray, n_elite: int, seed: int | list[int]) -> None:
        self.mean = np.zeros_like(sigma0, dtype=np.float64)
        self.sigma = np.asarray(sigma0, dtype=np.float64).copy()
        self._floor = MIN_SIGMA_FRACTION * self.sigma
        self._n_elite = n_elite
        self._rng = np.random.default_rng(seed)
        self._elites = np.empty((0, self.mean.size))
        self._elite_costs = np.empty(0)

    def ask(self, n: int) -> np.ndarray:
        """(n, dim) samples: the current mean, then n - 1 draws around it."""
        draws = self.mean + self.sigma * self._rng.standard_normal((n - 1, self.mean.size))
        return np.vstack([self.mean, draws])

    def tell(self, thetas: np.ndarray, costs: np.ndarray) -> None:
        pool = np.vstack([self._elites, thetas])
        pool_costs = np.concatenate([self._elite_costs, costs])
        # stable, so equal costs keep the older candidate: the same inputs give the same search
        best = np.argsort(pool_costs, kind="stable")[: self._n_elite]
        self._elites, self._elite_costs = pool[best], pool_costs[best]
        self.mean = self._elites.mean(axis=0)
        self.sigma = np.maximum(self._elites.std(axis=0), self._floor)
