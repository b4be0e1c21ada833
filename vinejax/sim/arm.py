"""The emulated PincherX 150: an arm driver connected to a servo-chain emulator on a pty.

    from vinejax.sim.arm import start_sim_arm
    with start_sim_arm() as (arm, emu):
        arm.home()
        emu.inject_overload(4)

Everything goes through the real dynamixel-sdk and the emulator's bytes; nothing is mocked.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from vinejax.drivers.arm import PincherArm
from vinejax.sim.emulator import ServoChainEmulator


@contextmanager
def start_sim_arm(*, pose: str = "sleep", shadow_offsets: dict[int, int] | None = None,
                  configured: bool = False, time_scale: float = 1.0,
                  **connect_kwargs) -> Iterator[tuple[PincherArm, ServoChainEmulator]]:
    """Start an emulated PX150 (resting in ``pose``), connect a :class:`PincherArm` to it, yield
    ``(arm, emu)``; on exit close the arm and stop the emulator (thread and file descriptors).

    ``configured``/``time_scale`` go to :meth:`ServoChainEmulator.px150` (``time_scale=5``: the
    emulated mechanics move five times faster than real time, for quick simulated runs);
    ``connect_kwargs`` to :meth:`PincherArm.connect` (e.g. ``table_z``, ``clearance_m``).
    """
    emu = ServoChainEmulator.px150(pose=pose, shadow_offsets=shadow_offsets, configured=configured,
                                   time_scale=time_scale)
    port = emu.start()
    try:
        arm = PincherArm.connect(port, **connect_kwargs)
        try:
            yield arm, emu
        finally:
            arm.close()
    finally:
        emu.stop()
