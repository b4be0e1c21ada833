"""Counting XLA compilations with ``jax.monitoring``, for tests that promise "no recompile".

    with assert_no_recompile("a new tomato count"):
        plan_batch_jit(batch, g)

counts every backend compilation (any jitted function, and eager ops on new shapes) inside the
block, through the public ``jax.monitoring`` duration events rather than a function's private cache.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import jax

_COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"


@contextmanager
def count_compiles() -> Iterator[list[float]]:
    """Yield a list that collects the duration (s) of each XLA compilation run inside the block."""
    seen: list[float] = []

    def listener(event: str, duration: float, **kwargs) -> None:
        if event == _COMPILE_EVENT:
            seen.append(duration)

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield seen
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)


@contextmanager
def assert_no_recompile(what: str = "") -> Iterator[None]:
    """Fail if anything is compiled inside the block; ``what`` says what changed, for the message."""
    with count_compiles() as seen:
        yield
    assert not seen, f"{len(seen)} compilation(s){' after ' + what if what else ''}"
