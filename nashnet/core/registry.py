"""Looking up what a scenario names in one of the registries (attack behaviours, schedule
kinds): a registered name, or ``package.module:name`` for one that the module registers when
imported, so that every process of a run, which reads the same file, imports it too."""
from __future__ import annotations

import importlib
from collections.abc import Mapping

from .errors import ScenarioError


def lookup(spec, registry: Mapping, field: str, noun: str):
    """``registry[name]`` for the name ``spec`` gives, importing ``spec``'s module first when it
    is ``module:name``. Else one ScenarioError line naming ``field`` and the known names."""
    if not isinstance(spec, str):
        raise ScenarioError(field, f"expected a name, got {spec!r:.60}; allowed: {', '.join(registry)}")
    name = spec
    if ":" in spec:
        mod_name, _, name = spec.partition(":")
        try:
            importlib.import_module(mod_name)
        except Exception as exc:  # noqa: BLE001 - any import failure is this field's error
            raise ScenarioError(field, f"cannot import module {mod_name!r:.60}: {str(exc):.200}") from None
        if name not in registry:
            raise ScenarioError(field, f"module {mod_name!r:.60} registered no {noun} {name!r:.60}; "
                                       f"allowed: {', '.join(registry)}")
    if name not in registry:
        shown = spec if len(spec) <= 60 else spec[:57] + "..."
        raise ScenarioError(field, f"unknown {shown!r}; allowed: {', '.join(registry)}")
    return registry[name]
