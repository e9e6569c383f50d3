"""Temporal ROGER: experts that persist and transitions between them, learned online (§4.4.2).

ROGER (:mod:`backend.learners.roger`) treats every pair as exchangeable: each point picks
its expert by a CRP over expert sizes, and prediction samples an expert afresh every tick.
A demonstration is not exchangeable: a demonstrator runs one subtask for a while, then
switches, and switches in a pattern (seek → trap → aim → kick on the multimap scorer).
The thesis names the step (§4.4.2, ch. 6): "from the sequence of experts over time we can
determine the transition probabilities, and use those during prediction". This learner
does that inside the particle filter, with the sticky HDP-HMM's prior (Fox et al. 2011) in
place of the CRP:

* **Inference.** Every particle carries its active expert (the one that absorbed the
  previous point) and transition counts ``n_{j→k}`` between its experts (keyed by expert
  lineage, which copy-on-write keeps). The prior of the next point's expert given the
  active one ``j`` is

  ``p(k | j) = (n_{j→k} + κ [k = j] + β · crp(k)) / (n_{j→·} + κ + β)``

  with ``crp`` ROGER's CRP over expert sizes (a new expert: ``α / (N + α)``), ``κ``
  (``persistence``) the self-transition bias that keeps an expert for a run, and ``β``
  (``transition_beta``) the weight of the CRP base. Nothing else changes: each candidate is
  still weighted by its gate and SOGP likelihood, resampled, and absorbed. The number of
  experts is still chosen by the data (the base keeps a new expert possible after every
  expert); no subtask label is read, and none can be given (the interface is ROGER's).
* **Prediction.** An online Viterbi pass over the best particle's experts: the score
  ``δ(j)`` of the best expert sequence ending in ``j`` is carried over ticks and extended
  by the learned transitions and each expert's gate density of the new input,
  ``δ'(k) = St(x | gate_k)^g · max_j δ(j) p(k | j)``; the expert with the best score
  answers (its SOGP mean and variance, hence the confidence Dogged Learning arbitrates
  with). Max-product rather than the forward filter's sum: with no evidence either way the
  forward belief drifts to the chain's stationary mix and its argmax flips on gate noise,
  where the best path keeps its expert (staying costs ``p(j | j)`` per tick, switching
  ``p(k | j)`` once, so a switch needs the gates to outweigh it). An
  update (a demonstrated pair) sets the belief to the expert that absorbed it: while the
  teacher drives, the learner follows the teacher's subtask; when it drives itself, the
  learned transitions decide when to switch, and an expert runs until the perception says
  the next one is more likely.

The belief starts (and after a save/load stays) where the last update left it. There is no
episode boundary in the interface: the demonstrations' own order teaches the transition
from the end of one episode to the start of the next.

Cost on top of ROGER: per tick and particle one pass over its experts for the transition
prior, plus, in prediction, ``O(K · |support of b|)`` for the propagation (the scores are
pruned below ``10⁻⁴`` of the best, so they hold a few experts).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from backend.learners.base import LearnerFormatError, confidence_from_variance
from backend.learners.registry import register
from backend.learners.roger import ROGER, ROGERConfig, _Particle
from backend.learners.split_refinement import (
    SplitRefinementConfig,
    refine_splits,
    window_holds_all,
)
from backend.learners.switch_gate import SwitchGate

_PRUNE = 1e-4
_CONFIDENCE_TOP = 8  # experts whose predictive variance the Viterbi step reads (switch_confidence)
_SWITCH_PRUNE_EVERY = 256  # updates between dropping the switch gate's dead lineages


class ROGERTemporalConfig(ROGERConfig):
    """ROGER's settings plus the transition prior (see the module docstring).

    Attributes
    ----------
    persistence : float
        ``κ``: pseudo-counts on staying with the active expert (the sticky HDP-HMM's
        self-transition bias). Larger keeps experts for longer runs.
    transition_beta : float
        ``β``: weight of ROGER's CRP base in each expert's transition row; small lets the
        learned counts speak sooner.
    switch_gate_power : float
        Extra exponent ``h`` on the gate densities in prediction's Viterbi step
        (``St(x | gate)^{g h}``). In 24-D the gates of two experts differ by hundreds of nats
        on most inputs, which swamps any transition probability: the learner then answers
        with the expert of the best gate every tick, as if it had no memory. ``h < 1``
        lets the learned transitions and the persistence decide where the gates are close.

    max_run : float
        In prediction an expert may stay active for at most ``max_run`` times its longest
        run in the learned stream (consecutive points it absorbed, counted per particle
        online); then the best path must leave it (a truncated duration, semi-Markov).
        0: no limit.
    switch_gate : {"softmax", "density"}
        What scores the experts against the input in prediction's Viterbi step.
        ``"softmax"``: a multinomial logistic regression from the input to the expert
        holding it (:class:`~backend.learners.switch_gate.SwitchGate`, learned online from
        the best particle's labels and refit on the window after a batch move), as a scaled
        likelihood ``(log p(k | x) − log p(k))^·switch_power``; it draws the boundary
        between two experts where their points meet, where the gates' densities put it
        where one expert's cloud thins out. ``"density"``: the gates' densities
        ``St(x | gate)^{g h}`` (``switch_gate_power``).
    switch_power : float
        Exponent on the softmax's scaled likelihood.
    switch_l2 : float
        The softmax's ridge penalty per point.
    switch_lr : float
        AdaGrad's step size for the softmax's online updates.
    switch_confidence : float
        Weight ``c`` of what each expert knows at the input in prediction's Viterbi step:
        ``c · D/2 · log(σ²_prior / σ²_k(x))`` added to the expert's score, ``σ²_k(x)`` its
        SOGP's predictive variance (computed for the :data:`_CONFIDENCE_TOP` best-scored
        experts; the others, as an expert with no data there, get 0). Where the robot has
        drifted from the demonstrated states, an expert whose gate is broad because it holds
        few points outscores the large experts' sharp gates, and its SOGP, knowing nothing
        there, stops the robot; the term keeps the path with experts that have seen such
        perceptions. 0: off. Default 1: on the tuning seeds of all three soccer tasks
        (13 × 1 each) it scores 85 of 130 against 77 on the multimap scorer, 52 of 78
        against 46 on the unimap scorer and 121 of 156 against 114 for the goalie.
    consolidation : SplitRefinementConfig or None
        The consolidation step (:meth:`ROGERTemporal.consolidate`): split moves of the
        predicting particle's experts on the window under a sticky HDP-HMM sequence prior
        (:func:`~backend.learners.split_refinement.refine_splits`), then the transitions
        and the switch gate recounted from the new labels. ``None``: no consolidation.
    """

    persistence: float = Field(20.0, ge=0, le=1e6)
    transition_beta: float = Field(1.0, ge=1e-6, le=1e6)
    switch_gate_power: float = Field(0.3, gt=0, le=1)
    max_run: float = Field(1.0, ge=0, le=1e6)
    switch_gate: Literal["softmax", "density"] = "density"
    switch_power: float = Field(1.0, gt=0, le=100)
    switch_l2: float = Field(1e-3, gt=0, le=1e3)
    switch_lr: float = Field(0.1, gt=0, le=10)
    switch_confidence: float = Field(1.0, ge=0, le=100)
    consolidation: SplitRefinementConfig | None = None


def _lineages(p: _Particle) -> dict[int, int]:
    return {e.uid: e.lineage for e in p.experts}


@register
class ROGERTemporal(ROGER):
    """ROGER whose particles carry their active expert and learn transitions between experts.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> x = rng.uniform(-1, 1, (400, 1))
    >>> branch = ((np.arange(400) // 40) % 2)[:, None]   # runs of 40 ticks on each branch
    >>> y = np.where(branch == 0, 0.6, -0.6) + 0.3 * x + 0.03 * rng.normal(size=(400, 1))
    >>> model = ROGERTemporal(1, 1, ROGERTemporal.Config(w=0.5, noise=0.01), seed=0)
    >>> model.update_many(x, y)
    >>> outs = [model.predict([v])[0][0] for v in np.linspace(-1, 1, 30)]
    >>> bool(np.all(np.sign(outs) == np.sign(outs[0])))   # one expert answers the sweep
    True
    """

    kind = "roger_temporal"
    Config = ROGERTemporalConfig
    config: ROGERTemporalConfig
    temporal: ClassVar[bool] = True

    # -- state ---------------------------------------------------------------------------
    def reset(self) -> None:
        super().reset()
        for p in self.particles_:
            p.trans = {}
            p.longest = {}
        self.belief_: dict[int, float] = {}  # lineage -> probability of being active
        self.run_: dict[int, int] = {}  # lineage -> ticks its best path has stayed in it
        cfg = self.config
        self.switch_ = SwitchGate(self.in_dim, cfg.switch_l2, cfg.switch_lr)

    def begin_episode(self) -> None:
        """Forget which expert is active (a new episode: the next prediction starts from
        the experts' sizes and the gates, not from where the last episode ended)."""
        self.belief_ = {}
        self.run_ = {}

    # -- inference -----------------------------------------------------------------------
    def _crp_log(self, p: _Particle, sticky_uid: int) -> np.ndarray:
        """log prior of each expert of ``p`` (and, last, of a new one) given the active
        expert ``sticky_uid``: the sticky transition row over ROGER's CRP base."""
        base = super()._crp_log(p, -1)
        if sticky_uid < 0 or p.trans is None:
            return base
        j = next((e.lineage for e in p.experts if e.uid == sticky_uid), None)
        if j is None:
            return base
        return self._row_log(p, j, base)

    def _row_log(self, p: _Particle, j: int, base: np.ndarray) -> np.ndarray:
        cfg = self.config
        row = p.trans.get(j, {}) if p.trans is not None else {}
        counts = np.fromiter((row.get(e.lineage, 0.0) for e in p.experts), float, len(p.experts))
        counts = np.append(counts, 0.0)
        stay = np.fromiter((e.lineage == j for e in p.experts), float, len(p.experts))
        counts[:-1] += cfg.persistence * stay
        with np.errstate(divide="ignore"):
            num = counts + cfg.transition_beta * np.exp(base)
            total = sum(row.values()) + cfg.persistence + cfg.transition_beta
            return np.log(num) - math.log(total)

    def _candidates_prior(
        self,
        particles: list[_Particle],
        c_row: np.ndarray,
        c_par: np.ndarray,
        sizes: np.ndarray,
    ) -> np.ndarray:
        """``log w_p`` plus each candidate's transition prior from its particle's active
        expert (:meth:`_crp_log`), particle by particle."""
        return np.concatenate([p.log_w + self._crp_log(p, p.last) for p in particles])

    def _apply(
        self,
        x: np.ndarray,
        y: np.ndarray,
        parents: list[_Particle],
        c_par: np.ndarray,
        c_row: np.ndarray,
        weights: np.ndarray,
    ) -> None:
        from_lineage = [_lineages(p).get(p.last, -1) for p in parents]
        super()._apply(x, y, parents, c_par, c_row, weights)
        for s, pi in zip(self.particles_, c_par, strict=True):
            parent = parents[pi]
            trans = dict(parent.trans or {})
            j = from_lineage[pi]
            if j >= 0:
                k = _lineages(s)[s.last]
                row = dict(trans.get(j, {}))
                row[k] = row.get(k, 0.0) + 1.0
                trans[j] = row
            s.trans = trans
            # Run lengths (max_run): the run goes on if the same lineage absorbed the point.
            k = _lineages(s)[s.last]
            s.run = parent.run + 1 if k == j else 1
            longest = parent.longest or {}
            if s.run > longest.get(k, 0):
                longest = {**longest, k: s.run}
            s.longest = longest
        # The demonstrated pair says which expert is active now.
        best = self.particles_[self.best_particle()]
        active = _lineages(best)[best.last]
        self.belief_ = {active: 1.0}
        self.run_ = {}
        if self.config.switch_gate == "softmax":
            self.switch_.update(x, active, [e.lineage for e in best.experts])
            if self.n_seen_ % _SWITCH_PRUNE_EVERY == 0:
                self.switch_.prune({e.lineage for q in self.particles_ for e in q.experts})

    def recount_transitions(self) -> None:
        """Rebuild every particle's transition counts and longest runs from its window
        labels in arrival order, and refit the switch gate on the best particle's (after a
        batch move such as :meth:`gibbs_refine` changed the labels). Points older than the
        window keep no count."""
        self.refit_switch_gate()
        self._recount_runs()

    def _recount_runs(self) -> None:
        """The transition counts and run lengths of :meth:`recount_transitions`."""
        valid = np.flatnonzero(self.win_t_ >= 0)
        order = valid[np.argsort(self.win_t_[valid])]
        t = self.win_t_[order]
        for p in self.particles_:
            lin = _lineages(p)
            z = [lin.get(int(u), -1) for u in p.z[order]]
            trans: dict[int, dict[int, float]] = {}
            longest: dict[int, int] = {}
            run = 1 if z else 0
            for i in range(1, len(z)):
                if t[i] != t[i - 1] + 1 or z[i - 1] < 0 or z[i] < 0:
                    run = 1
                    continue
                row = trans.setdefault(z[i - 1], {})
                row[z[i]] = row.get(z[i], 0.0) + 1.0
                run = run + 1 if z[i] == z[i - 1] else 1
                if run > longest.get(z[i], 0):
                    longest[z[i]] = run
            for k in z:
                if k >= 0:
                    longest.setdefault(k, 1)
            p.trans = trans
            p.longest = longest
            p.run = run

    def refit_switch_gate(self) -> float:
        """Refit the softmax switch gate on the window, labelled by the best particle's
        experts (the online steps' labels are the ones each point got on arrival; a batch
        move may have changed them since). Returns the share of the window it labels as
        the particle does (0 with the density gate, which has nothing to fit)."""
        if self.config.switch_gate != "softmax":
            return 0.0
        p = self.particles_[self.best_particle()]
        lin = _lineages(p)
        slots = np.flatnonzero(self.win_t_ >= 0)
        labels = np.array([lin.get(int(u), -1) for u in p.z[slots]], dtype=np.int64)
        held = labels >= 0
        self.switch_.prune(set(lin.values()))
        return self.switch_.fit(self.win_X_[slots[held]], labels[held])

    @property
    def consolidates(self) -> bool:  # type: ignore[override]
        return self.config.consolidation is not None

    def consolidate(self) -> dict[str, Any] | None:
        """Split the predicting particle's experts where the sequence prior says a whole
        expert holds two behaviours (``consolidation``), then recount the transitions and
        refit the switch gate on the new labels (:meth:`recount_transitions`).

        Returns the :class:`~backend.learners.split_refinement.SplitReport` as a dict, or
        None when there is nothing to do: no ``consolidation`` setting, nothing learned, or
        more points learned than the window holds (the split moves rebuild experts from all
        of their points)."""
        settings = self.config.consolidation
        if settings is None or not self.consolidation_ready():
            return None
        report = refine_splits(self, **settings.model_dump())
        self.recount_transitions()
        return dataclasses.asdict(report)

    def consolidation_ready(self) -> bool:
        """It has a ``consolidation`` setting, has learned something, and its window still
        holds every point of the predicting particle (the split moves rebuild experts from
        all of their points; false for good once a session outgrows ``window``)."""
        return self.config.consolidation is not None and window_holds_all(self)

    def gibbs_refine(
        self,
        sweeps: int = 1,
        rng: np.random.Generator | None = None,
        all_particles: bool = False,
    ) -> int:
        moved = super().gibbs_refine(sweeps, rng, all_particles)
        if moved:
            self.recount_transitions()
        return moved

    # -- prediction ----------------------------------------------------------------------
    def transition_matrix(self) -> tuple[list[int], np.ndarray]:
        """The best particle's experts (lineages) and the transition probabilities between
        them (rows: from, columns: to; the mass of opening a new expert left out)."""
        p = self.particles_[self.best_particle()]
        base = super()._crp_log(p, -1)
        T = np.array([np.exp(self._row_log(p, e.lineage, base)[:-1]) for e in p.experts])
        return [e.lineage for e in p.experts], T.reshape(len(p.experts), len(p.experts))

    def longest_runs(self) -> dict[int, int]:
        """The best particle's longest run of each expert (lineage) in the stream it
        learned, counted online (and recounted from the window after a batch move)."""
        return dict(self.particles_[self.best_particle()].longest or {})

    def _viterbi_step(self, x: np.ndarray, p: _Particle) -> tuple[np.ndarray, np.ndarray]:
        """Score of each expert of ``p`` being the active one at ``x``: the best path's,
        ``max_j δ(j) p(k | j) · St(x | gate_k)^g`` (online Viterbi, max-product), scaled to
        sum to 1, and for each expert whether its best path stays in it (its run goes on);
        does not store them. With ``max_run`` a path whose run in ``k`` has reached its
        limit cannot stay in ``k``."""
        self._use_cache(x)
        base = super()._crp_log(p, -1)
        K = len(p.experts)
        index = {e.lineage: i for i, e in enumerate(p.experts)}
        prior = np.full(K, -np.inf)
        stay = np.zeros(K, dtype=bool)
        cap = self.config.max_run
        longest = (p.longest or {}) if cap > 0 else {}
        for j, d in self.belief_.items():
            if j not in index:
                continue
            row = math.log(d) + self._row_log(p, j, base)[:-1]
            i = index[j]
            if cap > 0 and self.run_.get(j, 1) >= cap * max(longest.get(j, 1), 1):
                row[i] = -np.inf  # its run is over: the path must switch
            better = row > prior
            prior = np.where(better, row, prior)
            stay[better] = False
            if better[i]:
                stay[i] = True
        if not np.isfinite(prior).any():  # no active expert known (nothing learned yet)
            prior = base[:-1]
        logit = prior + self._switch_scores(x, p)
        if self.config.switch_confidence > 0 and K > 1:
            logit = logit + self.config.switch_confidence * self._knowledge(x, p, logit)
        prob = np.exp(logit - logit.max())
        return prob / prob.sum(), stay

    def _knowledge(self, x: np.ndarray, p: _Particle, logit: np.ndarray) -> np.ndarray:
        """``D/2 · log(σ²_prior / σ²_k(x))`` of the best-scored experts (0 for the rest):
        how much more than the prior each expert's SOGP knows at ``x``, in nats of a
        Gaussian predictive's normaliser."""
        out = np.zeros(len(logit))
        live = np.flatnonzero(np.isfinite(logit))
        top = live[np.argsort(logit[live])[-_CONFIDENCE_TOP:]]
        for j in top:
            var = self._gp_mean_var(x, p.experts[j])[1]
            out[j] = 0.5 * self.out_dim * math.log(self.prior_var_ / max(var, 1e-12))
        return out

    def _switch_scores(self, x: np.ndarray, p: _Particle) -> np.ndarray:
        """How well each expert of ``p`` explains ``x``, in the Viterbi step's log units
        (``switch_gate``)."""
        cfg = self.config
        if cfg.switch_gate == "density":
            return cfg.switch_gate_power * self._gate_rows(x)[p.rows]
        sizes = self.bank_.n[p.rows] + 1.0
        log_prior = np.log(sizes / sizes.sum())
        post = self.switch_.log_posterior(x, [e.lineage for e in p.experts])
        return cfg.switch_power * (post - log_prior)

    def _expert_probs(self, x: np.ndarray, p: _Particle) -> np.ndarray:
        return self._viterbi_step(x, p)[0]

    def _predict(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        p = self.particles_[self.best_particle()]
        if not p.experts:
            return np.zeros(self.out_dim), 0.0
        prob, stay = self._viterbi_step(x, p)
        k = int(np.argmax(prob))
        keep = prob >= _PRUNE * prob[k]
        runs = self.run_
        self.belief_ = {}
        self.run_ = {}
        for e, q, on, st in zip(p.experts, prob, keep, stay, strict=True):
            if on:
                self.belief_[e.lineage] = float(q / prob[k])
                self.run_[e.lineage] = runs.get(e.lineage, 1) + 1 if st else 1
        self.last_predicted_ = p.experts[k].lineage
        mean, var = self._predict_from(x, p, prob, k)
        conf = confidence_from_variance(var, self.noise_, self.prior_var_)
        return np.array(mean, dtype=float), float(conf)

    def active_expert(self) -> int:
        """Lineage of the expert the belief rates most probable (−1 if none)."""
        if not self.belief_:
            return -1
        return max(self.belief_.items(), key=lambda kv: kv[1])[0]

    # -- persistence ---------------------------------------------------------------------
    def _state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        meta, arrays = super()._state()
        rows = [
            (pi, j, k, c)
            for pi, p in enumerate(self.particles_)
            for j, row in (p.trans or {}).items()
            for k, c in row.items()
        ]
        arrays["trans_particle"] = np.array([r[0] for r in rows], dtype=np.int64)
        arrays["trans_from"] = np.array([r[1] for r in rows], dtype=np.int64)
        arrays["trans_to"] = np.array([r[2] for r in rows], dtype=np.int64)
        arrays["trans_count"] = np.array([r[3] for r in rows], dtype=float)
        runs = [
            (pi, k, n) for pi, p in enumerate(self.particles_) for k, n in (p.longest or {}).items()
        ]
        arrays["longest_particle"] = np.array([r[0] for r in runs], dtype=np.int64)
        arrays["longest_lineage"] = np.array([r[1] for r in runs], dtype=np.int64)
        arrays["longest_run"] = np.array([r[2] for r in runs], dtype=np.int64)
        arrays["current_run"] = np.array([p.run for p in self.particles_], dtype=np.int64)
        arrays["belief_lineage"] = np.array(list(self.belief_), dtype=np.int64)
        arrays["belief_p"] = np.array(list(self.belief_.values()), dtype=float)
        arrays.update(self.switch_.arrays())
        return meta, arrays

    def _set_state(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        super()._set_state(meta, arrays)
        try:
            tp, tf, tt, tc = (
                arrays[k] for k in ("trans_particle", "trans_from", "trans_to", "trans_count")
            )
            bl, bp = arrays["belief_lineage"], arrays["belief_p"]
            n = tp.shape[0]
            if any(a.shape != (n,) for a in (tf, tt, tc)) or bl.shape != bp.shape:
                raise ValueError("transition arrays have the wrong shape")
            for a in (tp, tf, tt, bl):
                if a.dtype.kind != "i":
                    raise ValueError("transition indices must be integers")
            if not (np.all(np.isfinite(tc)) and np.all(tc >= 0) and np.all(np.isfinite(bp))):
                raise ValueError("transition counts must be finite and non-negative")
            if n and (tp.min() < 0 or tp.max() >= len(self.particles_)):
                raise ValueError("transition counts name an unknown particle")
        except (KeyError, ValueError) as exc:
            self.reset()
            raise LearnerFormatError(f"temporal ROGER state malformed: {exc}") from exc
        for p in self.particles_:
            p.trans = {}
        for pi, j, k, c in zip(tp.tolist(), tf.tolist(), tt.tolist(), tc.tolist(), strict=True):
            trans = self.particles_[pi].trans
            assert trans is not None
            trans.setdefault(j, {})[k] = float(c)
        self.belief_ = {int(j): float(b) for j, b in zip(bl, bp, strict=True)}
        self._set_runs(arrays)
        self.run_ = {}  # not saved: a loaded learner's runs start afresh
        self._set_switch(arrays)

    def _set_switch(self, arrays: dict[str, np.ndarray]) -> None:
        cfg = self.config
        self.switch_ = SwitchGate(self.in_dim, cfg.switch_l2, cfg.switch_lr)
        if "switch_W" not in arrays:  # a file from before the switch gate: fit it
            self.refit_switch_gate()
            return
        try:
            self.switch_.load(arrays)
        except (KeyError, ValueError) as exc:
            self.reset()
            raise LearnerFormatError(f"temporal ROGER state malformed: {exc}") from exc

    def _set_runs(self, arrays: dict[str, np.ndarray]) -> None:
        names = ("longest_particle", "longest_lineage", "longest_run", "current_run")
        if not all(k in arrays for k in names):  # a file from before run lengths: recount
            trans = [p.trans for p in self.particles_]
            self._recount_runs()  # the switch gate is _set_switch's
            for p, t in zip(self.particles_, trans, strict=True):
                p.trans = t
            return
        lp, ll, lr, cur = (arrays[k] for k in names)
        n = lp.shape[0]
        if (
            ll.shape != (n,)
            or lr.shape != (n,)
            or cur.shape != (len(self.particles_),)
            or any(a.dtype.kind != "i" for a in (lp, ll, lr, cur))
            or (n and (lp.min() < 0 or lp.max() >= len(self.particles_) or lr.min() < 1))
        ):
            self.reset()
            raise LearnerFormatError("temporal ROGER state malformed: bad run lengths")
        for p, r in zip(self.particles_, cur.tolist(), strict=True):
            p.longest = {}
            p.run = int(r)
        for pi, k, r in zip(lp.tolist(), ll.tolist(), lr.tolist(), strict=True):
            longest = self.particles_[pi].longest
            assert longest is not None
            longest[int(k)] = int(r)

    # -- dashboard -----------------------------------------------------------------------
    def introspect(self) -> dict[str, Any]:
        info = super().introspect()
        best = self.particles_[self.best_particle()]
        trans = best.trans or {}
        info["active_expert"] = self.active_expert()
        info["expert_lineages"] = [e.lineage for e in best.experts]
        info["transitions"] = sum(c for j, row in trans.items() for k, c in row.items() if j != k)
        return info


__all__ = ["ROGERTemporal", "ROGERTemporalConfig"]
