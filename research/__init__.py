"""The soccer study (thesis ch. 5): learned policies, training protocols and their evaluation.

* :mod:`backend.loop.policy` — :class:`LearnedPolicy`, a learner acting as a controller;
* :mod:`research.tasks` — the three tasks and the thesis' Table 5.1 figures;
* :mod:`research.hyperparams` — learner settings per task;
* :mod:`research.train_batch` — batch protocol (one demonstration per location);
* :mod:`research.train_hgc` — Human-Gated tutelage with a scripted gate;
* :mod:`research.evaluate_policy` — field tests over seeds, Table 5.1 layout.

Pure Python objects: no web, database or asyncio.
"""

from backend.loop.policy import LearnedPolicy, threshold_discrete

__all__ = ["LearnedPolicy", "threshold_discrete"]
