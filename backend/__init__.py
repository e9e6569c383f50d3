"""RGame: crowdsourced, interactive robot learning from demonstration."""

__version__ = "0.1.0"
