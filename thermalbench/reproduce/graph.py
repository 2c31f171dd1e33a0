"""A graph of stages whose outputs are cached by digest: what ``thermalbench reproduce`` runs.

A :class:`Stage` names a module-level function (``"module:function"``), its JSON parameters and the stages it
reads. Its **key** is the sha256 of its name, function, parameters, its code version (the source it can run:
:mod:`thermalbench.reproduce.codeversion`) and the keys of the stages it reads; its output lives in
``STORE/<name>-<key[:16]>/``. A stage runs in a folder of its own (``STORE/.tmp-...``) that is renamed into place
only when the function returned and ``stage.json`` (parameters, result, seconds) is written; so a rerun skips
every stage whose folder is there, and a kill -9 at any point leaves at most a temporary folder, removed by the
next run. A stage that fails is reported with its error; the stages that read it are skipped, the others go on.

Stages run in local worker processes (``jobs``; spawn, so each imports afresh) or, with a Ray address, as Ray
tasks on that cluster (``num_cpus`` and ``num_gpus`` from the stage): Ray places them; this module only submits
the stages whose inputs are done. The store must then be on storage every node of the cluster sees.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import importlib
import json
import logging
import multiprocessing
import os
import shutil
import socket
import sys
import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from thermalbench.errors import ConfigError, ThermalBenchError
from thermalbench.fileio import atomic_write_text
from thermalbench.progress import LOGGER as PROGRESS_LOGGER
from thermalbench.progress import format_duration

log = logging.getLogger(__name__)
STAGE_JSON = "stage.json"


class StageError(ThermalBenchError):
    """A stage function failed (the message names the stage)."""


@dataclass(frozen=True)
class Stage:
    """One node of the graph: ``fn(out: Path, inputs: dict[stage name, Path], params: dict) -> dict`` (the result,
    JSON), run into the empty folder ``out``."""

    name: str
    fn: str
    params: Mapping[str, Any] = field(default_factory=dict)
    deps: tuple[str, ...] = ()
    gpu: bool = False
    estimate_s: float = 60.0  # a guess of its wall time on 2 CPU cores, for the first ETA
    kind: str = ""  # what it is (synthesise, ingest, train, ...) for the progress line and the summary
    # stages it reads when they succeeded: it runs without those that failed (the tables of what was scored), in a
    # folder keyed by which ones are missing
    soft_deps: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.name or any(c in self.name for c in "/\\ ") or self.name.startswith("."):
            raise ConfigError(f"stage name {self.name!r}: no slashes, spaces or leading dot")


def code_digest(packages: tuple[str, ...] = ("thermalbench", "baselines")) -> str:
    """sha256 over the path and bytes of every ``.py`` and ``.yaml`` file of ``packages`` (the code version that
    the stage keys carry: an edit anywhere makes every stage new)."""
    h = hashlib.sha256()
    for pkg in packages:
        try:
            mod = importlib.import_module(pkg)
        except ImportError:
            continue
        root = Path(mod.__file__ or "").parent
        for f in sorted(root.rglob("*")):
            if f.suffix in (".py", ".yaml") and "__pycache__" not in f.parts:
                h.update(f"{pkg}/{f.relative_to(root).as_posix()}\0".encode())
                h.update(f.read_bytes())
    return h.hexdigest()


def stage_keys(stages: list[Stage], code: str | Callable[[str], str]) -> dict[str, str]:
    """Every stage's key (see the module docstring); ``stages`` in any order. ``code`` is the code version of every
    stage, or a function of a stage's ``fn`` that gives its own (:func:`~thermalbench.reproduce.codeversion.
    stage_code_digest`).

    Raises:
        ConfigError: a stage reads one that is not in the graph, a name appears twice, or a cycle.
    """
    by_name: dict[str, Stage] = {}
    for s in stages:
        if s.name in by_name:
            raise ConfigError(f"stage {s.name} appears twice")
        by_name[s.name] = s
    keys: dict[str, str] = {}

    def key(name: str, path: tuple[str, ...]) -> str:
        if name in keys:
            return keys[name]
        if name in path:
            raise ConfigError(f"stages form a cycle: {' -> '.join(path + (name,))}")
        s = by_name[name]
        for d in (*s.deps, *s.soft_deps):
            if d not in by_name:
                raise ConfigError(f"stage {name} reads {d}, which is not in the graph")
        doc = {"name": s.name, "fn": s.fn, "params": s.params, "code": code if isinstance(code, str) else code(s.fn),
               "deps": {d: key(d, path + (name,)) for d in (*s.deps, *s.soft_deps)}}
        keys[name] = hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()
        return keys[name]

    for s in stages:
        key(s.name, ())
    return keys


def _call(fn: str, out: str, inputs: dict[str, str], params: dict[str, Any], threads: int, name: str,
          key: str, tmp_root: str) -> dict[str, Any]:
    """Run one stage in this process (a worker or a Ray task): into a temporary folder, then renamed into ``out``.
    Returns ``stage.json``'s document; raises StageError with the stage's message."""
    # the networks' intra-op threads: those of this stage, not the machine's cores (torch reads these when a stage
    # imports it in this fresh process; a process that has it already is told directly)
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(threads)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(threads)
    final = Path(out)
    tmp = Path(tmp_root) / f".tmp-{final.name}-{os.getpid()}-{time.time_ns()}"
    tmp.mkdir(parents=True)
    t0 = time.perf_counter()
    handler = _ProgressFile(progress_path(Path(tmp_root), name))
    plog = logging.getLogger(PROGRESS_LOGGER)
    plog.addHandler(handler)
    if plog.getEffectiveLevel() > logging.INFO:
        plog.setLevel(logging.INFO)
    try:
        module, attr = fn.split(":")
        result = getattr(importlib.import_module(module), attr)(tmp, {k: Path(v) for k, v in inputs.items()}, params)
        seconds = time.perf_counter() - t0
        # the result names the final folder, not the temporary one it was made in
        result = json.loads(json.dumps(result, default=str).replace(str(tmp), str(final)))
        doc = {"name": name, "key": key, "fn": fn, "params": params, "inputs": inputs, "result": result,
               "seconds": round(seconds, 3), "threads": threads, "host": socket.gethostname(),
               "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        atomic_write_text(tmp / STAGE_JSON, json.dumps(doc, indent=2, default=str) + "\n")
        if final.exists():  # another run finished it meanwhile: keep that one
            shutil.rmtree(tmp)
        else:
            tmp.rename(final)
        return doc
    except ThermalBenchError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise StageError(f"{name}: {exc}") from None
    except Exception as exc:  # a bug in a stage: keep its traceback in the message for the summary
        shutil.rmtree(tmp, ignore_errors=True)
        tb = traceback.format_exc(limit=-3).strip().splitlines()
        raise StageError(f"{name}: {type(exc).__name__}: {exc} ({' | '.join(x.strip() for x in tb[-4:-1])})") from None
    finally:
        plog.removeHandler(handler)
        handler.path.unlink(missing_ok=True)


def progress_path(store: Path, name: str) -> Path:
    """Where the worker running stage ``name`` keeps its latest progress line (removed when the stage ends)."""
    return store / f".progress-{name}"


class _ProgressFile(logging.Handler):
    """The latest line of the ``thermalbench.progress`` logger (training steps, frames run), kept in a file that
    the driver reads for its heartbeat: a stage in a worker process or a Ray task has no terminal of its own."""

    def __init__(self, path: Path) -> None:
        super().__init__(logging.INFO)
        self.path = path
        self.failed = False

    def emit(self, record: logging.LogRecord) -> None:
        try:
            atomic_write_text(self.path, record.getMessage() + "\n")
        except OSError as exc:  # a full disk or a removed store: progress is not worth failing the stage for
            if not self.failed:  # said once: the heartbeat then reads "running" for this stage
                self.failed = True
                log.warning("%s: cannot keep the progress line (%s); the heartbeat shows the stage as running",
                            self.path, exc.strerror or exc)


@dataclass
class StageOutcome:
    name: str
    kind: str
    key: str
    status: str  # cached, done, failed, skipped
    seconds: float | None = None  # of the run that made the output (cached: that earlier run's)
    error: str | None = None
    result: dict[str, Any] | None = None
    path: Path | None = None


@dataclass
class GraphResult:
    outcomes: dict[str, StageOutcome]
    wall_s: float

    def failed(self) -> list[StageOutcome]:
        return [o for o in self.outcomes.values() if o.status in ("failed", "skipped")]

    def summary(self) -> str:
        counts: dict[str, int] = {}
        for o in self.outcomes.values():
            counts[o.status] = counts.get(o.status, 0) + 1
        lines = [f"{len(self.outcomes)} stages in {self.wall_s:.0f} s: "
                 + ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))]
        lines += [f"  {o.name} failed: {o.error}" for o in self.outcomes.values() if o.status == "failed"]
        skipped = [o.name for o in self.outcomes.values() if o.status == "skipped"]
        if skipped:
            lines.append(f"  {len(skipped)} skipped because they need a stage that failed: {', '.join(skipped[:5])}"
                         + (" ..." if len(skipped) > 5 else "") + " (summary.json lists them all)")
        return "\n".join(lines)


Progress = Callable[[str], None]


class _Local:
    """Stages in ``jobs`` spawned worker processes."""

    def __init__(self, jobs: int) -> None:
        # a fresh process per stage: a run's measured peak RSS is its own, not that of a training before it
        fresh: dict[str, Any] = {"max_tasks_per_child": 1} if sys.version_info >= (3, 11) else {}
        self.pool = cf.ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"), **fresh)
        self.capacity = jobs

    def submit(self, stage: Stage, args: tuple[Any, ...]) -> Any:
        return self.pool.submit(_call, *args)

    def wait(self, pending: list[Any], timeout: float | None = None) -> list[Any]:
        done, _ = cf.wait(pending, timeout=timeout, return_when=cf.FIRST_COMPLETED)
        return list(done)

    @staticmethod
    def outcome(handle: Any) -> dict[str, Any]:
        result: dict[str, Any] = handle.result()
        return result

    def close(self, abort: list[Any] | None = None) -> None:
        """Shut the pool down; ``abort`` (the handles still running: the driver was interrupted): its workers are
        stopped at once (SIGTERM, then SIGKILL after 3 s), not waited for; their stages' temporary folders are
        removed by the next run."""
        if abort is None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            return
        # no public way to stop a ProcessPoolExecutor's workers before Python 3.14's terminate_workers()
        workers = list((getattr(self.pool, "_processes", None) or {}).values())
        for w in workers:
            w.terminate()
        for w in workers:
            w.join(3.0)
            if w.is_alive():
                w.kill()
                w.join(1.0)
        self.pool.shutdown(wait=False, cancel_futures=True)


class _Ray:
    """Stages as Ray tasks on an existing cluster."""

    def __init__(self, address: str) -> None:
        ray = connect_ray(address)
        self.ray = ray
        resources = ray.cluster_resources()
        self.gpus = float(resources.get("GPU", 0))
        self.cpus = float(resources.get("CPU", 1))
        self.capacity = max(1, int(self.cpus))  # in flight at once: what the cluster's CPUs run (set_threads)
        self.remote = ray.remote(max_calls=1)(_call)  # a fresh worker per stage, as locally

    def set_threads(self, threads: int) -> None:
        self.capacity = max(1, int(self.cpus // threads))

    def submit(self, stage: Stage, args: tuple[Any, ...]) -> Any:
        gpus = 1 if stage.gpu and self.gpus >= 1 else 0
        return self.remote.options(num_cpus=args[4], num_gpus=gpus, max_retries=0).remote(*args)

    def wait(self, pending: list[Any], timeout: float | None = None) -> list[Any]:
        done, _ = self.ray.wait(pending, num_returns=1, timeout=timeout)
        return list(done)

    def outcome(self, handle: Any) -> dict[str, Any]:
        try:
            result: dict[str, Any] = self.ray.get(handle)
        except self.ray.exceptions.RayTaskError as exc:
            cause = exc.cause if hasattr(exc, "cause") else exc
            raise StageError(str(cause)) from None
        return result

    def close(self, abort: list[Any] | None = None) -> None:
        """Disconnect; ``abort``: cancel those tasks first (the driver was interrupted), so the cluster stops them."""
        for ref in abort or []:
            try:
                self.ray.cancel(ref, force=True)
            except Exception as exc:  # a task that ended meanwhile: nothing to stop
                log.debug("ray.cancel: %s", exc)
        self.ray.shutdown()


def connect_ray(address: str) -> Any:
    """The ``ray`` module, connected to the existing cluster at ``address`` (``auto`` or ``HOST:PORT``).

    Raises:
        ConfigError: no ray package, a malformed address, or no cluster answering there (within seconds).
    """
    try:
        import ray
    except ImportError as exc:
        raise ConfigError("--ray needs the ray package: pip install -e '.[ray]'") from exc
    if address != "auto":
        _check_reachable(address)
    try:
        ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False)
    except Exception as exc:  # ConnectionError, AuthenticationError (RAY_AUTH_TOKEN), RuntimeError, ...
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ConfigError(f"--ray {address}: cannot join the Ray cluster there ({first})") from None
    return ray


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Raises ConfigError unless ``HOST:PORT`` (or ``ray://HOST:PORT``) accepts a TCP connection."""
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise ConfigError(f"--ray {address}: expected auto or HOST:PORT (the head node's GCS address)")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise ConfigError(f"--ray {address}: no Ray cluster answers there ({exc.strerror or exc})") from None


def run_graph(stages: list[Stage], store: Path, *, jobs: int = 1, threads: int | None = None,
              ray_address: str | None = None, progress: Progress | None = None,
              code: str | Callable[[str], str] | None = None, heartbeat_s: float = 25.0) -> GraphResult:
    """Run every stage not already in ``store`` (see the module docstring), ``jobs`` at a time, each with ``threads``
    intra-op threads (default: the cores over ``jobs``; on Ray, the CPUs each task asks for).

    ``progress`` gets a line when a stage starts, ends or fails, and, while stages run, at least every
    ``heartbeat_s`` seconds a line per running stage: its time so far and its own latest progress line (a training's
    step, loss and time left), which the worker keeps in ``store/.progress-NAME``.

    Raises:
        ConfigError: a malformed graph, ``jobs`` < 1, or a Ray address that does not answer (before anything ran).
    """
    if jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {jobs}")
    threads = threads or max(1, (os.cpu_count() or 1) // jobs)
    t_start = time.perf_counter()
    if code is None:
        from thermalbench.reproduce.codeversion import stage_code_digest

        cache: dict[str, str] = {}
        code = lambda fn: cache.setdefault(fn, stage_code_digest(fn))  # noqa: E731
    keys = stage_keys(stages, code)
    runner: _Local | _Ray = _Ray(ray_address) if ray_address else _Local(jobs)  # a bad address fails here, first
    if isinstance(runner, _Ray):
        runner.set_threads(threads)
    store.mkdir(parents=True, exist_ok=True)
    for stale in store.glob(".tmp-*"):  # a stage killed mid-way: nothing of it is kept
        shutil.rmtree(stale, ignore_errors=True)
    for stale in store.glob(".progress-*"):
        stale.unlink(missing_ok=True)
    by_name = {s.name: s for s in stages}
    path = {s.name: store / f"{s.name}-{keys[s.name][:16]}" for s in stages}
    outcomes: dict[str, StageOutcome] = {}
    for s in stages:
        doc_path = path[s.name] / STAGE_JSON
        if doc_path.exists():
            doc = json.loads(doc_path.read_text())
            outcomes[s.name] = StageOutcome(s.name, s.kind, keys[s.name], "cached", doc.get("seconds"), None,
                                            doc.get("result"), path[s.name])
    report = progress or (lambda line: log.info("%s", line))
    last_line = [time.perf_counter()]

    def say(line: str) -> None:
        last_line[0] = time.perf_counter()
        report(line)
    todo = [s.name for s in stages if s.name not in outcomes]
    say(f"{len(stages)} stages: {len(outcomes)} cached, {len(todo)} to run")
    running: dict[Any, str] = {}
    started: dict[str, float] = {}
    interrupted = True  # until the loop ends: a signal (SIGTERM, Ctrl-C) or an error stops the running stages
    try:
        while todo or running:
            before = len(todo)
            # the longest first (training), and no more in flight than can run: "run" means running
            for name in sorted(todo, key=lambda n: -by_name[n].estimate_s):
                if len(running) >= runner.capacity:
                    break
                s = by_name[name]
                states = [outcomes[d].status if d in outcomes else None for d in s.deps]
                soft = [outcomes[d].status if d in outcomes else None for d in s.soft_deps]
                if None in soft:
                    continue
                missing = [d for d, st in zip(s.soft_deps, soft) if st in ("failed", "skipped")]
                if missing and path[name].name == f"{name}-{keys[name][:16]}":  # keyed by what it goes without
                    sub = hashlib.sha256((keys[name] + "\0" + "\0".join(missing)).encode()).hexdigest()
                    path[name] = store / f"{name}-{sub[:16]}"
                    if (path[name] / STAGE_JSON).exists():
                        doc = json.loads((path[name] / STAGE_JSON).read_text())
                        outcomes[name] = StageOutcome(name, s.kind, keys[name], "cached", doc.get("seconds"), None,
                                                      doc.get("result"), path[name])
                        todo.remove(name)
                        continue
                if any(st in ("failed", "skipped") for st in states):
                    bad = [d for d in s.deps if outcomes.get(d) and outcomes[d].status in ("failed", "skipped")]
                    outcomes[name] = StageOutcome(name, s.kind, keys[name], "skipped", error=f"needs {', '.join(bad)}")
                    todo.remove(name)
                    say(f"skip {name}: needs {', '.join(bad)}")
                elif all(st in ("cached", "done") for st in states):
                    reads = [*s.deps, *(d for d in s.soft_deps if d not in missing)]
                    args = (s.fn, str(path[name]), {d: str(path[d]) for d in reads}, dict(s.params), threads, name,
                            keys[name], str(store))
                    running[runner.submit(s, args)] = name
                    started[name] = time.perf_counter()
                    todo.remove(name)
                    say(f"run  {name} ({s.kind}); {_eta(by_name, outcomes, todo, running, started, jobs)}")
            if not running:
                if len(todo) == before and todo:  # nothing can start and nothing runs: a graph this module cannot order
                    raise ConfigError(f"stages {', '.join(todo)} wait on each other")
                continue
            wait_s = max(0.1, heartbeat_s - (time.perf_counter() - last_line[0]))
            finished = runner.wait(list(running), timeout=wait_s)
            if not finished:
                _heartbeat(say, store, running, started)
            for handle in finished:
                name = running.pop(handle)
                s = by_name[name]
                try:
                    doc = runner.outcome(handle)
                    outcomes[name] = StageOutcome(name, s.kind, keys[name], "done", doc["seconds"], None, doc["result"],
                                                  path[name])
                    say(f"done {name} in {doc['seconds']:.0f} s")
                except StageError as exc:
                    outcomes[name] = StageOutcome(name, s.kind, keys[name], "failed",
                                                  time.perf_counter() - started[name], str(exc))
                    say(f"FAIL {exc}")
                except Exception as exc:  # a worker that died (killed, out of memory)
                    outcomes[name] = StageOutcome(name, s.kind, keys[name], "failed",
                                                  time.perf_counter() - started[name], f"{name}: {type(exc).__name__}: {exc}")
                    say(f"FAIL {name}: {type(exc).__name__}: {exc}")
        interrupted = False
    finally:
        runner.close(abort=list(running) if interrupted else None)
    return GraphResult({s.name: outcomes[s.name] for s in stages}, time.perf_counter() - t_start)


def _heartbeat(say: Progress, store: Path, running: dict[Any, str], started: dict[str, float]) -> None:
    """A line per running stage: ``...  train.darkslam 2m10s: train darkslam: step 150/300 (50%), ...``."""
    now = time.perf_counter()
    for name in sorted(running.values(), key=lambda n: started[n]):
        try:
            latest = progress_path(store, name).read_text().strip()
        except OSError:  # none yet (a stage that reports no progress, or has not reached its first line)
            latest = ""
        say(f"...  {name} {format_duration(now - started[name])}" + (f": {latest}" if latest else ": running"))


def _eta(stages: dict[str, Stage], outcomes: dict[str, StageOutcome], todo: list[str], running: dict[Any, str],
         started: dict[str, float], jobs: int) -> str:
    """``N done, M to go, about T left`` from each stage's estimate (spread over ``jobs``)."""
    now = time.perf_counter()
    # the estimates scaled by how the stages of the same kind that ran so far compared with theirs; a kind none
    # of whose stages ran keeps its own estimate (a slow synthesis says nothing about training: scaling every
    # kind by the first stages' ratio made the first ETA of a cpu-small run 518 min)
    ran = [o for o in outcomes.values() if o.status == "done" and o.seconds is not None]

    def scale(kind: str) -> float:
        same = [o for o in ran if o.kind == kind]
        if not same:
            return 1.0
        return (sum(o.seconds or 0.0 for o in same) + 1.0) / (sum(stages[o.name].estimate_s for o in same) + 1.0)

    left = sum(stages[n].estimate_s * scale(stages[n].kind) for n in todo)
    left += sum(max(0.0, stages[n].estimate_s * scale(stages[n].kind) - (now - started[n])) for n in running.values())
    done = sum(o.status in ("done", "cached") for o in outcomes.values())
    return f"{done} done, {len(todo) + len(running)} to go, about {_duration(left / jobs)} left"


def _duration(seconds: float) -> str:
    return f"{seconds / 60:.0f} min" if seconds >= 90 else f"{seconds:.0f} s"


__all__ = ["GraphResult", "Stage", "StageError", "StageOutcome", "code_digest", "connect_ray", "run_graph", "stage_keys"]
