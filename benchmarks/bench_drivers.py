"""Bus round trips over the emulator's pty through dynamixel-sdk: one Sync Read vs individual READs,
one Sync Write vs individual WRITEs, measured in the same run.

    python benchmarks/bench_drivers.py [--quick]

What is timed (medians over N repetitions, milliseconds):
- state of the 6 masters (126, 12 bytes each): ``PincherArm.read_state()`` = one Sync Read, vs
  6 x ``PacketHandler.readTxRx`` (the way a naive driver reads it);
- goal of the 5 arm masters (108, 12 bytes each): one ``GroupSyncWrite`` (no status packets), vs
  5 x ``PacketHandler.writeTxRx`` (each waits for its status packet);
- a full ``PincherArm.move(..., wait=False)`` (goal check with FK + state read + fault check + Sync Write).

The emulator runs in a thread of the same process, so the numbers measure the SDK + pty + emulator
path, not a real 1 Mbps bus (where 8 status packets of 23 bytes add ~1.8 ms of wire time).
"""

from __future__ import annotations

import argparse
import statistics
import time

from dynamixel_sdk import COMM_SUCCESS, GroupSyncWrite

from vinejax.drivers import protocol as P
from vinejax.drivers.xl430 import ADDR_PRESENT_LOAD, ADDR_PROFILE_ACCELERATION
from vinejax.sim.arm import start_sim_arm


def _median_ms(fn, n: int) -> float:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times)


def _wire_ms(n_bytes: int, baud: int = 1_000_000) -> float:
    """Time the bytes take on a real bus: 10 bits per byte (start, 8 data, stop)."""
    return 1000 * n_bytes * 10 / baud


def _wire_bytes(ids: list[int], arm_ids: list[int]) -> dict[str, int]:
    """Bytes on the wire of each way, built with the same packet code the emulator uses."""
    status12 = len(P.status_packet(1, 0, bytes(12)))
    ack = len(P.status_packet(1, 0))
    sync_read = len(P.instruction_packet(P.BROADCAST_ID, P.SYNC_READ, bytes(4 + len(ids)))) + len(ids) * status12
    reads = len(ids) * (len(P.instruction_packet(1, P.READ, bytes(4))) + status12)
    sync_write = len(P.instruction_packet(P.BROADCAST_ID, P.SYNC_WRITE, bytes(4 + 13 * len(arm_ids))))
    writes = len(arm_ids) * (len(P.instruction_packet(1, P.WRITE, bytes(2 + 12))) + ack)
    return {"sync_read": sync_read, "reads": reads, "sync_write": sync_write, "writes": writes}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = ap.parse_args()
    n = 50 if args.quick else 500

    with start_sim_arm(configured=True) as (arm, emu):
        port, ph = arm._port, arm._ph
        ids = [s.id for s in arm.table.arm_servos] + [arm.table.gripper_servo.id]
        arm_ids = [s.id for s in arm.table.arm_servos]
        hold = arm.read_state().ticks[:5]

        failures = {"READ": 0, "WRITE": 0, "Sync Write": 0}

        def individual_reads():
            for sid in ids:
                _data, result, _err = ph.readTxRx(port, sid, ADDR_PRESENT_LOAD, 12)
                failures["READ"] += result != COMM_SUCCESS

        payload = {sid: list(P.le_bytes(0, 4) + P.le_bytes(1000, 4) + P.le_bytes(int(t), 4)) for sid, t in zip(arm_ids, hold)}

        def sync_write():
            w = GroupSyncWrite(port, ph, ADDR_PROFILE_ACCELERATION, 12)
            for sid in arm_ids:
                w.addParam(sid, payload[sid])
            failures["Sync Write"] += w.txPacket() != COMM_SUCCESS

        def individual_writes():
            for sid in arm_ids:
                result, _err = ph.writeTxRx(port, sid, ADDR_PROFILE_ACCELERATION, 12, payload[sid])
                failures["WRITE"] += result != COMM_SUCCESS

        q_hold = arm.read_state().position

        def move_no_wait():
            arm.move(q_hold, duration_s=1.0, wait=False)

        rows = []
        for _ in range(2):  # warm-up round, then the measured round
            rows = [
                ("state of 6 servos", _median_ms(arm.read_state, n), "6 x READ", _median_ms(individual_reads, n)),
                ("goal of 5 servos", _median_ms(sync_write, n), "5 x WRITE", _median_ms(individual_writes, n)),
            ]
        move_ms = _median_ms(move_no_wait, max(10, n // 10))
        home = arm.table.poses["home"]
        guard_ms = _median_ms(lambda: arm.guard.check(home, q_hold), max(10, n // 10))
        ticks = arm.table.rad_to_ticks(q_hold)
        confirm_ms = _median_ms(lambda: arm._confirm_goal(1000, ticks), max(10, n // 10))
        assert emu.errors == []
        retries = [e for e in arm.events if e.kind in ("retry", "sync read failed")]

    wire = _wire_bytes(ids, arm_ids)
    wires = [(wire["sync_read"], wire["reads"]), (wire["sync_write"], wire["writes"])]
    print(f"bus round trips over the emulator's pty, dynamixel-sdk, median of {n} (ms); "
          "wire = bytes x 10 us at 1 Mbps, what a real bus adds")
    print(f"{'what':<18} {'vinejax':>8} {'ms':>7} {'wire':>6}   {'baseline':<10} {'ms':>7} {'wire':>6} {'speed-up':>9}")
    for (what, ours, base_name, base), (w_ours, w_base) in zip(rows, wires):
        print(f"{what:<18} {'Sync':>8} {ours:7.3f} {_wire_ms(w_ours):6.2f}   {base_name:<10} {base:7.3f} "
              f"{_wire_ms(w_base):6.2f} {base / ours:8.1f}x")
    print(f"{'move(wait=False)':<18} {'full':>8} {move_ms:7.3f}          (limits + table check on the path, state + fault "
          "Sync Reads, Sync Write, goal read-back)")
    print(f"{'  of which guard':<18} {'':>8} {guard_ms:7.3f}          (every URDF collision part at 17 path samples)")
    print(f"{'  of which confirm':<18} {'':>8} {confirm_ms:7.3f}          (one Sync Read of profile + goal, 5 servos)")
    print(f"transient bus errors: driver retried {len(retries)}; baseline packets lost {failures} "
          "(a busy host can miss dynamixel-sdk's ~34 ms reply window)")


if __name__ == "__main__":
    main()
