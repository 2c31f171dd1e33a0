"""The one list of methods: name -> ``module:Class`` of a :class:`~baselines.method.Method` (imported on
use; the method modules import torch only when they train or run, so listing needs none).
``tests/test_registry.py`` instantiates every one with its default config.

Another package (or a test) adds a method with :func:`register`.
"""

from __future__ import annotations

import importlib

from baselines.method import Method, check_declaration
from thermalbench.errors import ConfigError

METHODS: dict[str, str] = {
    "darkslam": "baselines.darkslam.method:DarkSLAM",  # PoseNet + DepthNet odometry, LoopNet loop closure, depth
    "darkslam-no-eca": "baselines.darkslam.method:DarkSLAMNoECA",  # the paper's ablation rows: presets
    "darkslam-no-ska": "baselines.darkslam.method:DarkSLAMNoSKA",
    "sc-sfmlearner": "baselines.darkslam.method:SCSfMLearner",  # a preset of DarkSLAM's trainer
    "shin2022": "baselines.darkslam.method:Shin2022",  # Shin et al. 2022: a preset of the trainer + its loss image
    "loopnet": "baselines.darkslam.method:LoopNetMethod",  # DarkSLAM's loop detector on its own
    "classical-vo": "baselines.classical_vo:ClassicalVO",  # OpenCV monocular VO: no learning
    "voedisch": "baselines.voedisch:Voedisch",  # CL-SLAM's loop closure on the sc-sfmlearner odometry
    "orbslam3": "baselines.orbslam3:ORBSLAM3",  # ORB-SLAM3 monocular (pyorbslam3), RGB or thermal
    "constant-velocity": "baselines.floors:ConstantVelocity",  # the floor: no sensor data
}
_ADDED: dict[str, type[Method]] = {}


def names() -> list[str]:
    """Every registered method's name, in registration order."""
    return [*METHODS, *(n for n in _ADDED if n not in METHODS)]


def get(name: str) -> type[Method]:
    """The method class registered as ``name``, its declarations checked.

    Raises:
        ConfigError: an unknown name (the registered ones are listed), a class that does not declare
            what a method must, or a module that cannot be imported.
    """
    if name in _ADDED:
        cls = _ADDED[name]
    elif name in METHODS:
        module, attr = METHODS[name].split(":")
        try:
            cls = getattr(importlib.import_module(module), attr)
        except ImportError as exc:
            raise ConfigError(f"method {name} cannot be imported: {exc} (pip install -e '.[learn]'?)") from exc
    else:
        raise ConfigError(f"unknown method {name!r}; methods: {', '.join(names())}")
    check_declaration(cls)
    if cls.name != name:
        raise ConfigError(f"method {name!r} is registered as a class named {cls.name!r}")
    return cls


def register(cls: type[Method]) -> type[Method]:
    """Add a method class under its ``name`` (usable as a decorator).

    Raises:
        ConfigError: the class does not declare what a method must, or the name is taken.
    """
    check_declaration(cls)
    if cls.name in METHODS or (cls.name in _ADDED and _ADDED[cls.name] is not cls):
        raise ConfigError(f"method name {cls.name!r} is taken")
    _ADDED[cls.name] = cls
    return cls


def unregister(name: str) -> None:
    """Remove a method added with :func:`register` (the built-in ones stay)."""
    _ADDED.pop(name, None)


__all__ = ["METHODS", "get", "names", "register", "unregister"]
