"""The registered methods as the reproduction sees them (``baselines.registry``, imported on use: listing them
needs no torch)."""

from __future__ import annotations


def method_names() -> list[str]:
    from baselines import registry

    return registry.names()


def method_tasks(name: str) -> frozenset[str]:
    from baselines import registry

    tasks: frozenset[str] = registry.get(name).tasks
    return tasks
