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
    if not _all_real(value):  # '0.05' would convert: a string is refused as Gymnasium's options expect numbers
        raise InvalidOptionError(option, value, valid)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidOptionError(option, value, valid) from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < low) or np.any(arr > high):
        raise InvalidOptionError(option, value, valid)
    return arr


def _all_real(value: object) -> bool:
    """Whether ``value`` is a real number or a (nested) sequence of them (no strings, no bools)."""
    import numbers

    import numpy as np

    if isinstance(value, (str, bytes, bool, np.bool_)):
        return False
    if isinstance(value, numbers.Real):
        return True
    if isinstance(value, np.ndarray):
        return value.dtype.kind in "iuf"
    try:
        return all(_all_real(v) for v in value)
    except TypeError:
        return False


def check_number(option: str, value: object, low: float, high: float, what: str = "a number",
                 integer: bool = False):
    """``value`` as a float (or int) within [low, high], a real number and not a string or bool;
    else InvalidOptionError naming ``what``."""
    import math
    import numbers

    valid = f"{what} within [{low:g}, {high:g}]"
    if isinstance(value, (bool, str, bytes)) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise InvalidOptionError(option, value, valid)
    if integer and int(value) != value:
        raise InvalidOptionError(option, value, valid)
    if not low <= value <= high:
        raise InvalidOptionError(option, value, valid)
    return int(value) if integer else float(value)
