"""Benchmark: codec cost per 2 ms tick (pure encode/decode, no I/O).

One tick of the rig: encode 1 Set_Input_Torque (ODrive), decode the 2 cyclic ODrive frames
(Get_Encoder_Estimates, Get_Torques), encode 1 AMT21 position request and decode its reply; every
``--vesc-every`` ticks (default 10, i.e. 50 Hz) encode a VESC GET_VALUES_SELECTIVE request and
stream-decode its 21-byte reply (amortised per tick). Prints µs per operation and per tick.

    python benchmarks/bench_codecs.py [--repeat 7] [--number 20000] [--vesc-every 10]
"""

from __future__ import annotations

import argparse
import statistics
import timeit
from collections.abc import Callable

from drivers import amt21
from drivers import odrive_can as od
from drivers import vesc_uart as vu

NODE = 0
F = vu.ValuesField
MASK = F.CURRENT_MOTOR | F.RPM | F.V_IN | F.FAULT


def _cases() -> dict[str, Callable[[], object]]:
    enc_frame = od.encode_encoder_estimates(NODE, od.EncoderEstimates(1.25, -3.5))
    tq_frame = od.encode_torques(NODE, od.Torques(0.5, 0.49))
    amt_reply = amt21.encode_position_reply(0x1234, 14)
    vesc_reply = vu.encode_get_values_selective_reply(
        vu.Values(current_motor_a=3.2, erpm=28000, v_in_v=24.1, fault=0), MASK
    )
    decoder = vu.FrameDecoder()

    def vesc_cycle() -> object:
        vu.encode_get_values_selective(MASK)
        (payload,) = decoder.feed(vesc_reply)
        return vu.decode_reply(payload)

    return {
        "odrive encode Set_Input_Torque": lambda: od.encode_set_input_torque(NODE, 0.123),
        "odrive decode Encoder_Estimates": lambda: od.decode_encoder_estimates(enc_frame),
        "odrive decode Torques": lambda: od.decode_torques(tq_frame),
        "amt21 encode request": lambda: amt21.encode_position_request(0x54),
        "amt21 decode reply": lambda: amt21.decode_position_reply(amt_reply, 14),
        "vesc selective request+reply": vesc_cycle,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--number", type=int, default=20000)
    ap.add_argument("--vesc-every", type=int, default=10, help="ticks per VESC poll")
    args = ap.parse_args()

    per_op: dict[str, float] = {}
    print(f"{'operation':36s} {'best µs':>9s} {'median µs':>10s}")
    for name, fn in _cases().items():
        runs = timeit.repeat(fn, repeat=args.repeat, number=args.number)
        per = [r / args.number * 1e6 for r in runs]
        per_op[name] = min(per)
        print(f"{name:36s} {min(per):9.2f} {statistics.median(per):10.2f}")

    tick = (
        per_op["odrive encode Set_Input_Torque"]
        + per_op["odrive decode Encoder_Estimates"]
        + per_op["odrive decode Torques"]
        + per_op["amt21 encode request"]
        + per_op["amt21 decode reply"]
        + per_op["vesc selective request+reply"] / args.vesc_every
    )
    print(f"\ncodec cost per tick (best): {tick:.1f} µs = {tick / 2000 * 100:.2f} % of a 2 ms tick")


if __name__ == "__main__":
    main()
