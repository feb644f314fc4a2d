"""Errors the simulation raises; each names what was wrong."""


class SimError(Exception):
    """Base class of simulation errors."""


class UnknownTaskError(SimError, KeyError):
    def __init__(self, name: str, known: list[str]):
        super().__init__(f"unknown task {name!r}; known tasks: {', '.join(sorted(known))}")
        self.name = name

    def __str__(self) -> str:  # KeyError would quote the message
        return self.args[0]


class InvalidActionError(SimError, ValueError):
    """The action has the wrong shape or holds NaN/inf values."""


class PhysicsDivergedError(SimError, RuntimeError):
    """The physics state became NaN/inf (a blow-up); the episode cannot continue until reset."""


class AssetNotFoundError(SimError, FileNotFoundError):
    pass
