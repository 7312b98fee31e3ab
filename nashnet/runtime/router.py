"""``nashnet router``: a Zenoh router as a zenoh-python session in router mode.

It does what ``zenohd`` does for a nashnet run (peers dial it, gossip scouting then links
them directly) and takes zenohd's own flags (-l/-e/-c/--cfg/--no-multicast-scouting), so the
nashnet image can serve as the router too: nothing to pull but one image. It holds no
storage, no plugins, no REST API; for those, use eclipse/zenoh (``nashnet compose --router zenohd``).

With ``--credentials router.json`` (or NASHNET_CREDENTIALS) it is a router of an authenticated
run: mutual TLS on every link with the run's ``router`` certificate, and the run's ACL, so
that it refuses, on the link it arrived on, a put by a role on a key that is not that role's.
A participant behind a router sees every message arrive from the router (the ACL's subject is
the certificate of the link, not of the sender), so this is where the per-role rules act; the
participants and the other routers admit the ``router`` name (docs/security.md, "Behind routers").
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
        if args.credentials:
            _check_authenticated(args)
        conf = zconf.config_from_args(args)
    except ValueError as exc:  # CredentialsError is one
        print(f"nashnet router: error: {exc}", file=sys.stderr)
        return 2
    return serve(conf, args.listen)


def _check_authenticated(args) -> None:
    """An authenticated router (``--credentials``) needs the run's router certificate and links
    that carry one: every endpoint tcp/ (made tls/) or tls/. Raises ValueError, one line."""
    from pathlib import Path

    from . import credentials

    for flag, eps in (("--listen", args.listen), ("--connect", args.connect)):
        for ep in eps or []:
            if not ep.startswith(("tcp/", "tls/")):
                raise ValueError(f"{flag} {ep}: an authenticated router links over TLS only: give tcp/HOST:PORT "
                                 f"or tls/HOST:PORT (a {ep.split('/')[0]}/ link carries no certificate, so the "
                                 f"run's access control would refuse everything on it)")
    path = Path(args.credentials)
    if not path.exists():
        raise ValueError(f"--credentials {path}: no such file: a router needs the run's router certificate, "
                         f"<run>/credentials/{credentials.ROUTER}.json (made by `nashnet credentials SCENARIO --router` "
                         f"or `nashnet compose --credentials DIR`)")
    try:
        credentials.load(path, credentials.ROUTER)
    except credentials.CredentialsError as exc:  # another role's file, say: one line naming router.json
        raise ValueError(f"--credentials: {exc}") from None
