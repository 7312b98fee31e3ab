"""Per-run credentials: one mutual-TLS certificate per role, and the access-control rules.

Why mTLS and not Zenoh's usrpwd: with usrpwd only the side that *accepts* a link learns who
dialled it, so in a peer mesh (gossip decides who dials whom) half the links carry no name and a
``default_permission: deny`` ACL refuses everything on them; and every node would need every
role's password to check its callers. With mTLS both ends of every link prove a name (the
certificate's common name, ``player-3``, ``jammer``, ...) to a run-local CA, the ACL matches
``cert_common_names`` on every link, and a participant holds only its own private key.

``generate`` makes a fresh CA per run, signs one certificate per role with it and then deletes
the CA's key, so nobody -- not even the launcher -- can mint another identity for the run. Each
role's file ``credentials/<role>.json`` (mode 0600, in a 0700 directory) holds the CA
certificate, its certificate and its private key, and is all a participant needs
(``--credentials FILE`` or ``NASHNET_CREDENTIALS``).

The ACL (:func:`acl_config`) is ``default_permission: deny`` on ingress with allows per role;
an ACL acts only on the node that holds it, so every participant holds the same rules:

- only the jammer may put on ``in/**``, ``jam/**`` and ``tap/jammer``;
- only player i on ``out/<i>`` and ``flag/<i>/*``;
- only the launcher on ``ctl/**``;
- each role only its own ``status/``, ``report/``, ``alive/`` and ``ready/`` keys.

Declarations (subscribers, liveliness subscribers and queries, replies) are allowed for every
role (without them subscriptions never propagate); egress is open: the receiver decides.
Keys are matched as ``nashnet/*/...`` so one set of files serves a run and its baseline run.

Routers (``generate(..., router=True)``: one ``router`` certificate for all of a run's Zenoh
routers) hold the same rules, and every node admits what a router forwards (``router`` may put
on ``nashnet/**``): Zenoh's ACL judges a message by the certificate of the link it arrived on, so
behind a router only the first router a message enters sees its sender's own name, and that
is where the per-role rules act (docs/security.md, "Behind routers").
"""
from __future__ import annotations

import base64
import functools
import json
import os
import re
import secrets
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from ..core.keys import PREFIX

ENV = "NASHNET_CREDENTIALS"
DIR_NAME = "credentials"
MAX_FILE_BYTES = 64 * 1024
_USER = re.compile(r"^(player-[1-9][0-9]{0,5}|jammer|recorder|launcher|router)$")
ROUTER = "router"  # the one identity every Zenoh router of a run holds (docs/security.md, "Behind routers")
_OPENSSL_AT_ONCE = 32  # openssl processes running together while a run's credentials are made
_DAYS = 30  # a run's certificates outlive any run, and die with it in practice (the CA key is gone)


class CredentialsError(ValueError):
    """Credentials that cannot be used: one line naming the file, what is wrong and the fix."""


def user_of(role: str) -> str:
    """Certificate common name of a nashnet role: ``player/3`` -> ``player-3``."""
    return role.replace("/", "-")


def role_of(user: str) -> str:
    return user.replace("-", "/")


@dataclass(frozen=True)
class RoleCredentials:
    """One role's identity: what its session needs to open authenticated links."""

    path: Path
    role: str
    ca: str  # PEM texts
    cert: str
    key: str
    players: int

    def tls(self) -> dict:
        b64 = lambda s: base64.b64encode(s.encode()).decode()  # noqa: E731
        return {"root_ca_certificate_base64": b64(self.ca), "enable_mtls": True,
                # identities are checked against the run's CA and the ACL's names, not host names
                # (the same certificate serves every address a participant may listen on)
                "verify_name_on_connect": False,
                "listen_private_key_base64": b64(self.key), "listen_certificate_base64": b64(self.cert),
                "connect_private_key_base64": b64(self.key), "connect_certificate_base64": b64(self.cert)}


@dataclass(frozen=True)
class RunCredentials:
    """What ``generate`` made: a file per role."""

    dir: Path
    players: int

    def file_for(self, role: str) -> Path:
        return self.dir / f"{user_of(role)}.json"

    def role(self, role: str) -> RoleCredentials:
        return load(self.file_for(role), role)


def _openssl_exe() -> str:
    exe = shutil.which("openssl")
    if exe is None:
        raise CredentialsError("openssl: not found on PATH: install it (apt-get install openssl) "
                               "or run with --insecure")
    return exe


def _openssl_all(commands: list[list[str]], cwd: Path) -> None:
    """Run openssl once per argument list, all at once: each is mostly a process's start-up, and
    one after the other they were most of a run's start-up at N = 10 (bench_floor.py)."""
    exe = _openssl_exe()
    failed = None
    for at in range(0, len(commands), _OPENSSL_AT_ONCE):
        batch = commands[at:at + _OPENSSL_AT_ONCE]
        procs = [subprocess.Popen([exe, *args], cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                  text=True) for args in batch]
        for args, p in zip(batch, procs):
            err = p.communicate()[1]
            if p.returncode != 0 and failed is None:
                failed = f"openssl {args[0]}: {err.strip().splitlines()[-1:]}"
        if failed:
            raise CredentialsError(failed)


def generate(run_dir: str | os.PathLike, n_players: int, dir_name: str = DIR_NAME, *,
             router: bool = False) -> RunCredentials:
    """A fresh CA and one certificate per role in ``run_dir/<dir_name>`` (see the module doc);
    ``router``: also ``router.json``, the identity of the run's Zenoh routers (a local run has none)."""
    out = Path(run_dir) / dir_name
    out.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    users = [f"player-{i}" for i in range(1, n_players + 1)] + ["jammer", "recorder", "launcher"] + \
        ([ROUTER] if router else [])
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    with tempfile.TemporaryDirectory(dir=out) as tmp:  # the CA key never leaves this directory
        t = Path(tmp)
        # the CA and every role's key and request at once (a request needs no CA), then the signing
        _openssl_all([["req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", str(_DAYS),
                       "-subj", "/CN=nashnet-run-ca"]]
                     + [["req", *ec, "-keyout", f"{u}.key", "-out", f"{u}.csr", "-subj", f"/CN={u}"] for u in users], t)
        (t / "ext.cnf").write_text("basicConstraints=CA:FALSE\nextendedKeyUsage=serverAuth,clientAuth\n"
                                   "subjectAltName=DNS:nashnet\n")
        ca = (t / "ca.pem").read_text()
        # each its own serial (random, as -CAcreateserial's are): signing all at once, a shared
        # serial file would be a race
        _openssl_all([["x509", "-req", "-in", f"{u}.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
                       "-set_serial", str(secrets.randbits(63)), "-out", f"{u}.pem", "-days", str(_DAYS),
                       "-extfile", "ext.cnf"] for u in users], t)
        for u in users:
            doc = {"version": 1, "role": role_of(u), "players": n_players, "ca": ca,
                   "cert": (t / f"{u}.pem").read_text(), "key": (t / f"{u}.key").read_text()}
            fd = os.open(out / f"{u}.json", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "w") as fh:
                os.fchmod(fh.fileno(), 0o600)  # O_CREAT's mode does not apply to an existing file
                json.dump(doc, fh)
    return RunCredentials(out.resolve(), n_players)


def load(path: str | os.PathLike, role: str | None = None) -> RoleCredentials:
    """Read and check one role's credentials file; every problem is one CredentialsError line.
    With ``role``, the file must be that role's."""
    p = Path(path)
    try:
        st = p.stat()
        if st.st_size > MAX_FILE_BYTES:
            raise CredentialsError(f"{p}: {st.st_size} bytes, more than a credentials file holds "
                                   f"(limit {MAX_FILE_BYTES}): give the role's own credentials/<role>.json")
        raw = p.read_bytes()
    except OSError as exc:
        raise CredentialsError(f"{p}: cannot read the credentials file ({exc.strerror}): "
                               f"give --credentials FILE or {ENV}") from None
    if st.st_mode & 0o077:
        raise CredentialsError(f"{p}: readable by others (mode {st.st_mode & 0o777:o}): chmod 600 {p}")
    try:
        doc = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise CredentialsError(f"{p}: not a nashnet credentials file (JSON with role, ca, cert, key): "
                               f"use one that `nashnet run` wrote into <run>/credentials/") from None
    if not isinstance(doc, dict) or doc.get("version") != 1:
        raise CredentialsError(f"{p}: version: expected a version 1 nashnet credentials file")
    for name in ("role", "ca", "cert", "key"):
        if not isinstance(doc.get(name), str) or not doc[name]:
            raise CredentialsError(f"{p}: {name}: missing or not text: use the file `nashnet run` wrote")
    players = doc.get("players")
    if type(players) is not int or not 1 <= players <= 100_000:
        raise CredentialsError(f"{p}: players: expected a positive integer")
    if not _USER.match(user_of(doc["role"])) or doc["role"] != role_of(user_of(doc["role"])):
        raise CredentialsError(f"{p}: role: {doc['role']!r} is not a nashnet role "
                               f"(player/<i>, jammer, recorder, launcher, router)")
    if role is not None and doc["role"] != role:
        raise CredentialsError(f"{p}: role: these are {doc['role']}'s credentials, this process is {role}: "
                               f"give it credentials/{user_of(role)}.json")
    for name, marker in (("ca", "CERTIFICATE"), ("cert", "CERTIFICATE"), ("key", "PRIVATE KEY")):
        if f"-----BEGIN {marker}" not in doc[name] and f"-----BEGIN EC {marker}" not in doc[name]:
            raise CredentialsError(f"{p}: {name}: not a PEM {marker.lower()}")
    return RoleCredentials(p.resolve(), doc["role"], doc["ca"], doc["cert"], doc["key"], players)


def from_flag_or_env(flag_value: str | None, role: str) -> RoleCredentials | None:
    """The credentials named by ``--credentials`` or ``NASHNET_CREDENTIALS``, or None."""
    from .. import settings

    path = flag_value or settings.get().credentials
    return load(path, role) if path else None


# --------------------------------------------------------------------------- the ACL

_DECLARATIONS = ["declare_subscriber", "declare_queryable", "declare_liveliness_subscriber",
                 "liveliness_query", "query", "reply"]


def own_keys(role: str) -> tuple[list[str], list[str]]:
    """(keys ``role`` may put on, its liveliness keys), as ``nashnet/*/...`` expressions."""
    p = f"{PREFIX}/*"
    own = [f"{p}/status/{role}", f"{p}/report/{role}"]
    if role.startswith("player/"):
        i = role.split("/")[1]
        own += [f"{p}/out/{i}", f"{p}/flag/{i}/*"]
    elif role == "jammer":
        own += [f"{p}/in/**", f"{p}/jam/**", f"{p}/tap/jammer"]
    elif role == "launcher":
        own += [f"{p}/ctl/**"]
    return own, [f"{p}/alive/{role}", f"{p}/ready/{role}"]


def acl_config(players: int) -> dict:
    """The ``access_control`` section every participant of a run with ``players`` holds."""
    rules = [{"id": "declare", "messages": _DECLARATIONS, "flows": ["ingress"], "permission": "allow",
              "key_exprs": ["**"]},
             {"id": "egress", "messages": ["put", "delete", "liveliness_token"] + _DECLARATIONS,
              "flows": ["egress"], "permission": "allow", "key_exprs": ["**"]}]
    subjects, policies = [], []
    users = [f"player-{i}" for i in range(1, players + 1)] + ["jammer", "recorder", "launcher"]
    for user in users:
        puts, tokens = own_keys(role_of(user))
        rules.append({"id": f"put-{user}", "messages": ["put"], "flows": ["ingress"], "permission": "allow",
                      "key_exprs": puts})
        rules.append({"id": f"alive-{user}", "messages": ["liveliness_token"], "flows": ["ingress"],
                      "permission": "allow", "key_exprs": tokens})
        subjects.append({"id": f"s-{user}", "cert_common_names": [user]})
        policies.append({"id": f"p-{user}", "rules": ["declare", "egress", f"put-{user}", f"alive-{user}"],
                         "subjects": [f"s-{user}"]})
    # a router forwards every role's messages: what arrives from one was checked, under these
    # same rules, by the first router it entered (where the ACL saw its sender's own certificate)
    rules.append({"id": "forward-router", "messages": ["put", "liveliness_token"], "flows": ["ingress"],
                  "permission": "allow", "key_exprs": [f"{PREFIX}/**"]})
    subjects.append({"id": f"s-{ROUTER}", "cert_common_names": [ROUTER]})
    policies.append({"id": f"p-{ROUTER}", "rules": ["declare", "egress", "forward-router"], "subjects": [f"s-{ROUTER}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def zenoh_entries(creds: RoleCredentials) -> dict:
    """``{config path: JSON text}``: log in as the credentials' role over mTLS, enforce the run's ACL."""
    return {"transport/link/tls": json.dumps(creds.tls()), "access_control": _acl_json(creds.players)}


@functools.lru_cache(maxsize=4)
def _acl_json(players: int) -> str:
    """acl_config as JSON, made once per process: it is O(N) long, and a player host opens a
    session per player (at N = 200 each one's took ~30 ms to build and encode)."""
    return json.dumps(acl_config(players))
