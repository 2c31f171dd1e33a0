"""Stage functions of the graph tests (importable by the spawned workers and Ray tasks: ``tests._reproduce_toy``)."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any


def write(out: Path, inputs: dict[str, Path], params: dict[str, Any]) -> dict[str, Any]:
    """``value.txt``: the sum of ``params["value"]`` and the inputs' values; one line per call in ``calls``."""
    with open(params["calls"], "a") as fh:
        fh.write(f"{params['name']}\n")
    if params.get("sleep_s"):
        (Path(params["calls"]).parent / f"started.{params['name']}").write_text(str(os.getpid()))
        time.sleep(params["sleep_s"])
    if params.get("fail"):
        from thermalbench.errors import ConfigError

        raise ConfigError(f"asked to fail ({params['name']})")
    total = params["value"] + sum(int((p / "value.txt").read_text()) for p in inputs.values())
    (out / "value.txt").write_text(str(total))
    return {"value": total, "inputs": sorted(inputs), "pid": os.getpid()}


def crash(out: Path, inputs: dict[str, Path], params: dict[str, Any]) -> dict[str, Any]:
    """A bug: an exception that is not a ThermalBenchError."""
    return {"value": 1 // 0}


def report(out: Path, inputs: dict[str, Path], params: dict[str, Any]) -> dict[str, Any]:
    """A stage that logs a progress line (as a training does) and then works ``params["sleep_s"]`` seconds."""
    from thermalbench.progress import Progress

    Progress("toy work", 4, "step", interval_s=0.0).update(1, loss=0.5)
    time.sleep(params["sleep_s"])
    (out / "value.txt").write_text("1")
    return {"value": 1}
