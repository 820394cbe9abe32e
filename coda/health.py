"""Container healthcheck: exit 0 when a live token of the service is on the bus."""

from __future__ import annotations

import argparse
import os
import sys

from shared.bus import BusError, add_bus_args, config_from_args


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m coda.health")
    parser.add_argument("--service", default="any", help="service name, or any")
    add_bus_args(parser)
    args = parser.parse_args(argv)
    from coda.client import Client

    try:
        with Client(config_from_args(args)) as client:
            found = client.alive(None if args.service == "any" else args.service)
    except BusError as exc:
        print(exc, file=sys.stderr)
        found = []
    print(" ".join(f"{s}/{i}" for s, i in found) or "no live service")
    sys.stdout.flush()
    os._exit(0 if found else 1)


if __name__ == "__main__":
    main()
