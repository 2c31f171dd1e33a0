"""Atomic file writing: write to a temporary name in the same folder, then rename.

A reader never sees a half-written file under its final name, even after a crash.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)


@contextmanager
def atomic_path(path: Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` when the block succeeds.

    The temporary file keeps ``path``'s suffix (so writers that pick a format by extension
    work) and is removed when the block raises.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=(suffix or path.suffix) + ".partial", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        _replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def _replace(tmp: str | os.PathLike[str], path: str | os.PathLike[str]) -> None:
    """``os.replace``, with a folder at ``path`` an OutputError naming it (a rename cannot replace a folder)."""
    try:
        os.replace(tmp, path)
    except (IsADirectoryError, NotADirectoryError) as exc:
        from thermalbench.errors import OutputError

        what = "is a folder; give a file name" if os.path.isdir(path) else f"cannot be written: {exc.strerror}"
        raise OutputError(f"{os.fspath(path)}: {what}") from None


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes | memoryview) -> str:
    """Write ``data`` to ``path`` atomically; returns its sha256 (hex), so a manifest need not re-read it.

    The temporary name is ``.<name>.<pid>.partial`` beside ``path``: unique per process, and
    cheaper than a random name for the many small files of a sequence. Plain ``os`` calls on a str path: a
    sequence writes thousands of these from an I/O thread, and pathlib's and file objects' Python work there
    holds the GIL the decoding thread wants (40 us a file).
    """
    path = os.fspath(path)
    folder, name = os.path.split(path)
    tmp = os.path.join(folder, f".{name}.{os.getpid()}.partial")
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_BINARY", 0)
    try:
        try:
            fd = os.open(tmp, flags, 0o666)
        except FileNotFoundError:
            os.makedirs(folder, exist_ok=True)
            fd = os.open(tmp, flags, 0o666)
        try:
            view = memoryview(data).cast("B")
            while view:
                view = view[os.write(fd, view):]
        finally:
            os.close(fd)
        _replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return hashlib.sha256(data).hexdigest()


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: Path, obj: Any) -> None:
    """Write ``obj`` as indented, key-sorted JSON with a trailing newline, atomically."""
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def atomic_write_with(path: Path, write: Callable[[Path], None]) -> None:
    """Call ``write(tmp_path)`` and rename the result onto ``path``."""
    with atomic_path(path) as tmp:
        write(tmp)


def dataset_above(path: Path) -> Path | None:
    """The dataset or sequence folder that ``path`` would be written into (a folder above it holding
    ``dataset.json``, or ``frames.csv`` and ``manifest.json``), or None."""
    for d in Path(path).absolute().parents:
        if (d / "dataset.json").is_file() or ((d / "frames.csv").is_file() and (d / "manifest.json").is_file()):
            return d
    return None


def guard_output(path: str | os.PathLike[str], kind: str, is_own: Callable[[Path], bool], overwrite: bool = False) -> Path:
    """Check an output file before anything is written to it: not a folder; unless ``overwrite``, not inside a
    dataset and not an existing file that ``is_own`` does not recognise as a ``kind`` (a score JSON, a board).

    Raises:
        OutputError: naming the path and what it is.
    """
    from thermalbench.errors import OutputError

    p = Path(path)
    if p.is_dir():
        raise OutputError(f"{p}: is a folder; give the {kind}'s file name")
    if overwrite:
        return p
    if (d := dataset_above(p)) is not None:
        raise OutputError(f"{p}: inside the dataset {d}; a {kind} is not written into a dataset (--overwrite insists)")
    if p.exists():
        try:
            own = p.is_file() and is_own(p)
        except (OSError, ValueError):
            own = False
        if not own:
            raise OutputError(f"{p}: exists and is not a {kind}; it is not replaced (--overwrite replaces it)")
    return p


def json_with_keys(*keys: str) -> Callable[[Path], bool]:
    """``is_own`` for :func:`guard_output`: a JSON object (under 64 MB) holding every one of ``keys``."""

    def check(p: Path) -> bool:
        if p.stat().st_size > 64 << 20:
            return False
        data = json.loads(p.read_text(encoding="utf-8"))
        return isinstance(data, dict) and all(k in data for k in keys)

    return check


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file, read in chunks (memory bounded)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def _checksum_cache() -> Any:
    """The per-user checksum cache (SQLite, ``$THERMALBENCH_CACHE`` or ``~/.cache/thermalbench``), or None
    where it cannot be opened (every digest is then computed)."""
    import sqlite3

    folder = Path(os.environ.get("THERMALBENCH_CACHE") or Path.home() / ".cache" / "thermalbench")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        con = sqlite3.connect(str(folder / "sha256.sqlite"), timeout=10.0, isolation_level=None)
        con.execute("PRAGMA journal_mode=WAL")
        con.execute("PRAGMA synchronous=OFF")  # a cache: a lost row is computed again
        con.execute("CREATE TABLE IF NOT EXISTS sha256 (path TEXT PRIMARY KEY, size INTEGER, mtime_ns INTEGER, "
                    "ino INTEGER, digest TEXT)")
        return con
    except (OSError, sqlite3.Error):
        return None


_CACHE: list[Any] = []


def sha256_cached(path: Path) -> str:
    """:func:`sha256_file`, remembered per (absolute path, size, mtime, inode): a file read again unchanged is
    not hashed again, so checking ground truth on every score stays fast. A file changed in any of those is
    hashed again."""
    import sqlite3

    p = Path(path).absolute()
    st = p.stat()
    if not _CACHE:
        _CACHE.append(_checksum_cache())
    con = _CACHE[0]
    key = (str(p), st.st_size, st.st_mtime_ns, st.st_ino)
    if con is not None:
        try:
            row = con.execute("SELECT digest FROM sha256 WHERE path=? AND size=? AND mtime_ns=? AND ino=?", key).fetchone()
            if row is not None:
                return str(row[0])
        except sqlite3.Error as exc:  # the cache is an optimisation: a broken one means hashing again
            log.debug("checksum cache unreadable (%s); hashing %s", exc, p)
    digest = sha256_file(p)
    if con is not None:
        try:
            con.execute("INSERT OR REPLACE INTO sha256 VALUES (?,?,?,?,?)", (*key, digest))
        except sqlite3.Error as exc:
            log.debug("checksum cache not written (%s): %s", exc, p)
    return digest


def sha256_tree(path: Path) -> str:
    """sha256 of a file, or of a folder: of each file's relative path and sha256, in sorted order."""
    path = Path(path)
    if path.is_file():
        return sha256_file(path)
    h = hashlib.sha256()
    for f in sorted(p for p in path.rglob("*") if p.is_file()):
        h.update(f.relative_to(path).as_posix().encode())
        h.update(sha256_file(f).encode())
    return h.hexdigest()


def read_text(path: Path, error: type[Exception], limit: int | None = None) -> str:
    """A UTF-8 text file from outside; a missing or unreadable file, text that is not UTF-8 or a file over
    ``limit`` bytes raises ``error`` naming the file (and the first bad byte)."""
    path = Path(path)
    try:
        if limit is not None and (size := path.stat().st_size) > limit:
            raise error(f"{path}: {size} bytes, more than the {limit} this file may hold")
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text (byte {exc.start})") from exc


def read_json(path: Path, error: type[Exception]) -> Any:
    """A JSON file from outside (see :func:`read_text`); invalid JSON raises ``error`` naming the file."""
    text = read_text(path, error)
    try:
        return json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise error(f"{path}: not valid JSON: {exc}") from exc


MAX_YAML_BYTES = 16 << 20  # a calibration, config, plan or meta file is kilobytes


def _no_alias_loader() -> type[Any]:
    import yaml

    class NoAliasLoader(yaml.SafeLoader):
        """SafeLoader that refuses aliases (``*name``): a few hundred bytes of nested aliases ("billion
        laughs") expand to gigabytes when the values are copied or serialised, and no file of ours needs one."""

        def compose_node(self, parent: Any, index: Any) -> Any:
            if self.check_event(yaml.AliasEvent):
                event = self.peek_event()  # type: ignore[no-untyped-call]
                raise yaml.composer.ComposerError(None, None, f"alias *{event.anchor} is not allowed (anchors and "
                                                  "aliases are refused in files read from outside)", event.start_mark)
            return super().compose_node(parent, index)

    return NoAliasLoader


def parse_yaml(text: str, source: str, error: type[Exception]) -> Any:
    """Parse YAML text from outside (``source`` names it in errors): safe types only, no aliases, a bounded
    size and nesting; any problem raises ``error`` naming ``source``."""
    import yaml

    if len(text) > MAX_YAML_BYTES:
        raise error(f"{source}: {len(text)} characters, more than a YAML file of ours may hold ({MAX_YAML_BYTES})")
    try:
        return yaml.load(text, Loader=_no_alias_loader())  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as exc:
        raise error(f"{source}: not valid YAML: {' '.join(str(exc).split())}") from exc
    except RecursionError as exc:
        raise error(f"{source}: not valid YAML: nested too deeply") from exc


def read_yaml(path: Path, error: type[Exception]) -> Any:
    """Parse a YAML file (see :func:`parse_yaml`); a missing, unreadable, non-UTF-8 or oversized file or bad
    YAML raises ``error`` naming the file."""
    return parse_yaml(read_text(path, error, MAX_YAML_BYTES), str(path), error)
