"""``python -m nashnet.runtime.child player|jammer|recorder ARGS...``: how the launcher starts
its children. The flags, output and exit codes are those of ``nashnet player|jammer|recorder``,
but only that one command's module is imported. The full CLI builds every command's parser and
so imports Rerun, pyarrow and the figure code, which cost each of the N + 2 children ~0.4 s of
CPU at start, on the same two cores as everyone else's."""
from __future__ import annotations

import argparse
import importlib
import os
import sys

COMMANDS = {  # command -> (module, add-args function, main function)
    "player": ("nashnet.agents.player", "add_player_args", "player_main"),
    "jammer": ("nashnet.attacker.jammer", "add_jammer_args", "jammer_main"),
    "recorder": ("nashnet.recorder.process", "add_recorder_args", "recorder_main"),
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in COMMANDS:
        print(f"usage: python -m nashnet.runtime.child {{{','.join(COMMANDS)}}} ARGS...", file=sys.stderr)
        return 2
    mod, add, fn = COMMANDS[argv[0]]
    # one BLAS thread: a participant's arrays are a few numbers long; each idle OpenBLAS thread
    # still holds a stack and a malloc arena
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    module = importlib.import_module(mod)
    p = argparse.ArgumentParser(prog=f"nashnet {argv[0]}")
    getattr(module, add)(p)
    args = p.parse_args(argv[1:])
    args.command = argv[0]
    from ..cli import dispatch  # the CLI's error handling, without building every parser

    return dispatch(getattr(module, fn), args)


if __name__ == "__main__":
    sys.exit(main())
