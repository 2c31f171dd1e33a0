"""requirements.lock: the committed lock of every dependency, and the check that it matches pyproject.toml.

    python tools/lock.py check                      # exit 1, one line naming `make lock`, when they disagree
    python tools/lock.py compile --pip-compile BIN  # what `make lock` runs: re-resolve, keeping the pins still valid
    python tools/lock.py compile --pip-compile BIN --upgrade   # `make lock UPGRADE=1`: the newest versions allowed

The lock is pip-tools' ``pip-compile`` output (exact versions and sha256 hashes of every direct and transitive
dependency of the package with all its extras, and of its build backend) under a header that lists the declarations
it was resolved from, one ``# input:`` line each. ``check`` compares those lines with pyproject.toml's
``[project] dependencies``, ``[project.optional-dependencies]`` and ``[build-system] requires``; it needs nothing
but the standard library, so it runs before any install.

pip-tools and not uv: on these machines pip's configuration points at the local CPU build of torch (a find-links
folder) and at the local indexes, which pip-compile reads through pip and uv does not (uv would resolve a CUDA torch
of several GB). The lock is resolved for the CPython and platform it is made on (3.11, x86_64 Linux here): markers
are evaluated then, so pyorbslam3 is in it.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    tomllib = None  # type: ignore[assignment]

REPO = Path(__file__).resolve().parents[1]
LOCK = REPO / "requirements.lock"
PYPROJECT = REPO / "pyproject.toml"
INPUT = "# input: "
DIGEST = "# inputs-sha256: "


class LockError(Exception):
    """The lock cannot be checked or made (a missing or unreadable file, a failed resolution)."""


def _normalise(req: str) -> str:
    """A requirement string with its whitespace removed and its name lower-cased, so that formatting alone is no
    change (``numpy >= 1.26`` and ``numpy>=1.26`` are the same declaration)."""
    req = re.sub(r"\s+", " ", req.strip())
    m = re.match(r"^([A-Za-z0-9][A-Za-z0-9._-]*)(.*)$", req)
    if m is None:
        raise LockError(f"pyproject.toml: cannot read the requirement {req!r}")
    name = re.sub(r"[-_.]+", "-", m.group(1)).lower()
    rest = m.group(2)
    # no spaces around operators and commas; a space kept only before a marker's words
    rest = re.sub(r"\s*([<>=!~,;\[\]]+)\s*", r"\1", rest)
    return name + rest


def declared_inputs(pyproject: Path = PYPROJECT) -> list[str]:
    """Every dependency declaration of ``pyproject``, as ``section: requirement`` lines in a stable order.

    Sections: ``dependencies``, ``extra NAME`` for each optional-dependencies group, ``build`` for the build
    system's requirements."""
    if tomllib is None:
        raise LockError("tools/lock.py needs Python 3.11 or newer (tomllib)")
    try:
        data = tomllib.loads(pyproject.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise LockError(f"{pyproject}: not found") from exc
    except tomllib.TOMLDecodeError as exc:
        raise LockError(f"{pyproject}: not valid TOML ({exc})") from exc
    project = data.get("project", {})
    lines = [f"dependencies: {_normalise(r)}" for r in project.get("dependencies", [])]
    for extra, reqs in sorted(project.get("optional-dependencies", {}).items()):
        lines += [f"extra {extra}: {_normalise(r)}" for r in reqs]
    lines += [f"build: {_normalise(r)}" for r in data.get("build-system", {}).get("requires", [])]
    return sorted(lines)


def digest(inputs: list[str]) -> str:
    return hashlib.sha256("\n".join(inputs).encode()).hexdigest()


def recorded_inputs(lock: Path = LOCK) -> tuple[list[str], str | None]:
    """The ``# input:`` lines and the recorded digest of ``lock``'s header."""
    try:
        text = lock.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise LockError(f"{lock.name} is missing: run `make lock`") from exc
    inputs = [ln[len(INPUT):] for ln in text.splitlines() if ln.startswith(INPUT)]
    dig = next((ln[len(DIGEST):].strip() for ln in text.splitlines() if ln.startswith(DIGEST)), None)
    return inputs, dig


def check(lock: Path = LOCK, pyproject: Path = PYPROJECT) -> str | None:
    """None when ``lock`` was made from ``pyproject``'s declarations as they are now, else a one-line reason that
    names what changed and says to run ``make lock``."""
    want = declared_inputs(pyproject)
    have, dig = recorded_inputs(lock)
    if not have or dig is None:
        return f"{lock.name} has no record of the pyproject.toml it was made from: run `make lock`"
    if dig != digest(have):
        return f"{lock.name}'s header was edited by hand (its inputs do not match their digest): run `make lock`"
    added = [x for x in want if x not in have]
    removed = [x for x in have if x not in want]
    if not added and not removed:
        return None
    parts = []
    if added:
        parts.append("new in pyproject.toml: " + ", ".join(added[:3]) + (" ..." if len(added) > 3 else ""))
    if removed:
        parts.append("no longer there: " + ", ".join(removed[:3]) + (" ..." if len(removed) > 3 else ""))
    return f"{lock.name} is out of date with pyproject.toml ({'; '.join(parts)}): run `make lock`"


def compile_lock(pip_compile: str, upgrade: bool = False, lock: Path = LOCK, pyproject: Path = PYPROJECT) -> None:
    """Resolve ``pyproject`` with pip-compile into ``lock`` (written under a temporary name, then renamed)."""
    inputs = declared_inputs(pyproject)
    fd, tmp = tempfile.mkstemp(prefix=".requirements.", suffix=".partial", dir=lock.parent)
    os.close(fd)
    try:
        if lock.exists() and not upgrade:  # pip-compile keeps the pins of its output file where they still fit
            Path(tmp).write_bytes(lock.read_bytes())
        cmd = [pip_compile, "--quiet", "--generate-hashes", "--allow-unsafe", "--strip-extras", "--no-header",
               "--no-emit-index-url", "--no-emit-find-links", "--all-extras", "--build-deps-for", "editable",
               "--output-file", tmp, pyproject.name]
        if upgrade:
            cmd.insert(1, "--upgrade")
        done = subprocess.run(cmd, cwd=pyproject.parent, check=False)
        if done.returncode != 0:
            raise LockError(f"pip-compile failed with exit code {done.returncode}; {lock.name} is unchanged")
        body = [ln for ln in Path(tmp).read_text(encoding="utf-8").splitlines()
                if not ln.startswith((INPUT, DIGEST)) and ln != "#"]
        header = [
            "# requirements.lock: every dependency of thermalbench with all its extras, exact and hashed.",
            "# Made by `make lock` (tools/lock.py, pip-tools' pip-compile) from pyproject.toml; do not edit by hand.",
            f"# Resolved with CPython {sys.version_info.major}.{sys.version_info.minor} on {sys.platform} "
            f"{os.uname().machine}.",
            *(INPUT + x for x in inputs),
            DIGEST + digest(inputs),
        ]
        Path(tmp).write_text("\n".join(header + body) + "\n", encoding="utf-8")
        os.chmod(tmp, 0o644)  # mkstemp made it private
        os.replace(tmp, lock)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="verb", required=True)
    sub.add_parser("check", help="exit 1 when requirements.lock does not match pyproject.toml")
    c = sub.add_parser("compile", help="remake requirements.lock with pip-compile")
    c.add_argument("--pip-compile", required=True, help="the pip-compile executable (make lock installs a pinned one)")
    c.add_argument("--upgrade", action="store_true", help="the newest versions allowed, not the current pins")
    args = ap.parse_args(argv)
    try:
        if args.verb == "check":
            reason = check()
            if reason is not None:
                print(reason, file=sys.stderr)
                return 1
            return 0
        compile_lock(args.pip_compile, upgrade=args.upgrade)
        return 0
    except LockError as exc:
        print(f"lock: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
