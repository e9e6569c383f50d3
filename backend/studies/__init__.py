"""Crowd studies (SPEC §8, docs/studies.md): the rules of a study as plain code, with no
web framework inside — entry parameters (:mod:`.entry`), the state machines of a study and
of a participant (:mod:`.lifecycle`), balanced condition assignment (:mod:`.assignment`),
each trial's plan (:mod:`.trials`) and the completion rules (:mod:`.completion`). The
routes in ``backend/api/routes/studies.py`` and ``participate.py`` call these."""
