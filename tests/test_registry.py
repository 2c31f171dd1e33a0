"""Every registered method resolves to a callable, and the CLI names the registered ones."""

from __future__ import annotations

import pytest

from baselines import registry
from thermalbench.cli import main


@pytest.mark.parametrize("table,name", [(t, n) for t in (registry.TRAIN, registry.RUN) for n in t])
def test_every_registered_method_resolves(table, name):
    pytest.importorskip("torch", reason="the methods need the 'learn' extra")
    assert callable(registry.resolve(table, name))


def test_unknown_methods_are_named_errors(capsys):
    with pytest.raises(KeyError, match="registered: darkslam"):
        registry.resolve(registry.RUN, "orbslam3")
    assert main(["run", "orbslam3", "--dataset", "d", "--sequence", "s", "--weights", "w", "--out", "o"]) == 2
    assert "runnable: darkslam, constant-velocity" in capsys.readouterr().err
