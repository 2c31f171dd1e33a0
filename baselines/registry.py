"""The one list of methods the CLI can train and run: name -> ``module:function`` (imported on use, so
listing them needs no torch). ``tests/test_registry.py`` walks it."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

TRAIN: dict[str, str] = {
    "darkslam": "baselines.darkslam.train:train_darkslam",  # PoseNet + DepthNet, self-supervised
    "loopnet": "baselines.darkslam.train_loopnet:train_loopnet",  # DarkSLAM's loop-closure embedding
}
RUN: dict[str, str] = {
    "darkslam": "baselines.darkslam.run:run_darkslam",  # needs --weights (and --loop-weights for loop closure)
    "constant-velocity": "baselines.floors:constant_velocity",  # the floor: no sensor data
}


def resolve(table: dict[str, str], name: str) -> Callable[..., Any]:
    """The function registered under ``name``; KeyError names the registered ones."""
    if name not in table:
        raise KeyError(f"{name!r}; registered: {', '.join(table)}")
    module, func = table[name].split(":")
    return getattr(importlib.import_module(module), func)  # type: ignore[no-any-return]
