"""tools/lock.py: the check that requirements.lock was made from pyproject.toml as it is (no network, no pip-compile:
the lock's header is written by hand here the way `make lock` writes it)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

from .helpers import REPO

_spec = importlib.util.spec_from_file_location("tb_lock_tool", REPO / "tools" / "lock.py")
assert _spec is not None and _spec.loader is not None
lock = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(lock)

PYPROJECT = """\
[build-system]
requires = ["setuptools>=77"]

[project]
name = "x"
dependencies = ["numpy >= 1.26, <3", "PyYAML>=6.0"]

[project.optional-dependencies]
learn = ["torch==2.13.0"]
dev = ["ruff==0.17.8"]
"""


def _write(tmp_path: Path, pyproject: str = PYPROJECT, header_of: str | None = None) -> tuple[Path, Path]:
    """A pyproject.toml and a lock whose header records ``header_of`` (default: the same pyproject)."""
    pp = tmp_path / "pyproject.toml"
    pp.write_text(header_of if header_of is not None else pyproject)
    inputs = lock.declared_inputs(pp)
    pp.write_text(pyproject)
    lk = tmp_path / "requirements.lock"
    lk.write_text("".join(f"{lock.INPUT}{x}\n" for x in inputs) + f"{lock.DIGEST}{lock.digest(inputs)}\n"
                  "numpy==2.4.6 \\\n    --hash=sha256:00\n")
    return pp, lk


def test_declarations_are_read_from_every_section_and_formatting_is_no_change(tmp_path):
    pp, lk = _write(tmp_path)
    assert lock.declared_inputs(pp) == sorted([
        "build: setuptools>=77", "dependencies: numpy>=1.26,<3", "dependencies: pyyaml>=6.0",
        "extra dev: ruff==0.17.8", "extra learn: torch==2.13.0"])
    assert lock.check(lk, pp) is None
    pp.write_text(PYPROJECT.replace('"numpy >= 1.26, <3"', '"numpy>=1.26,<3"'))
    assert lock.check(lk, pp) is None


def test_a_changed_pin_names_itself_and_make_lock(tmp_path):
    pp, lk = _write(tmp_path, PYPROJECT.replace("torch==2.13.0", "torch==2.14.1"), header_of=PYPROJECT)
    reason = lock.check(lk, pp)
    assert reason is not None and "\n" not in reason
    assert "extra learn: torch==2.14.1" in reason and "torch==2.13.0" in reason and reason.endswith("run `make lock`")


def test_a_new_and_a_removed_dependency_are_named(tmp_path):
    pp, lk = _write(tmp_path, PYPROJECT.replace('"PyYAML>=6.0"', '"scipy>=1.11"'), header_of=PYPROJECT)
    reason = lock.check(lk, pp)
    assert reason is not None
    assert "new in pyproject.toml: dependencies: scipy>=1.11" in reason
    assert "no longer there: dependencies: pyyaml>=6.0" in reason


def test_a_lock_without_header_or_with_a_hand_edited_one_is_refused(tmp_path):
    pp, lk = _write(tmp_path)
    text = lk.read_text()
    lk.write_text("numpy==2.4.6\n")
    assert "has no record of the pyproject.toml" in (lock.check(lk, pp) or "")
    lk.write_text(text.replace("torch==2.13.0", "torch==2.14.1"))
    pp.write_text(PYPROJECT.replace("torch==2.13.0", "torch==2.14.1"))
    assert "edited by hand" in (lock.check(lk, pp) or "")


def test_missing_files_and_bad_toml_raise_lock_errors(tmp_path):
    pp, lk = _write(tmp_path)
    with pytest.raises(lock.LockError, match=r"requirements\.lock is missing: run `make lock`"):
        lock.check(tmp_path / "elsewhere" / "requirements.lock", pp)
    with pytest.raises(lock.LockError, match=r"pyproject\.toml: not found"):
        lock.check(lk, tmp_path / "elsewhere" / "pyproject.toml")
    pp.write_text("[project\n")
    with pytest.raises(lock.LockError, match=r"pyproject\.toml: not valid TOML"):
        lock.check(lk, pp)
    pp.write_text('[project]\ndependencies = ["!!"]\n')
    with pytest.raises(lock.LockError, match=r"cannot read the requirement '!!'"):
        lock.declared_inputs(pp)


def test_the_committed_lock_matches_pyproject_and_the_command_says_so():
    """What `make test` checks first: the repository's own lock (exit 0, silent)."""
    done = subprocess.run([sys.executable, str(REPO / "tools" / "lock.py"), "check"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
