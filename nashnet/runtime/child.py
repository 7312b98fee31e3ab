"""``python -m nashnet.runtime.child player|jammer|recorder ARGS...``: how the launcher starts
its children. The flags, output and exit codes are those of ``nashnet player|jammer|recorder``,
but only that one command's module is imported. The full CLI builds every command's parser and
so imports Rerun, pyarrow and the figure code, which cost each of the N + 2 children ~0.4 s of
CPU at start, on the same two cores as everyone else's."""
from __future__ import annotations

import argparse
import os
import sys

CHILDREN = ("player", "jammer", "recorder", "router")  # their entries in nashnet.cli.COMMANDS
HOST = "host"  # several players in one process (nashnet.runtime.host): the launcher's only


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in (*CHILDREN, HOST):
        print(f"usage: python -m nashnet.runtime.child {{{','.join((*CHILDREN, HOST))}}} ARGS...", file=sys.stderr)
        return 2
    # one BLAS thread: a participant's arrays are a few numbers long; each idle OpenBLAS thread
    # still holds a stack and a malloc arena
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    if argv[0] == HOST:
        from .host import main as host_main

        return host_main(argv[1:])
    # the CLI's command table and error handling, without building (importing) every parser
    from ..cli import COMMAND, dispatch
    from ..core.errors import ScenarioError

    command = COMMAND[argv[0]]
    p = argparse.ArgumentParser(prog=f"nashnet {argv[0]}")
    try:
        command.add_args(p)
    except ScenarioError as exc:  # a bad NASHNET_* default
        print(f"nashnet: error: {exc}", file=sys.stderr)
        return 2
    args = p.parse_args(argv[1:])
    args.command = argv[0]
    return dispatch(command.run, args)


if __name__ == "__main__":
    sys.exit(main())
