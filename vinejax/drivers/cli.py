"""``vinejax arm {ping,home,sleep,state} --port PORT | --sim``."""

from __future__ import annotations

import argparse
import math
from collections.abc import Iterator
from contextlib import contextmanager

from vinejax.drivers.arm import PincherArm, scan
from vinejax.drivers.protocol import describe_hardware_error
from vinejax.errors import DriverError
from vinejax.sim.emulator import ServoChainEmulator


def register(sub) -> None:
    p = sub.add_parser("arm", help="talk to the PincherX 150 (ping, home, sleep, state)",
                       description="Talk to the PincherX 150's servos over dynamixel-sdk (Protocol 2.0).")
    p.add_argument("action", choices=("ping", "home", "sleep", "state"),
                   help="ping: list the servos that answer (writes nothing); home / sleep: move there; "
                        "state: print joint positions, velocities, loads, voltages and temperatures")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--port", help="serial port of the U2D2 adapter, e.g. /dev/ttyUSB0")
    where.add_argument("--sim", action="store_true", help="use the built-in servo emulator instead of an arm")
    p.add_argument("--baud", type=int, default=1_000_000, help="baud rate (default 1000000)")
    p.add_argument("--duration", type=float, default=2.0, help="move time for home / sleep, s (default 2)")
    p.set_defaults(func=run_arm)


@contextmanager
def _port(args) -> Iterator[str]:
    if not args.sim:
        yield args.port
        return
    emu = ServoChainEmulator.px150(configured=True)
    try:
        yield emu.start()
    finally:
        emu.stop()


def _print_state(arm) -> None:
    s = arm.read_state()
    print(f"{'joint':<13} {'rad':>8} {'deg':>8} {'ticks':>6} {'rad/s':>7} {'load %':>7}")
    for k, name in enumerate(arm.joint_names):
        print(f"{name:<13} {s.position[k]:8.4f} {math.degrees(s.position[k]):8.2f} {s.ticks[k]:6d} "
              f"{s.velocity[k]:7.3f} {100 * s.load[k]:7.1f}")
    print(f"{'gripper':<13} finger {1000 * s.gripper:.1f} mm, ticks {s.ticks[5]}, load {100 * s.gripper_load:.1f} %")
    health = arm.read_health()
    print(f"{'id':>3} {'servo':<16} {'V':>5} {'°C':>4}  hardware error")
    for sid, h in health.items():
        print(f"{sid:3d} {arm.table.joint_of(sid):<16} {h['voltage_v']:5.1f} {h['temperature_c']:4.0f}  "
              f"{describe_hardware_error(int(h['hardware_error']))}")


def run_arm(args: argparse.Namespace) -> int:
    with _port(args) as port:
        if args.action == "ping":
            results = scan(port, args.baud)
            print(f"{'id':>3} {'servo':<16} answer")
            for r in results:
                print(f"{r.servo_id:3d} {r.name:<16} {'model ' + str(r.model_number) if r.answered else 'NO ANSWER'}")
            missing = [r for r in results if not r.answered]
            if len(missing) == len(results):
                raise DriverError(f"no servo answers on {port} at {args.baud} baud "
                                  "(check the power supply, the cable and the baud rate)")
            if missing:
                raise DriverError("servos " + ", ".join(f"{r.servo_id} ({r.name})" for r in missing) + " do not answer")
            return 0
        if args.action == "state":
            arm = PincherArm.connect(port, args.baud, configure=False, torque_on=False)
            try:
                if not arm.configured:
                    print("note: the servos are not set up as in servos.json yet (run `vinejax arm home` once); "
                          "reversed servos may read mirrored")
                _print_state(arm)
            finally:
                arm.close()
            return 0
        arm = PincherArm.connect(port, args.baud)
        try:
            reached = arm.home(args.duration) if args.action == "home" else arm.sleep(args.duration)
            _print_state(arm)
            if not reached:
                raise DriverError(f"the arm did not reach the {args.action} pose within tolerance")
        finally:
            arm.close()
        return 0
