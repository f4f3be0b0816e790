"""Which implementation evaluates planning problems: the compiled numba kernels (the default) or
the numpy reference code they mirror (tests compare the two). The choice is per thread.

    from planners import backend
    with backend.numpy_reference():
        komo.solve()  # evaluated by the numpy code
"""

from __future__ import annotations

import contextlib
import threading
from typing import Iterator


class _State(threading.local):
    compiled = True  # every thread's default (a class attribute: reading it raises nothing)


_STATE = _State()


def compiled() -> bool:
    """Whether this thread evaluates with the numba kernels."""
    return _STATE.compiled


@contextlib.contextmanager
def numpy_reference() -> Iterator[None]:
    """Evaluate with the numpy reference code inside the block (this thread only)."""
    before = compiled()
    _STATE.compiled = False
    try:
        yield
    finally:
        _STATE.compiled = before
