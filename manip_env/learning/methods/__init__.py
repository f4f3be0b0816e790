"""The learning methods of ``manip-train``, one module each, by name (``METHODS``).

A method is ``run(settings, env, deadline, log) -> model``: it trains within the wall-clock
``deadline`` (``time.perf_counter()`` seconds), writes what it did into ``log`` (it becomes
``policy.json``) and returns the SB3 model to save. ``register_method(name)`` adds one.
"""

from __future__ import annotations

from typing import Callable

METHODS: dict[str, Callable] = {}


def register_method(name: str) -> Callable[[Callable], Callable]:
    def add(run: Callable) -> Callable:
        METHODS[name] = run
        return run
    return add


from manip_env.learning.methods import imitation, residual, sac_demos  # noqa: E402, F401  (they register)
