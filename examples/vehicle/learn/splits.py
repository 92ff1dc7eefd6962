"""Held-out episodes: the splits of policy and estimator training are by episode, never by frame, so the frames
held out come from roads, obstacles and appearances the network never saw."""

from __future__ import annotations

import numpy as np

__all__ = ["train_val_split", "train_val_test_split"]


def train_val_split(n: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Held-out validation *episodes* (never frames of training episodes)."""
    order = np.random.default_rng(seed).permutation(n)
    n_val = max(1, int(round(val_fraction * n))) if n > 1 else 0
    return np.sort(order[n_val:]), np.sort(order[:n_val])


def train_val_test_split(n: int, val_fraction: float = 0.1, test_fraction: float = 0.1, seed: int = 0):
    """Random disjoint episode indices ``(train, val, test)``, each sorted; val and test get at least one.

    Parameters
    ----------
    n : int
        Number of episodes (>= 3).
    val_fraction, test_fraction : float
        Shares of the episodes, each in (0, 1), together below 1.
    seed : int
    """
    if n < 3:
        raise ValueError(f"n must be >= 3 episodes to split into train/val/test, got {n}")
    for name, f in (("val_fraction", val_fraction), ("test_fraction", test_fraction)):
        if not 0 < f < 1:
            raise ValueError(f"{name} must lie in (0, 1), got {f}")
    if val_fraction + test_fraction >= 1:
        raise ValueError(f"val_fraction + test_fraction must be < 1, got {val_fraction + test_fraction}")
    order = np.random.default_rng([seed, 7]).permutation(n)
    n_val = max(1, round(val_fraction * n))
    n_test = max(1, round(test_fraction * n))
    if n_val + n_test >= n:
        raise ValueError(f"{n} episodes leave no training episode with these fractions")
    return np.sort(order[n_val + n_test:]), np.sort(order[:n_val]), np.sort(order[n_val: n_val + n_test])
