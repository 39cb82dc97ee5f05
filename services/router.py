"""``planrl router``: a zenoh router for runs across machines, when no container runs eclipse/zenoh.

    planrl router --listen tcp/0.0.0.0:7447

Peers do not relay for each other, so actors on several machines, the learner, the evaluator and
``planrl results`` all connect to one router, which routes between them (zenoh's own routing: this is
a zenoh session in router mode, nothing of ours on the data path). Stops on Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import argparse
import logging
import sys

from common.config import ConfigError
from common.wire.session import WireConfig, open_session
from services.lifecycle import StopSignal, configure_logging

log = logging.getLogger("planrl.router")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="planrl router", description=__doc__.split("\n\n")[0])
    parser.add_argument("--listen", action="append", metavar="ENDPOINT",
                        help="endpoint to listen on (repeatable; default tcp/0.0.0.0:7447)")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="another router to connect to (repeatable)")
    parser.add_argument("--zenoh-config", help="a complete zenoh JSON5 configuration instead of the flags")
    parser.add_argument("--exit-with-parent", action="store_true", help="stop when the parent process exits")
    args = parser.parse_args(argv)
    configure_logging()
    try:
        if args.zenoh_config:
            config = WireConfig(zenoh_config_file=args.zenoh_config)
        else:
            config = WireConfig(mode="router", listen=tuple(args.listen or ["tcp/0.0.0.0:7447"]),
                                connect=tuple(args.connect))
    except ConfigError as error:
        print(f"planrl router: {error}", file=sys.stderr)
        return 2
    stop = StopSignal(args.exit_with_parent)
    with open_session(config) as session:
        log.info("router %s listening on %s", session.zid(), ", ".join(config.listen) or "(config file)")
        while not stop.wait(1.0):
            pass
    log.info("router stopped (%s)", stop.reason)
    return 0


if __name__ == "__main__":
    sys.exit(main())
