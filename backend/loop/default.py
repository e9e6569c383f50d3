"""The default controller (thesis §3.3.2): acts when neither demonstrator nor learner is
confident enough. It carries no task knowledge; like the thesis we stop and await
instruction, i.e. all-zero actuation in physical units (clipped into the space, for spaces
whose range excludes 0). A platform declares its own default as
:meth:`~backend.sim.platform.Platform.default_action` (the base class's is that zero
action); :func:`platform_default` wraps it as the loop's controller.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from backend.sim.platform import Platform
from backend.sim.spaces import Space


@runtime_checkable
class DefaultController(Protocol):
    """Anything that maps a perception (physical units) to an action (physical units)."""

    def action(self, perception: np.ndarray) -> np.ndarray: ...


class ZeroController:
    """Always the zero action (clipped to ``space``): "stop all activity and await
    instruction".

    Examples
    --------
    >>> from backend.sim.spaces import Dim, Space
    >>> ZeroController(Space([Dim("v", -1, 1), Dim("tail", 0.5, 1)])).action(np.zeros(3))
    array([0. , 0.5])
    """

    def __init__(self, space: Space) -> None:
        self._action = space.clip(np.zeros(len(space)))
        self._action.setflags(write=False)

    def action(self, perception: np.ndarray) -> np.ndarray:
        return self._action.copy()


class _PlatformDefault:
    def __init__(self, platform: Platform) -> None:
        self._platform = platform

    def action(self, perception: np.ndarray) -> np.ndarray:
        return np.asarray(self._platform.default_action(perception), dtype=float)


def platform_default(platform: Platform) -> DefaultController:
    """The platform's declared default controller (:meth:`Platform.default_action`)."""
    return _PlatformDefault(platform)
