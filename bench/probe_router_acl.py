"""What Zenoh's ACL sees as the subject of a message that crossed a router (docs/security.md,
"Behind routers"): real sessions on loopback, one or two routers, player 2 putting on its own
out/2 and on others' keys, the jammer listening; each line says what reached the jammer.

    python bench/probe_router_acl.py
"""
import json
import os
import sys
import tempfile
import time

import zenoh

sys.path.insert(0, os.path.dirname(__file__))
from _common import parser  # noqa: E402

from nashnet.runtime import credentials as cr
from nashnet.runtime import zconf

R = "nashnet/r"


def acl(admit_router: bool) -> dict:
    """The run's ACL (credentials.acl_config), with or without its rule for the router's name."""
    a = cr.acl_config(3)
    if not admit_router:
        a["rules"] = [r for r in a["rules"] if r["id"] != "forward-router"]
        a["subjects"] = [x for x in a["subjects"] if x["id"] != f"s-{cr.ROUTER}"]
        a["policies"] = [x for x in a["policies"] if x["id"] != f"p-{cr.ROUTER}"]
    return a


def conf(creds, role, mode, listen=None, connect=(), acl_=None):
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("listen/endpoints", json.dumps([f"tls/127.0.0.1:{listen}"] if listen else []))
    c.insert_json5("connect/endpoints", json.dumps([f"tls/127.0.0.1:{p}" for p in connect]))
    c.insert_json5("scouting/multicast/enabled", "false")
    zconf.secure(c, creds.role(role))
    c.insert_json5("access_control", json.dumps(acl_ if acl_ is not None else {"enabled": False}))
    return c


def trial(creds, name, router_acl, jammer_acl, two_routers=False, pmode="client"):
    p1, p2 = zconf.free_ports(2)
    opened = []

    def op(c):
        opened.append(zenoh.open(c))
        return opened[-1]
    op(conf(creds, "router", "router", p1, acl_=router_acl))
    if two_routers:
        op(conf(creds, "router", "router", p2, [p1], acl_=router_acl))
    got = []
    j = op(conf(creds, "jammer", pmode, connect=[p1], acl_=jammer_acl))
    sub = j.declare_subscriber(f"{R}/**", lambda s: got.append(str(s.key_expr)))  # noqa: F841
    p = op(conf(creds, "player/2", pmode, connect=[p2 if two_routers else p1], acl_=jammer_acl))
    time.sleep(1.5)
    for k in ("out/2", "out/3", "in/1", "ctl/start"):
        for _ in range(3):
            p.put(f"{R}/{k}", b"x")
    time.sleep(1.0)
    print(f"{name}: reached the jammer: {sorted(set(got))}", flush=True)
    for s in reversed(opened):
        s.close()


def main():
    parser(__doc__).parse_args()  # no options: --help says what it does instead of running it
    creds = cr.generate(tempfile.mkdtemp(), 3, router=True)
    full = acl(True)
    print("player 2 puts on out/2 (its own), out/3, in/1, ctl/start; participants are Zenoh clients")
    trial(creds, "A router without ACL; jammer's ACL without the router's name", None, acl(False))
    trial(creds, "B router without ACL; jammer's ACL admits the router", None, full)
    trial(creds, "C router and jammer hold the run's ACL", full, full)
    trial(creds, "D two routers, both hold it; player 2 behind the second", full, full, two_routers=True)
    trial(creds, "E router holds the ACL without the router's name; jammer none", acl(False), None)
    trial(creds, "F as C, participants in peer mode", full, full, pmode="peer")
    trial(creds, "G peer mode, no ACL anywhere", None, None, pmode="peer")


if __name__ == "__main__":
    main()
