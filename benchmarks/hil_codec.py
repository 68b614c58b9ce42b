"""HIL codec cost per datagram, both directions, against pymavlink.

    python -m benchmarks.hil_codec [--n N] [--rounds R]

vehicle -> autopilot: the step's datagram (HIL_SENSOR + ODOMETRY + LANDING_GEAR_SWITCHES);
autopilot -> vehicle: HIL_ACTUATOR_CONTROLS. For each, the µs per datagram (best of R rounds of
N datagrams with varying values) of

  encode      `hil_codec.encode_sensor_wire` / `encode` from the wire values; pymavlink: its
              message objects from the same values and `pack`;
  decode      `hil_codec.decode_step` (the fields the autopilot reads) / `decode_frames`;
  decode all  `hil_codec.decode_frames`, every field; pymavlink: a parser's `parse_buffer`;

and the per-step calls with their frame conversions around the codec: `encode_sensor_step`
against `b"".join(m.pack(mav) for m in hil.sensor_messages(s))`, `encode_actuators` against
`hil.actuator_message(...).pack(mav)`; and the same with MAVLink 2 signing (`sitl up
--signing-key`): signed encode, and signed decode (signatures and time stamps checked) against
the link's signed pymavlink parser. Figures only; nothing is asserted (the bytes are checked
in tests/unit/test_hil_codec.py).
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

from landing_contract import hil
from landing_contract import hil_codec as hc
from landing_contract.mavlink import incline_landing as d


def samples(n: int) -> list:
    rng = np.random.default_rng(0)
    out = []
    for k in range(n):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        out.append(hil.SensorSample(1000 * k, rng.normal(size=3), rng.normal(size=3),
                                    rng.normal(size=3), q, rng.normal(size=3), rng.normal(size=3),
                                    k % 16, tuple(rng.normal(size=3).tolist())))
    return out


def wire_values(s: hil.SensorSample) -> tuple:
    """The three payloads of the step's datagram in wire order (as `encode_sensor_step`)."""
    m = hil.sensor_messages(s)
    return tuple(tuple(getattr(x, f) for f in L.fields) for x, L in
                 zip(m, (hc.HIL_SENSOR, hc.ODOMETRY, hc.SWITCHES)))


def _flat(values) -> tuple:
    out = []
    for v in values:
        out += v if isinstance(v, list) else [v]
    return tuple(out)


def best_us(fn, items, rounds: int) -> float:
    clock, best = time.perf_counter, math.inf
    for _ in range(rounds):
        t0 = clock()
        for x in items:
            fn(x)
        best = min(best, (clock() - t0) / len(items) * 1e6)
    return best


def signed_rows(ss: list, cmds: list) -> list:
    """The rows of a signed link: each decode meets a fresh stream (its time stamp table
    cleared), so that every round checks every signature and time stamp again."""
    from landing_contract.mavudp import _Signed, signing_now
    key = bytes(range(32))
    mav = d.MAVLink(None, srcSystem=hil.SYSTEM, srcComponent=hil.COMP_VEHICLE)
    tx = mav.signing
    tx.secret_key, tx.sign_outgoing, tx.link_id, tx.timestamp = key, True, 1, signing_now()
    grams = [hc.encode_sensor_step(mav, s) for s in ss]
    acts = [hc.encode_actuators(mav, 7, c, True, True) for c in cmds]
    rx = d.MAVLinkSigning()
    rx.secret_key, rx.timestamp = key, signing_now()
    parser = _Signed(None)
    parser.robust_parsing, parser.signing = True, rx

    def fresh(decode):
        def run(g):
            rx.stream_timestamps.clear()
            out = decode(g)
            assert out
        return run

    return [
        ("signed: veh -> ap", "step call", lambda s: hc.encode_sensor_step(mav, s),
         lambda s: b"".join(m.pack(mav) for m in hil.sensor_messages(s)), ss),
        ("", "decode", fresh(lambda g: hc.decode_step(g, rx)), fresh(parser.parse_buffer), grams),
        ("signed: ap -> veh", "step call", lambda c: hc.encode_actuators(mav, 7, c, True, True),
         lambda c: hil.actuator_message(7, c, True, True).pack(mav), cmds),
        ("", "decode all", fresh(lambda g: hc.decode_frames(g, None, rx)), fresh(parser.parse_buffer),
         acts),
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="datagrams per round")
    ap.add_argument("--rounds", type=int, default=5)
    a = ap.parse_args(argv)
    mav = d.MAVLink(None, srcSystem=hil.SYSTEM, srcComponent=hil.COMP_VEHICLE)
    ss = samples(a.n)
    sensor_wire = [tuple(_flat(v) for v in wire_values(s)) for s in ss]
    sensor_msgs = [hil.sensor_messages(s) for s in ss]
    sensor_grams = [b"".join(m.pack(mav) for m in ms) for ms in sensor_msgs]
    cmds = [tuple(float(np.float32(c)) for c in np.sin(np.arange(4) + 0.001 * k)) for k in range(a.n)]
    act_wire = [(1000 * k, d.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP, *c, *(0.0,) * 12,
                 d.MAV_MODE_FLAG_SAFETY_ARMED) for k, c in enumerate(cmds)]
    act_grams = [hil.actuator_message(1000 * k, c, True, True).pack(mav) for k, c in enumerate(cmds)]
    seq, sy, co = mav.seq, mav.srcSystem, mav.srcComponent

    step_wire = [(s.t_us, *hc.sensor_wire(s), s.switches) for s in ss]

    def enc_sensor(w):
        return hc.encode_sensor_wire(mav, *w[0])

    def enc_sensor_ref(w):
        w = w[1]
        return b"".join(hil_msg.pack(mav) for hil_msg in
                        (d.MAVLink_hil_sensor_message(*w[0]),
                         d.MAVLink_odometry_message(w[1][0], w[1][-5], w[1][-4], *w[1][1:4],
                                                    list(w[1][4:8]), *w[1][8:14], list(w[1][14:35]),
                                                    list(w[1][35:56]), *w[1][-3:]),
                         d.MAVLink_landing_gear_switches_message(*w[2])))

    parser = d.MAVLink(None)
    parser.robust_parsing = True
    rows = [
        ("vehicle -> autopilot", "encode", enc_sensor, enc_sensor_ref, list(zip(step_wire, sensor_wire))),
        ("", "decode", hc.decode_step, parser.parse_buffer, sensor_grams),
        ("", "decode all", hc.decode_frames, parser.parse_buffer, sensor_grams),
        ("", "step call", lambda s: hc.encode_sensor_step(mav, s),
         lambda s: b"".join(m.pack(mav) for m in hil.sensor_messages(s)), ss),
        ("autopilot -> vehicle", "encode", lambda w: hc.encode(hc.ACTUATORS, w, seq, sy, co),
         lambda w: d.MAVLink_hil_actuator_controls_message(w[0], list(w[2:18]), w[18], w[1]).pack(mav),
         act_wire),
        ("", "decode all", hc.decode_frames, parser.parse_buffer, act_grams),
        ("", "step call", lambda c: hc.encode_actuators(mav, 7, c, True, True),
         lambda c: hil.actuator_message(7, c, True, True).pack(mav), cmds),
    ]
    rows += signed_rows(ss, cmds)
    assert enc_sensor((step_wire[0], None)) == sensor_grams[0] and hc.encode(hc.ACTUATORS, act_wire[0], seq, sy, co) == act_grams[0]
    print(f"µs per datagram, best of {a.rounds} rounds of {a.n} "
          f"(sensor datagram {len(sensor_grams[0])} B, actuator frame {len(act_grams[0])} B)")
    print(f"{'direction':>22s} {'what':>10s} {'codec':>8s} {'pymavlink':>10s} {'ratio':>7s}")
    for direction, what, mine, ref, items in rows:
        m, r = best_us(mine, items, a.rounds), best_us(ref, items, a.rounds)
        print(f"{direction:>22s} {what:>10s} {m:8.2f} {r:10.2f} {r / m:7.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
