"""``nashnet reproduce``: the paper's Section V experiments and the loss map beyond it.

experiments (what runs; pure), batch (the loss map's vectorised Euler loop; pure), metrics and
table (numbers and rows; pure), figures (matplotlib, imported lazily), runner (files, network)."""
from .experiments import EXPERIMENTS  # noqa: F401
