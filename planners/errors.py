"""Exception types of the planners package; each names the offending value and the valid ones."""


class PlannerError(Exception):
    """Base class of planners' errors."""


class UnknownNameError(PlannerError, KeyError):
    """A frame, joint, shape, direction or feature name that does not exist."""

    def __init__(self, kind: str, name: object, valid: object) -> None:
        valid_list = sorted(valid) if not isinstance(valid, str) else valid
        super().__init__(f"unknown {kind} {name!r}; valid: {valid_list}")
        self.kind, self.name, self.valid = kind, name, valid

    def __str__(self) -> str:  # KeyError would quote the message
        return self.args[0]


class InvalidArgumentError(PlannerError, ValueError):
    """A value of the wrong shape, size or range (NaN targets, bad scales, ...)."""


class NoDecisionVariablesError(PlannerError):
    """A problem with nothing to optimize."""


class PlanningFailed(PlannerError):
    """A path planner found no path; carries the query."""

    def __init__(self, message: str, query: dict | None = None) -> None:
        super().__init__(message)
        self.query = query or {}
