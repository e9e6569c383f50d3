"""The soccer study (thesis ch. 5): learned policies, training protocols and their evaluation.

* :mod:`backend.study.policy` — :class:`LearnedPolicy`, a learner acting as a controller;
* :mod:`backend.study.tasks` — the three tasks and the thesis' Table 5.1 figures;
* :mod:`backend.study.hyperparams` — learner settings per task;
* :mod:`backend.study.train_batch` — batch protocol (one demonstration per location);
* :mod:`backend.study.train_hgc` — Human-Gated tutelage with a scripted gate;
* :mod:`backend.study.evaluate_policy` — field tests over seeds, Table 5.1 layout.

Pure Python objects: no web, database or asyncio.
"""

from backend.study.policy import LearnedPolicy, threshold_discrete

__all__ = ["LearnedPolicy", "threshold_discrete"]
