"""A caller's way to end a long simulation between two of its steps.

A finite-strain simulation runs for seconds to minutes, and a refinement's Jacobian is a batch of
several. A stop (Ctrl-C) that is checked only between evaluations waits for the whole batch: over a
minute on Table I's three-element refinement. The caller states how to tell that a stop was asked,

    with stop_when(lambda: stop.requested):
        ...            # every simulation inside polls it once a time step

and the step loops call :func:`poll`, which raises ``KeyboardInterrupt`` once the innermost
``stop_when``'s test is true. Outside any ``stop_when``, :func:`poll` costs one list check and never
raises. The kernels know nothing of who asks (``kernels`` never imports ``sweep``).
"""
from __future__ import annotations

from contextlib import contextmanager

_TESTS: list = []        # the stop tests in force, innermost last


@contextmanager
def stop_when(asked):
    """Within the block, :func:`poll` raises KeyboardInterrupt once ``asked()`` is true."""
    _TESTS.append(asked)
    try:
        yield
    finally:
        _TESTS.pop()


def poll() -> None:
    """Raise KeyboardInterrupt if the innermost :func:`stop_when` test says a stop was asked."""
    if _TESTS and _TESTS[-1]():
        raise KeyboardInterrupt
