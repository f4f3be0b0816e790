"""Exception types of manip_env: every one names the offending value."""


class ManipEnvError(Exception):
    """Base class of manip_env's errors."""


class InvalidOptionError(ManipEnvError, ValueError):
    """An option value outside the valid ones."""

    def __init__(self, option: str, value: object, valid: object) -> None:
        super().__init__(f"invalid {option} {value!r}; valid values: {valid}")
        self.option, self.value, self.valid = option, value, valid


def check_choice(option: str, value: object, valid: tuple) -> None:
    """Raise InvalidOptionError unless ``value`` is one of ``valid``."""
    if value not in valid:
        raise InvalidOptionError(option, value, list(valid))


def check_lengths(option: str, value: object, n: int, low: float, high: float, what: str = "lengths [m]"):
    """``value`` as a float array of ``n`` finite entries within [low, high]; else InvalidOptionError."""
    import numpy as np

    valid = f"{n} {what} within [{low:g}, {high:g}]"
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidOptionError(option, value, valid) from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < low) or np.any(arr > high):
        raise InvalidOptionError(option, value, valid)
    return arr
