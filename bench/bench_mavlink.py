"""The FC link's codec against pymavlink's parser and packer, in one run, as ratios.

    python bench/bench_mavlink.py [--repeats 5]

What the 500 Hz loops do per IMU period: the sim packs HIGHRES_IMU + ESC_TELEMETRY_1_TO_4, the flight process
decodes that datagram and packs SET_ACTUATOR_CONTROL_TARGET, the sim decodes it. Each is timed with
flight/mavlink_wire.py (via MavCodec) and with pymavlink's MAVLink object on the same messages, signed.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from flight.mavlink_bridge import MavCodec  # noqa: E402
from flight.mavlink_wire import mavlink  # noqa: E402


def best_us(fn, n: int, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("-n", type=int, default=2000, help="calls per repeat")
    a = ap.parse_args()
    key = os.urandom(32)
    fc, fl = MavCodec(1, 1, key), MavCodec(1, 191, key)
    pm_fc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    pm_fl = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    for m in (pm_fc, pm_fl):
        m.signing.secret_key, m.signing.sign_outgoing = key, True
        m.signing.timestamp = int((time.time() - 1420070400) * 100000)
        m.robust_parsing = True

    def ours_pack():
        return fc.imu(1.0, (0.1, 0.2, 9.8), (0.0, 0.1, 0.2)) + fc.esc((11000.0,) * 4, 24.0, 10.0)

    def theirs_pack():
        return (mavlink.MAVLink_highres_imu_message(1000000, 0.1, -0.2, -9.8, 0, -0.1, -0.2, 0, 0, 0, 0, 0, 0, 0,
                                                    63, 0).pack(pm_fc)
                + mavlink.MAVLink_esc_telemetry_1_to_4_message([0] * 4, [2400] * 4, [250] * 4, [0] * 4,
                                                               [11000] * 4, [0] * 4).pack(pm_fc))

    rows = [("pack IMU + ESC (sim)", best_us(ours_pack, a.n, a.repeats), best_us(theirs_pack, a.n, a.repeats))]
    # Decoding needs fresh signed packets each time (a replay is refused): pack a batch first.
    ours_pkts = [ours_pack() for _ in range(a.n * a.repeats + 10)]
    theirs_pkts = [theirs_pack() for _ in range(a.n * a.repeats + 10)]
    it_o, it_t = iter(ours_pkts), iter(theirs_pkts)
    rows.append(("decode IMU + ESC (flight)", best_us(lambda: fl.feed(next(it_o)), a.n, a.repeats),
                 best_us(lambda: pm_fl.parse_buffer(next(it_t)), a.n, a.repeats)))
    rows.append(("pack motor command (flight)", best_us(lambda: fl.motors(1.0, (0.5, 0.5, 0.5, 0.5)), a.n, a.repeats),
                 best_us(lambda: mavlink.MAVLink_set_actuator_control_target_message(
                     1000000, 0, 1, 1, [0.5] * 4 + [0.0] * 4).pack(pm_fl), a.n, a.repeats)))
    print(f"{'':30s} {'xwing us':>9s} {'pymavlink us':>13s} {'ratio':>6s}")
    for name, o, t in rows:
        print(f"{name:30s} {o:9.1f} {t:13.1f} {t / o:5.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
