"""``nashnet credentials SCENARIO``: a run's certificates, made once, for participants started
elsewhere (other hosts, containers, `nashnet run --attach`): a fresh CA and one file per role
(``<role>.json``, mode 0600, in a 0700 folder), ``router.json`` too with ``--router``
(docs/security.md, "Behind routers"). ``nashnet run`` makes its own for every local run."""
from __future__ import annotations

import sys
from pathlib import Path


def add_credentials_args(p) -> None:
    p.add_argument("scenario", help="bundled name or TOML/JSON path: its game says how many players")
    p.add_argument("--out", default="credentials", metavar="DIR",
                   help="the folder to make (default ./credentials); it must not hold credentials already")
    p.add_argument("--router", action="store_true",
                   help="also router.json, the identity of the run's Zenoh routers (one a host)")


def credentials_main(args) -> int:
    from ..runtime import credentials as cr
    from .output import scenario_arg

    sc = scenario_arg(args.scenario)  # a bad scenario is one line and exit 2 (ScenarioError)
    out = Path(args.out)
    if out.exists() and (not out.is_dir() or any(out.glob("*.json"))):
        what = "is not a folder" if not out.is_dir() else "holds credentials already"
        print(f"nashnet credentials: error: --out {out}: {what}; a new CA would make the old files "
              f"useless to whoever holds them: remove it or pick another folder", file=sys.stderr)
        return 2
    try:
        made = cr.generate(out.parent, sc.N, dir_name=out.name, router=args.router)
    except (cr.CredentialsError, OSError) as exc:
        print(f"nashnet credentials: error: {exc}", file=sys.stderr)
        return 2
    files = sorted(p.name for p in made.dir.iterdir())
    print(f"{len(files)} files in {made.dir} (mode 0600; the CA's key was not kept), one per role of "
          f"{sc.name}'s {sc.N} players: {', '.join(files)}")
    print("give each host only the files of the roles it runs (and router.json to its router); "
          "each process takes its own with --credentials FILE or NASHNET_CREDENTIALS")
    return 0
