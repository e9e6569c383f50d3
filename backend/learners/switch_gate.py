"""A discriminative gate over experts: which expert holds an input, as a softmax.

ROGER's gates are generative: each expert's own Gaussian (Student-t) over the inputs it
holds. Where two subtasks meet they answer the wrong question. On the multimap scorer the
approach's expert is dense along the slow end of the approach, the trap's expert is centred
on the scoop's lowered-head poses, and at the ball — the trap's entry — the approach's
density is 15 nats above the trap's (``python -m research.gate_diagnosis``), so the
temporal ROGER keeps approaching a ball it has reached. The question prediction asks is
discriminative: *which expert's points lie on this side of the boundary*. :class:`SwitchGate`
answers it with a multinomial logistic regression from the (standardised) input to the
expert that holds it, one weight row per expert lineage, trained on the learner's own
labels: an AdaGrad step per demonstrated pair online, and a batch fit (L-BFGS, warm-started)
on the learner's window after a batch move relabels it.

Used in a hidden-Markov step it gives a *scaled likelihood* (the hybrid HMM's trick):
``log p(k | x) − log p(k)`` stands in for ``log p(x | k)`` up to a term common to all
experts.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.optimize import minimize

ADAGRAD_EPS = 1e-8


class SwitchGate:
    """Softmax over expert lineages (module docstring).

    Parameters
    ----------
    dim
        Input dimension.
    l2
        Weight of the ridge penalty on the weights (not the biases), per point.
    lr
        AdaGrad's step size for the online updates.
    """

    def __init__(self, dim: int, l2: float = 1e-3, lr: float = 0.1) -> None:
        self.dim, self.l2, self.lr = dim, float(l2), float(lr)
        self.rows: dict[int, int] = {}  # lineage -> row of W
        self.W = np.zeros((0, dim + 1))
        self.G2 = np.zeros((0, dim + 1))  # AdaGrad's sums of squared gradients
        # Standardisation: running mean and sum of squared deviations (Welford).
        self.n = 0
        self.mean = np.zeros(dim)
        self.m2 = np.zeros(dim)

    # -- features ------------------------------------------------------------------------
    def _scale(self) -> np.ndarray:
        if self.n < 2:
            return np.ones(self.dim)
        return np.sqrt(self.m2 / (self.n - 1)) + 1e-9

    def _features(self, X: np.ndarray) -> np.ndarray:
        Z = (np.atleast_2d(X) - self.mean) / self._scale()
        return np.hstack([Z, np.ones((Z.shape[0], 1))])

    def _row_indices(self, lineages: Sequence[int]) -> np.ndarray:
        new = [k for k in lineages if k not in self.rows]
        if new:
            base = self.W.shape[0]
            self.rows.update({k: base + i for i, k in enumerate(new)})
            pad = np.zeros((len(new), self.dim + 1))
            self.W = np.vstack([self.W, pad])
            self.G2 = np.vstack([self.G2, pad])
        return np.fromiter((self.rows[k] for k in lineages), np.int64, len(lineages))

    # -- inference -----------------------------------------------------------------------
    def log_posterior(self, x: np.ndarray, lineages: Sequence[int]) -> np.ndarray:
        """``log p(k | x)`` over ``lineages`` (an expert with no row yet scores 0 before
        normalising: the uniform share of an untrained gate)."""
        idx = np.fromiter((self.rows.get(k, -1) for k in lineages), np.int64, len(lineages))
        z = np.zeros(len(lineages))
        known = idx >= 0
        if known.any():
            z[known] = self.W[idx[known]] @ self._features(x)[0]
        z -= z.max()
        return z - np.log(np.exp(z).sum())

    # -- learning ------------------------------------------------------------------------
    def update(self, x: np.ndarray, lineage: int, lineages: Sequence[int]) -> None:
        """One AdaGrad step on the pair (``x``, ``lineage``) with the softmax over
        ``lineages`` (the experts competing for it; ``lineage`` among them)."""
        self.n += 1
        delta = x - self.mean
        self.mean = self.mean + delta / self.n
        self.m2 = self.m2 + delta * (x - self.mean)
        if len(lineages) < 2:
            self._row_indices(lineages)
            return
        idx = self._row_indices(lineages)
        f = self._features(x)[0]
        W = self.W[idx]  # the competing rows, gathered once
        z = W @ f
        p = np.exp(z - z.max())
        p /= p.sum()
        p[list(lineages).index(lineage)] -= 1.0
        g = np.outer(p, f)
        g[:, :-1] += self.l2 * W[:, :-1]
        G2 = self.G2[idx] + g * g
        self.G2[idx] = G2
        self.W[idx] = W - self.lr * g / (np.sqrt(G2) + ADAGRAD_EPS)

    def fit(self, X: np.ndarray, labels: np.ndarray, max_iter: int = 300) -> float:
        """Refit on the points ``X`` held by ``labels`` (lineages), warm-started from the
        current weights; the standardisation becomes ``X``'s. Returns the share of ``X``
        the fitted gate gives to the expert holding it."""
        X = np.asarray(X, dtype=float)
        labels = np.asarray(labels, dtype=np.int64)
        if len(X) < 2:
            return 0.0
        lineages = [int(k) for k in np.unique(labels)]
        self.n = len(X)
        self.mean = X.mean(axis=0)
        self.m2 = ((X - self.mean) ** 2).sum(axis=0)
        idx = self._row_indices(lineages)
        col = {k: i for i, k in enumerate(lineages)}
        y = np.fromiter((col[int(k)] for k in labels), np.int64, len(labels))
        F = self._features(X)
        n, d = F.shape
        K = len(lineages)
        onehot = np.zeros((n, K))
        onehot[np.arange(n), y] = 1.0
        l2 = self.l2

        def loss(w: np.ndarray) -> tuple[float, np.ndarray]:
            W = w.reshape(K, d)
            Z = F @ W.T
            Z -= Z.max(axis=1, keepdims=True)
            logp = Z - np.log(np.exp(Z).sum(axis=1, keepdims=True))
            value = -(onehot * logp).sum() / n + 0.5 * l2 * (W[:, :-1] ** 2).sum()
            G = (np.exp(logp) - onehot).T @ F / n
            G[:, :-1] += l2 * W[:, :-1]
            return float(value), G.ravel()

        res = minimize(
            loss, self.W[idx].ravel(), jac=True, method="L-BFGS-B",
            options={"maxiter": max_iter},
        )  # fmt: skip
        self.W[idx] = res.x.reshape(K, d)
        self.G2[idx] = 0.0  # online steps after a refit start at AdaGrad's full rate
        return float(((F @ self.W[idx].T).argmax(axis=1) == y).mean())

    def prune(self, alive: set[int]) -> None:
        """Drop the rows of lineages no longer held by any expert."""
        keep = [k for k in self.rows if k in alive]
        idx = np.fromiter((self.rows[k] for k in keep), np.int64, len(keep))
        self.W, self.G2 = self.W[idx], self.G2[idx]
        self.rows = {k: i for i, k in enumerate(keep)}

    # -- persistence ---------------------------------------------------------------------
    def arrays(self) -> dict[str, np.ndarray]:
        """The state as named arrays (the learner's save format)."""
        return {
            "switch_lineage": np.fromiter(self.rows, np.int64, len(self.rows)),
            "switch_W": self.W.copy(),
            "switch_G2": self.G2.copy(),
            "switch_n": np.array([self.n], dtype=np.int64),
            "switch_mean": self.mean.copy(),
            "switch_m2": self.m2.copy(),
        }

    def load(self, arrays: dict[str, np.ndarray]) -> None:
        """Restore :meth:`arrays`; ValueError (state unchanged) if they do not fit."""
        lin, W, G2 = arrays["switch_lineage"], arrays["switch_W"], arrays["switch_G2"]
        n, mean, m2 = arrays["switch_n"], arrays["switch_mean"], arrays["switch_m2"]
        L, d = lin.shape[0], self.dim + 1
        if lin.dtype.kind != "i" or W.shape != (L, d) or G2.shape != (L, d):
            raise ValueError("switch gate arrays have the wrong shape")
        if n.shape != (1,) or mean.shape != (self.dim,) or m2.shape != (self.dim,):
            raise ValueError("switch gate statistics have the wrong shape")
        if not all(np.all(np.isfinite(a)) for a in (W, G2, mean, m2)) or int(n[0]) < 0:
            raise ValueError("switch gate arrays must be finite")
        if len(set(lin.tolist())) != L or (G2 < 0).any() or (m2 < 0).any():
            raise ValueError("switch gate arrays are inconsistent")
        self.rows = {int(k): i for i, k in enumerate(lin.tolist())}
        self.W, self.G2 = W.astype(float), G2.astype(float)
        self.n, self.mean, self.m2 = int(n[0]), mean.astype(float), m2.astype(float)


__all__ = ["SwitchGate"]
