"""Shim ``rsu_ego_order``: a roadside unit with a negative folder id is never the ego (as in main).

Trigger: ``opencood.data_utils.datasets.basedataset`` lacks OpenCOOD main's reordering of a
negative first agent folder (opencoodx 0.1.19). OpenCOOD takes the first string-sorted
agent folder of a scenario as the ego; V2XSet-style data name the roadside unit ``-1``,
which sorts before every CAV id. On opencoodx the RSU then becomes the ego: the ego sits
5 m up a pole, the z range drops every box and the evaluation has no ground truth at
all. OpenCOOD main moves a negative first folder to the end of the list before it keeps
the first ``max_cav`` agents; this shim gives opencoodx's ``BaseDataset`` the same order:
its ``__init__`` runs with no agent limit, then each scenario's agents are put in main's
order (a negative first folder last), cut to ``max_cav`` (with opencoodx's "too many
cavs" message), and the first one is marked the ego.
"""

from __future__ import annotations

import inspect
import re
from collections import OrderedDict
from typing import Any

from .common import is_ours, mark

#: where OpenCOOD's datasets list a scenario's agents
MODULE = "opencood.data_utils.datasets.basedataset"
#: agents allowed while the original ``__init__`` lists them (the real limit is applied after)
_NO_LIMIT = 1 << 30


def main_agent_order(agents: list[str]) -> list[str]:
    """OpenCOOD main's order of a scenario's string-sorted agent folders: a negative first id last."""
    if agents and re.fullmatch(r"-\d+", agents[0]):
        return agents[1:] + agents[:1]
    return list(agents)


def _reorder(dataset: Any, max_cav: int) -> None:
    """Put every scenario of ``dataset.scenario_database`` in main's agent order, cut to ``max_cav``."""
    for index, scenario in dataset.scenario_database.items():
        order = main_agent_order(list(scenario))
        if len(order) > max_cav:
            print("too many cavs")
        kept = OrderedDict((cav, scenario[cav]) for cav in order[:max_cav])
        for position, content in enumerate(kept.values()):
            content["ego"] = position == 0
        dataset.scenario_database[index] = kept


def apply() -> bool:
    """Wrap opencoodx's ``BaseDataset.__init__`` when it lacks main's RSU reordering; True when active."""
    import importlib

    module = importlib.import_module(MODULE)
    base = module.BaseDataset
    if is_ours(base.__init__):
        return True
    if re.search(r"int\(cav_list\[0\]\)\s*<\s*0", inspect.getsource(base.__init__)):
        return False  # OpenCOOD main: it orders the agents itself
    original = base.__init__

    def __init__(self: Any, params: dict, visualize: bool, train: bool = True) -> None:
        train_params = params.get("train_params") or {}
        max_cav = int(train_params.get("max_cav", 7))
        unlimited = {**params, "train_params": {**train_params, "max_cav": _NO_LIMIT}}
        original(self, unlimited, visualize, train)
        self.params, self.max_cav = params, max_cav
        _reorder(self, max_cav)

    base.__init__ = mark(__init__, "__init__")
    return True
