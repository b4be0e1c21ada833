"""Servo faults injected into the emulator while a simulated attempt runs."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import numpy as np


class FaultInjector:
    """Injects an occasional servo fault into the emulator while an attempt's motions run.

    With probability ``rate`` per attempt, one of: an overload or overheating shutdown of a random
    arm servo, or a servo that stops answering for a moment (a loose cable), fired after a random
    delay within the first moves. :attr:`current` describes the fault planned for this attempt.
    """

    KINDS = ("overload", "overheating", "silent")

    def __init__(self, emu: Any, rng: np.random.Generator, rate: float, move_s: float,
                 servo_ids: tuple[int, ...] = (1, 2, 4, 6, 7)):
        self.emu, self.rng, self.rate, self.move_s = emu, rng, float(rate), float(move_s)
        self.servo_ids = servo_ids
        self.current: dict[str, Any] | None = None
        self._timers: list[threading.Timer] = []

    def __call__(self, trial: int) -> None:
        self.cancel()
        self.current = None
        if self.rate <= 0 or self.rng.random() >= self.rate:
            return
        kind = str(self.rng.choice(self.KINDS))
        servo = int(self.rng.choice(self.servo_ids))
        delay = float(self.rng.uniform(0.05, 3.0 * self.move_s))
        self.current = {"kind": kind, "servo_id": servo, "delay_s": round(delay, 3)}
        self._later(delay, self._fire, kind, servo)

    def _later(self, delay: float, fn: Callable[..., None], *args: Any) -> None:
        t = threading.Timer(delay, fn, args)
        t.daemon = True
        self._timers.append(t)
        t.start()

    def _fire(self, kind: str, servo: int) -> None:
        if kind == "overload":
            self.emu.inject_overload(servo)
        elif kind == "overheating":
            self.emu.inject_overheating(servo)
        else:
            self.emu.set_silent(servo, True)
            self._later(0.4, self.emu.set_silent, servo, False)

    def cancel(self) -> None:
        for t in self._timers:
            t.cancel()
        self._timers.clear()
