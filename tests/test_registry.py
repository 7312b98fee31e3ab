"""The experiment registry: one record per experiment carries its run, its figure and its line."""
import json

import pytest

from nashnet.cli import main
from nashnet.reproduce import experiments as E
from nashnet.reproduce import figures


def test_every_experiment_carries_its_description_run_and_figure():
    assert E.EXPERIMENTS, "no experiments registered"
    for name, spec in E.EXPERIMENTS.items():
        assert spec.name == name and spec.description.strip(), name
        assert callable(spec.build) and spec.draw.__module__ == figures.__name__, name
        assert spec.draw.__name__ == f"fig_{name}", name  # the figure drawn is the experiment's own


def test_a_name_registered_twice_is_refused():
    spec = next(iter(E.EXPERIMENTS.values()))
    with pytest.raises(ValueError, match="unique"):
        E._registry(spec, spec)


def test_list_names_every_registered_experiment(capsys):
    assert main(["reproduce", "--list", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)["experiments"]
    assert [d["name"] for d in listed] == list(E.EXPERIMENTS)
    assert all(d["description"] == E.EXPERIMENTS[d["name"]].description for d in listed)
