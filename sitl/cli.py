"""`sitl up | down | vehicle`: run the simulated vehicle and its autopilot on this machine."""
from __future__ import annotations

import argparse
import sys
import time

from landing_contract.mavudp import SigningKeyError
from landing_contract.ports import Ports
from landing_contract.signals import stop_on_interrupt_or_terminate

from .stack import Stack, StackBusy, stop_instance


def _endpoints(p: Ports) -> str:
    return "\n".join([
        f"  HIL link      udp://127.0.0.1:{p.hil}  (vehicle <-> autopilot, MAVLink 2)",
        f"  GCS link      udp://127.0.0.1:{p.autopilot_gcs}  -> sends to :{p.gcs} (QGC, MAVProxy) and :{p.offboard} (MAVSDK)",
        f"  bus (zenoh)   {', '.join(p.bus_peers())}  keys sitl/{p.instance}/**",
    ])


def _foxglove(instance: int):
    """The live Foxglove server (gcs/foxglove_live.py), or None with a one-line warning."""
    try:
        from gcs.foxglove_live import LiveServer
        return LiveServer(instance)
    except Exception as e:                  # port taken, SDK missing: the stack runs without it
        print(f"sitl: no live Foxglove server ({e})", file=sys.stderr)
        return None


def up(a) -> int:
    stop_on_interrupt_or_terminate()          # Ctrl-C and `kill` stop the stack cleanly
    stack = Stack(a.instance, a.clock, a.controller, scenario=a.scenario, signing_key=a.signing_key)
    try:
        note = stack.start()
    except (StackBusy, SigningKeyError) as e:
        print(f"sitl: {e}", file=sys.stderr)
        return 2
    if note:
        print(f"sitl: {note}", file=sys.stderr)
    live = None if a.no_foxglove else _foxglove(a.instance)
    print(f"sitl: stack {a.instance} up ({a.clock}, controller {a.controller})")
    print(_endpoints(stack.ports))
    if live is not None:
        print(f"  Foxglove      {live.url}  (open it in Foxglove; layout: foxglove/incline-sitl.json)")
    print(f"  GCS link signed (MAVLink 2 signing, key {a.signing_key}): unsigned frames are refused"
          if a.signing_key else "  GCS link unsigned: any local process may command the vehicle")
    print("  stop with Ctrl-C or `sitl down" + (f" --instance {a.instance}`" if a.instance else "`"))
    sys.stdout.flush()
    try:
        return _watch(stack)
    finally:
        if live is not None:
            live.close()


def _watch(stack: Stack) -> int:
    try:
        while True:
            if not stack.pidfile.exists():             # `sitl down` stopped it
                stack.stop()
                print("sitl: stopped by `sitl down`")
                return 0
            dead = stack.dead()
            if dead:
                name, code, line = dead
                print(f"sitl: the {name} exited (code {code}){': ' + line if line else ''}; stopping.",
                      file=sys.stderr)
                stack.stop()
                return 1
            time.sleep(0.2)
    except KeyboardInterrupt:
        killed = [n for n, c in stack.stop().items() if c == -9]
        if killed:
            print(f"sitl: the {' and the '.join(killed)} did not stop on SIGINT within 3 s; killed",
                  file=sys.stderr)
        print("sitl: stopped")
        return 0


def down(a) -> int:
    stopped, note = stop_instance(a.instance)
    if note:
        print(f"sitl: {note}", file=sys.stderr)
    if stopped:
        print(f"sitl: stack {a.instance} stopped")
        return 0
    print(f"sitl: no stack {a.instance} of this checkout is running", file=sys.stderr)
    return 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sitl", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    u = sub.add_parser("up", help="start a vehicle and its autopilot, print the endpoints")
    u.add_argument("--instance", type=int, default=0, help="moves every port by N")
    u.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    u.add_argument("--controller", default="proposed")
    u.add_argument("--scenario", help="scenario TOML for the world")
    u.add_argument("--signing-key", metavar="FILE", help="sign the GCS link (MAVLink 2 signing) with"
                   " this key: 32 bytes, 64 hex digits or a passphrase")
    u.add_argument("--no-foxglove", action="store_true", help="do not serve Foxglove's WebSocket protocol")
    dn = sub.add_parser("down", help="stop a stack started by `sitl up`")
    dn.add_argument("--instance", type=int, default=0)
    sub.add_parser("vehicle", help="run only the vehicle process", add_help=False)
    args, rest = ap.parse_known_args(argv)
    if args.cmd == "vehicle":
        from .vehicle import main as vehicle_main
        return vehicle_main(rest)
    if rest:
        ap.error(f"unrecognised arguments: {' '.join(rest)}")
    return {"up": up, "down": down}[args.cmd](args)


if __name__ == "__main__":
    sys.exit(main())
