"""Seeded fuzzing (issue 16): 500 random mutations of a valid submission, calibration, ingestion config and
TUM file, each through the CLI verbs that read it (validate, score, eval-traj, ingest). Every case must end
in success or in exit 2 with one line on stderr and no traceback, within a time bound, in a process whose
address space is capped (a memory blow-up fails as MemoryError, not as a stalled machine).

The mutations are byte-level (flip, truncate, duplicate or delete a line, insert bytes, non-UTF-8) and
token-level (a number, word or value replaced by an extreme or a wrong-typed one). A failing case prints its
target, seed and mutation so it can be replayed."""

from __future__ import annotations

import contextlib
import io
import multiprocessing as mp
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from .helpers import make_bench, oracle_submission, write_bag, write_calib

EXTREMES = ["1e308", "-1e308", "1e-320", "nan", "inf", "-inf", "1e20", "-1", "0", "-0", "", "abc", "0x10",
            "99999999999999999999", "1e999999", "true", "null", "[]", "{}", "[1, 2]", "*a", "&a x", "'", '"',
            "\\", "|", "<script>", "=1+1", "^^5c", "\t", "\u2028", "-9223372036854775809", "3.5e10", "1_000"]
TOKEN = re.compile(r"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?|[A-Za-z_]+")
PER_CASE_S = 20.0  # a bound no sound input comes near (the slowest valid case here takes about 1 s)
MEMORY_CAP = 3 << 30  # bytes of address space for the fuzzing process


def mutate(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    """One random mutation of ``data`` and a description of it."""
    kind = rng.integers(0, 8)
    if kind == 0 and data:
        i = int(rng.integers(0, len(data)))
        return data[:i] + bytes([data[i] ^ (1 << int(rng.integers(0, 8)))]) + data[i + 1:], f"flip byte {i}"
    if kind == 1:
        i = int(rng.integers(0, len(data) + 1))
        return data[:i], f"truncate at {i}"
    lines = data.split(b"\n")
    if kind == 2 and lines:
        i = int(rng.integers(0, len(lines)))
        return b"\n".join(lines[:i] + [lines[i]] * int(rng.integers(2, 50)) + lines[i + 1:]), f"repeat line {i}"
    if kind == 3 and lines:
        i = int(rng.integers(0, len(lines)))
        return b"\n".join(lines[:i] + lines[i + 1:]), f"delete line {i}"
    if kind == 4:
        i = int(rng.integers(0, len(data) + 1))
        junk = bytes(rng.integers(0, 256, int(rng.integers(1, 16))).astype(np.uint8))
        return data[:i] + junk + data[i:], f"insert {junk!r} at {i}"
    text = data.decode("utf-8", "replace")
    tokens = list(TOKEN.finditer(text))
    if not tokens:
        return data + b"\xff", "append 0xff"
    n = int(rng.integers(1, 4))
    out, desc = text, []
    for _ in range(n):
        tokens = list(TOKEN.finditer(out))
        if not tokens:
            break
        m = tokens[int(rng.integers(0, len(tokens)))]
        new = EXTREMES[int(rng.integers(0, len(EXTREMES)))]
        out = out[:m.start()] + new + out[m.end():]
        desc.append(f"{m.group()!r}->{new!r}")
    return out.encode("utf-8", "surrogatepass"), "replace " + ", ".join(desc)


def _run(argv: list[str]) -> tuple[int, str, float]:
    from thermalbench.cli import main

    err = io.StringIO()
    t0 = time.monotonic()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main(argv)
    return rc, err.getvalue(), time.monotonic() - t0


def _cases(root: Path) -> list[tuple[str, Path, list[list[str]]]]:
    """(target, file to mutate, the command lines that read it), on fresh copies under ``root``."""

    bench = make_bench(root / "bench")
    sub = oracle_submission(bench, root / "o")
    (root / "cfg").mkdir()
    calib = write_calib(root / "cfg")
    bag = write_bag(root / "cfg" / "d.bag", n=12)
    (root / "cfg" / "ingest.yaml").write_text(yaml.safe_dump({"time": {"gap_factor": 1.5, "lidar_tolerance_ms": 51.0},
                                                              "gnss": {"min_status": 0, "origin": [28.2, 113.0, 40.0],
                                                                       "window_s": 0.5},
                                                              "enhance": {"sigma_px": 8.0, "detail_gain": 2.5},
                                                              "write_rgb": True, "depth_gt": False}))
    gt = bench / "traj2" / "poses.tum"
    shutil.copy(gt, root / "est.tum")

    def ingest(c: Path, cfg: Path) -> list[str]:
        return ["-q", "ingest", str(bag), "--calib", str(c), "--out", str(root / "ds"), "--sequence", "s",
                "--config", str(cfg)]

    return [
        ("meta", sub / "meta.yaml", [["validate", str(sub), "--dataset", str(bench)]]),
        ("tum", sub / "trajectories" / "traj1.tum", [["score", str(sub), "--dataset", str(bench)]]),
        ("loops", sub / "loops" / "traj1.csv", [["score", str(sub), "--dataset", str(bench)]]),
        ("depth", sub / "depth" / "traj1" / "000010.npy", [["score", str(sub), "--dataset", str(bench)]]),
        ("eval-traj", root / "est.tum", [["eval-traj", str(gt), str(root / "est.tum")]]),
        ("calib", calib, [ingest(calib, root / "cfg" / "ingest.yaml")]),
        ("config", root / "cfg" / "ingest.yaml", [ingest(calib, root / "cfg" / "ingest.yaml")]),
    ]


def _fuzz(root: str, n: int, seed: int, queue: mp.Queue) -> None:
    """The fuzzing loop, in a child process with its address space capped; puts the failures on ``queue``."""
    import resource

    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP))
    rng = np.random.default_rng(seed)
    failures: list[str] = []
    outcomes = {"ok": 0, "exit 2": 0}
    try:
        cases = _cases(Path(root))
        for k in range(n):
            target, path, commands = cases[k % len(cases)]
            if target in ("calib", "config") and k % 5:  # ingest is the slow verb: a fifth of its turns
                target, path, commands = cases[k % 5]
            original = path.read_bytes()
            data, what = mutate(original, rng)
            path.write_bytes(data)
            try:
                for argv in commands:
                    try:
                        rc, err, dt = _run(argv)
                    except BaseException as exc:  # noqa: BLE001 (any escape is the finding)
                        failures.append(f"case {k} {target} ({what}): {type(exc).__name__}: {exc}"[:400])
                        continue
                    lines = err.strip().splitlines()
                    errors = [line for line in lines if line.startswith("thermalbench: error:")]
                    if rc not in (0, 2) or "Traceback" in err or (rc == 2 and len(errors) != 1):
                        failures.append(f"case {k} {target} ({what}): rc {rc}, stderr {err[-300:]!r}")
                    elif dt > PER_CASE_S:
                        failures.append(f"case {k} {target} ({what}): {dt:.1f} s")
                    else:
                        outcomes["ok" if rc == 0 else "exit 2"] += 1
            finally:
                path.write_bytes(original)
                shutil.rmtree(Path(root) / "ds", ignore_errors=True)
    except BaseException as exc:  # noqa: BLE001
        failures.append(f"the fuzzing loop itself: {type(exc).__name__}: {exc}")
    queue.put((failures, outcomes))


@pytest.mark.slow
def test_500_mutations_end_in_success_or_one_line(tmp_path):
    # spawn, not fork: a fork of a process with threads (earlier tests leave torch's and executors' threads) can
    # inherit a held lock and hang (it did in the full suite: one thread asleep on a futex)
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_fuzz, args=(str(tmp_path), 500, 16, queue))
    proc.start()
    failures, outcomes = queue.get(timeout=3000)
    proc.join(60)
    assert not failures, "\n".join(failures[:20])
    # the mutations reach both ends: valid inputs still pass, broken ones are refused
    assert outcomes["ok"] > 20 and outcomes["exit 2"] > 200, outcomes
