"""``nashnet router``: a Zenoh router as a zenoh-python session in router mode.

It does what ``zenohd`` does for a nashnet run (peers dial it, gossip scouting then links
them directly) and takes zenohd's own flags (-l/-e/-c/--cfg/--no-multicast-scouting), so the
nashnet image can serve as the router too: nothing to pull but one image. It holds no
storage, no plugins, no REST API; for those, use eclipse/zenoh (``nashnet compose --router zenohd``).
"""
from __future__ import annotations

import signal
import sys
import time

from . import door


def serve(conf, listen: list[str] | None = None) -> int:
    """Open the session, say where it listens, and hold it until SIGTERM or SIGINT."""
    # A Python handler, not sigwait: zenoh's threads exist already (the parser imported it), and
    # a signal the kernel hands to one of them still sets the handler's flag, which the main
    # thread acts on within one short sleep.
    got: list[int] = []
    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, lambda sig, _frame: got.append(sig))
    with door.session(conf) as session:
        where = ", ".join(listen) if listen else conf.get_json("listen/endpoints")
        print(f"nashnet router: zid {door.zid(session)}, listening on {where}", flush=True)
        while not got:
            time.sleep(0.2)
    print(f"nashnet router: {signal.Signals(got[0]).name}, closed", flush=True)
    return 0


def router_main(args) -> int:
    from . import zconf

    if args.mode not in (None, "router"):
        print(f"nashnet router: error: --mode {args.mode}: a router runs in router mode (drop --mode)",
              file=sys.stderr)
        return 2
    args.mode = "router"
    try:
        conf = zconf.config_from_args(args)
    except ValueError as exc:
        print(f"nashnet router: error: {exc}", file=sys.stderr)
        return 2
    return serve(conf, args.listen)
