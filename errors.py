"""User-facing errors: one line that names what is wrong; the CLI prints it and exits non-zero."""


class CvloopError(Exception):
    """Base of every error the user can cause (bad input, impossible request)."""


class WorldSpecError(CvloopError):
    """A world spec that cannot be parsed or names an unknown kind / option."""


class NetworkBuildError(CvloopError):
    """A road network that SUMO's tools could not build, or one with no drivable road."""


class RouteError(CvloopError):
    """A route that the network cannot provide (too long, no drivable edge)."""


class SimulationError(CvloopError):
    """SUMO failed while running."""


class Stopped(KeyboardInterrupt):
    """A run stopped by a signal (SIGINT, SIGTERM, SIGHUP): handled as an interrupt (what was measured is
    written, marked incomplete); ``signum`` gives the exit code 128 + signum."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum
