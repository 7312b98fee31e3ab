"""Benchmark-only: applies ``NASHNET_BENCH_PATCH`` in every process started with this folder on
PYTHONPATH (what ``bench/_common.py``'s ``patched_env`` gives the launcher's children), so an
A/B of a choice nashnet's code has made patches the code instead of the code carrying a switch.
It shadows any other sitecustomize on the path, for those processes only."""
import os
import sys

if os.environ.get("NASHNET_BENCH_PATCH"):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from _common import apply_patches

    apply_patches(os.environ["NASHNET_BENCH_PATCH"])
