"""The Dogged Learning loop (thesis Algorithm 3.1) as plain objects: arbitration by confidence
(Table 3.1), the demonstrator adapters, the default controller and :class:`DoggedLoop`, whose
``tick(TickInput) -> Tick`` is one whole step."""

from backend.loop.arbitration import Arbitration, arbitrate
from backend.loop.default import DefaultController, ZeroController, platform_default
from backend.loop.demonstrator import (
    ControllerDemonstrator,
    Demonstration,
    Demonstrator,
    HelpedHuman,
    HumanDemonstrator,
    HumanGatedController,
    NullDemonstrator,
)
from backend.loop.dogged import NO_INPUT, Decision, DoggedLoop, Prediction, Sample, Tick, TickInput
from backend.protocol import ControlMode, Source

__all__ = [
    "NO_INPUT",
    "Arbitration",
    "ControlMode",
    "ControllerDemonstrator",
    "Decision",
    "DefaultController",
    "Demonstration",
    "Demonstrator",
    "DoggedLoop",
    "HelpedHuman",
    "HumanDemonstrator",
    "HumanGatedController",
    "NullDemonstrator",
    "Prediction",
    "Sample",
    "Source",
    "Tick",
    "TickInput",
    "ZeroController",
    "arbitrate",
    "platform_default",
]
