"""The stage graph of ``thermalbench reproduce``: keys, caching, failures, kill -9 and resume, Ray (toy stages from
tests/_reproduce_toy.py; the real graph on the tiny preset is tests/test_reproduce.py)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from thermalbench.errors import ConfigError
from thermalbench.reproduce.graph import Stage, run_graph, stage_keys

from .helpers import TOY, toy_graph

REPO = Path(__file__).resolve().parents[1]




def calls_of(calls: Path) -> list[str]:
    return calls.read_text().split() if calls.exists() else []


def test_keys_follow_params_code_and_inputs(tmp_path: Path) -> None:
    g = toy_graph(tmp_path / "calls")
    k = stage_keys(g, "code1")
    assert len(set(k.values())) == 4
    assert stage_keys(g, "code2")["a"] != k["a"]  # another code version: every stage is new
    g2 = toy_graph(tmp_path / "calls", b={"value": 3})
    k2 = stage_keys(g2, "code1")
    assert k2["a"] == k["a"] and k2["c"] == k["c"]  # untouched stages keep their keys
    assert k2["b"] != k["b"] and k2["d"] != k["d"]  # a changed stage and what reads it get new ones


def test_malformed_graphs_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="stage a appears twice"):
        stage_keys([Stage("a", TOY + "write"), Stage("a", TOY + "write")], "c")
    with pytest.raises(ConfigError, match="stage a reads zz, which is not in the graph"):
        stage_keys([Stage("a", TOY + "write", deps=("zz",))], "c")
    with pytest.raises(ConfigError, match="cycle: a -> b -> a"):
        stage_keys([Stage("a", TOY + "write", deps=("b",)), Stage("b", TOY + "write", deps=("a",))], "c")
    with pytest.raises(ConfigError, match="no slashes"):
        Stage("../x", TOY + "write")
    with pytest.raises(ConfigError, match="--jobs must be >= 1"):
        run_graph([], tmp_path, jobs=0)


def test_a_rerun_skips_what_is_done(tmp_path: Path) -> None:
    calls = tmp_path / "calls"
    first = run_graph(toy_graph(calls), tmp_path / "store", jobs=2, code="c")
    assert {o.status for o in first.outcomes.values()} == {"done"}
    assert first.outcomes["d"].result["value"] == 15
    assert sorted(calls_of(calls)) == ["a", "b", "c", "d"]
    again = run_graph(toy_graph(calls), tmp_path / "store", jobs=2, code="c")
    assert {o.status for o in again.outcomes.values()} == {"cached"}
    assert len(calls_of(calls)) == 4  # nothing ran again
    changed = run_graph(toy_graph(calls, c={"value": 5}), tmp_path / "store", jobs=1, code="c")
    assert {n: o.status for n, o in changed.outcomes.items()} == {"a": "cached", "b": "cached", "c": "done", "d": "done"}
    assert changed.outcomes["d"].result["value"] == 16
    doc = json.loads((changed.outcomes["d"].path / "stage.json").read_text())
    assert doc["params"]["value"] == 8 and doc["seconds"] >= 0 and doc["inputs"].keys() == {"b", "c"}


def test_a_running_stage_is_reported_with_its_own_progress_line_at_every_heartbeat(tmp_path: Path) -> None:
    """No stretch without a line: while a stage runs in its worker, the driver prints its elapsed time and the latest
    line of its own progress (a training's step and loss) every ``heartbeat_s``; the file that carried it is gone
    once the stage is done."""
    lines: list[str] = []
    t0 = time.perf_counter()
    out = run_graph([Stage("t", TOY + "report", {"sleep_s": 2.5}, kind="train")], tmp_path / "store", jobs=1,
                    code="c", progress=lambda line: lines.append(f"{time.perf_counter() - t0:.2f} {line}"),
                    heartbeat_s=0.4)
    assert out.outcomes["t"].status == "done"
    beats = [ln for ln in lines if "...  t " in ln]
    assert len(beats) >= 3, lines
    assert any(": toy work: step 1/4 (25%), loss 0.5" in ln for ln in beats), beats
    stamps = [float(ln.split()[0]) for ln in lines]
    assert max(b - a for a, b in zip(stamps, stamps[1:])) < 0.4 + 1.5, lines  # the heartbeat, plus slack for a loaded machine
    assert not list((tmp_path / "store").glob(".progress-*"))


def test_a_failed_stage_skips_its_readers_and_the_others_go_on(tmp_path: Path) -> None:
    calls = tmp_path / "calls"
    g = toy_graph(calls, b={"fail": True})
    g.append(Stage("e", TOY + "write", {"name": "e", "value": 16, "calls": str(calls)}, soft_deps=("b", "c")))
    g.append(Stage("f", TOY + "crash", deps=("a",)))
    res = run_graph(g, tmp_path / "store", jobs=2, code="c")
    st = {n: o.status for n, o in res.outcomes.items()}
    assert st == {"a": "done", "b": "failed", "c": "done", "d": "skipped", "e": "done", "f": "failed"}
    assert res.outcomes["b"].error == "b: asked to fail (b)"
    assert res.outcomes["d"].error == "needs b"
    assert res.outcomes["f"].error.startswith("f: ZeroDivisionError: integer division or modulo by zero")
    assert res.outcomes["e"].result == {"value": 20, "inputs": ["c"], "pid": res.outcomes["e"].result["pid"]}
    assert "b failed: b: asked to fail (b)" in res.summary()
    assert not list((tmp_path / "store").glob(".tmp-*"))  # a failed stage leaves nothing behind
    # once b succeeds, e is made again with both inputs (its folder is keyed by what it went without)
    fixed = run_graph(toy_graph(calls) + [g[4]], tmp_path / "store", jobs=1, code="c")
    assert fixed.outcomes["e"].status == "done" and fixed.outcomes["e"].result["value"] == 23


_KILL_SCRIPT = """
import sys
from pathlib import Path
sys.path.insert(0, {repo!r})
from tests.helpers import toy_graph
from thermalbench.reproduce.graph import run_graph
if __name__ == "__main__":  # the workers are spawned: they import this file again
    calls = Path(sys.argv[1])
    run_graph(toy_graph(calls, **{{k: {{"sleep_s": float(sys.argv[3])}} for k in sys.argv[4:]}}), Path(sys.argv[2]),
              jobs=2, code="c")
"""


def _run_toy(tmp_path: Path, sleep_s: float, slow: list[str]) -> subprocess.Popen:
    script = tmp_path / "run.py"
    script.write_text(_KILL_SCRIPT.format(repo=str(REPO)))
    return subprocess.Popen([sys.executable, str(script), str(tmp_path / "calls"), str(tmp_path / "store"), str(sleep_s),
                             *slow], start_new_session=True)


@pytest.mark.slow
def test_kill_9_mid_stage_then_rerun_continues(tmp_path: Path) -> None:
    proc = _run_toy(tmp_path, 60.0, ["b"])
    deadline = time.time() + 60
    while not (tmp_path / "started.b").exists():
        assert time.time() < deadline and proc.poll() is None, "stage b never started"
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)  # the driver and its workers
    proc.wait()
    store = tmp_path / "store"
    assert [p.name.split("-")[0] for p in store.iterdir() if not p.name.startswith(".")].count("a") == 1
    assert list(store.glob(".tmp-b-*"))  # b's half-made folder
    res = run_graph(toy_graph(tmp_path / "calls"), store, jobs=1, code="c")
    st = {n: o.status for n, o in res.outcomes.items()}
    assert st["a"] == "cached" and st["b"] == "done" and st["d"] == "done"
    assert res.outcomes["d"].result["value"] == 15
    assert calls_of(tmp_path / "calls").count("a") == 1  # the finished stage was not redone
    assert not list(store.glob(".tmp-*"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.slow
def test_ray_gives_the_local_results(tmp_path: Path, ray_cluster: str) -> None:
    local = run_graph(toy_graph(tmp_path / "calls"), tmp_path / "local", jobs=1, code="c")
    remote = run_graph(toy_graph(tmp_path / "calls"), tmp_path / "ray", ray_address=ray_cluster, code="c")
    assert {n: o.status for n, o in remote.outcomes.items()} == {n: "done" for n in "abcd"}
    assert {n: o.result["value"] for n, o in remote.outcomes.items()} == \
        {n: o.result["value"] for n, o in local.outcomes.items()}
    assert {o.path.name for o in remote.outcomes.values()} == {o.path.name for o in local.outcomes.values()}
    failing = run_graph(toy_graph(tmp_path / "calls_f", c={"fail": True}), tmp_path / "ray_f", ray_address=ray_cluster,
                        code="c")
    assert failing.outcomes["c"].status == "failed" and "asked to fail (c)" in failing.outcomes["c"].error
    assert failing.outcomes["d"].status == "skipped" and failing.outcomes["b"].status == "done"


def test_a_ray_address_that_does_not_answer(tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="the ray extra is not installed")
    store = tmp_path / "store"
    run_graph(toy_graph(tmp_path / "calls")[:1], store, code="c")
    before = sorted(p.name for p in store.iterdir())
    port = _free_port()  # nothing listens there
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=f"--ray 127.0.0.1:{port}: no Ray cluster answers there"):
        run_graph(toy_graph(tmp_path / "calls"), store, ray_address=f"127.0.0.1:{port}", code="c")
    assert time.perf_counter() - t0 < 30
    with pytest.raises(ConfigError, match="expected auto or HOST:PORT"):
        run_graph(toy_graph(tmp_path / "calls"), store, ray_address="nowhere", code="c")
    assert sorted(p.name for p in store.iterdir()) == before  # the cache is untouched
    shutil.rmtree(store)


def test_every_preset_makes_a_graph_of_the_paper_protocol() -> None:
    from thermalbench.reproduce.benchmark import PRESETS, TEST_TRAJECTORIES, build_graph, get_preset

    for name, preset in PRESETS.items():
        stages = build_graph("synthetic-ltd", preset, None, None)
        by = {s.name: s for s in stages}
        stage_keys(stages, "c")  # well formed: no cycle, no unknown input
        trajectories = [s for s in by if s.startswith("synth.Trajectory")]
        assert len(trajectories) == len(preset.trajectories), name
        for seq in preset.trajectories:
            synth = by[f"synth.{seq}"].params["synth"]
            assert synth["turns"] == "blocks" and synth["blocks"] == TEST_TRAJECTORIES[seq], name
            assert by[f"ingest.{seq}"].params["expected_events"] == TEST_TRAJECTORIES[seq]
        for seq in by:  # the LiDAR-GNSS fusion only where the drive has a LiDAR (the depth sequences)
            if seq.startswith("ingest."):
                lidar = by["synth." + seq.split(".", 1)[1]].params["synth"].get("lidar", True)
                assert by[seq].params["fusion"] == (preset.fusion if lidar else "gnss"), (name, seq)
        scores = [s for s in by if s.startswith("score.")]
        assert set(by["tables"].soft_deps) >= set(scores) and not by["tables"].deps
        assert all(by[s].gpu for s in by if s.startswith("train."))
    paper = {s.name: s for s in build_graph("synthetic-ltd", get_preset("paper"), None, None)}
    assert paper["synth.Trajectory2"].params["synth"]["duration_s"] == 647.3  # the paper's 6,473 frames
    assert sum(1 for s in paper if s.startswith("synth.train_")) == 11  # its 11 training road sections
    demo = {s.name for s in build_graph("synthetic-ltd", get_preset("demo"), None, None)}
    assert {s.split(".")[1] for s in demo if s.startswith("run.")} == set(get_preset("demo").methods or ())
    only = {s.name for s in build_graph("synthetic-ltd", get_preset("tiny"), ["constant-velocity"], None)}
    assert not any(s.startswith(("train.", "calibrate", "vocabulary")) for s in only)  # only what the run needs
    with pytest.raises(ConfigError, match="unknown preset 'huge'; presets: tiny, demo, cpu-small, paper"):
        get_preset("huge")


def test_a_converted_dataset_brings_its_own_split(tmp_path: Path) -> None:
    from thermalbench.dataset import write_dataset_json
    from thermalbench.errors import DatasetError
    from thermalbench.reproduce.benchmark import build_graph, get_preset

    root = tmp_path / "ds"
    for seq in ("a", "b", "c", "d"):
        (root / seq).mkdir(parents=True)
        (root / seq / "manifest.json").write_text(f'{{"sequence": "{seq}"}}')
    (root / "d" / "depth").mkdir()  # a test drive with LiDAR depth: the depth sequence
    write_dataset_json(root, ["a", "b", "c", "d"], {"train": ["a"], "val": ["b"], "test": ["c", "d"]})
    stages = {s.name: s for s in build_graph(str(root), get_preset("tiny"), ["darkslam", "classical-vo"], None)}
    stage_keys(list(stages.values()), "c")
    assert not any(n.startswith(("synth.", "ingest.")) for n in stages)
    assert stages["calibrate"].params["sequences"] == ["b"]
    assert {n for n in stages if n.startswith("run.")} == {"run.darkslam.c", "run.darkslam.d", "run.classical-vo.c"}
    assert stages["run.darkslam.d"].params["depth_every"] == 5 and stages["run.darkslam.c"].params["depth_every"] == 0
    assert stages["tables"].params["trajectories"] == ["c"] and stages["tables"].params["depth_sequences"] == ["d"]
    before = stages["dataset"].params["digest"]
    (root / "c" / "manifest.json").write_text('{"sequence": "c", "changed": true}')  # another conversion: new keys
    assert {s.name: s for s in build_graph(str(root), get_preset("tiny"), ["classical-vo"], None)}[
        "dataset"].params["digest"] != before
    write_dataset_json(root, ["a", "b"], {"train": ["a"], "val": ["b"]})
    with pytest.raises(DatasetError, match="dataset.json has no test split; reproduce scores the test split"):
        build_graph(str(root), get_preset("tiny"), None, None)
    with pytest.raises(ConfigError, match="unknown benchmark 'nowhere'"):
        build_graph("nowhere", get_preset("tiny"), None, None)


def test_a_stage_is_keyed_by_the_code_it_can_run() -> None:
    from thermalbench.reproduce.codeversion import modules_of, stage_code_digest

    fn = "thermalbench.reproduce.stages:"
    assert stage_code_digest(fn + "synth_drive") == stage_code_digest(fn + "synth_drive")
    assert len({stage_code_digest(fn + f) for f in ("synth_drive", "ingest_drive", "train", "score", "tables")}) == 5
    synth = modules_of(fn + "synth_drive")
    assert "thermalbench.synth.route" in synth and "thermalbench.synth.render" in synth
    # an edit to the leaderboard or to a method does not make the drives again; it makes the tables again
    assert "thermalbench.harness.leaderboard" not in synth and not any(m.startswith("baselines") for m in synth)
    assert "thermalbench.harness.leaderboard" in modules_of(fn + "tables")
    train = modules_of(fn + "train")
    assert "baselines.darkslam.train" in train and "baselines.orbslam3" in train  # the registry imports by name
    assert "thermalbench.synth.route" not in train
    assert modules_of(TOY + "write") == [] and len(stage_code_digest(TOY + "write")) == 64  # a test's: its file


def test_the_summary_names_the_failures_and_counts_what_they_skipped(tmp_path: Path) -> None:
    calls = tmp_path / "calls"
    g = toy_graph(calls, a={"fail": True})
    res = run_graph(g, tmp_path / "store", jobs=1, code="c")
    text = res.summary()
    assert "4 stages in" in text and "1 done, 1 failed, 2 skipped" in text
    assert "  a failed: a: asked to fail (a)" in text
    assert "  2 skipped because they need a stage that failed: b, d (summary.json lists them all)" in text


def test_the_time_left_scales_each_kind_only_by_its_own_stages():
    # a synthesis that took 5x its estimate says nothing about the trainings still to run: they keep theirs (the
    # first ETA of a cpu-small run once read 518 min when every kind was scaled by the first stages' ratio)
    from thermalbench.reproduce.graph import StageOutcome, _eta

    stages = {s.name: s for s in [Stage("synth.a", "m:f", kind="synthesise", estimate_s=10.0),
                                  Stage("synth.b", "m:f", kind="synthesise", estimate_s=10.0),
                                  Stage("train.x", "m:f", kind="train", estimate_s=600.0)]}
    outcomes = {"synth.a": StageOutcome("synth.a", "synthesise", "k", "done", seconds=49.0)}
    line = _eta(stages, outcomes, ["synth.b", "train.x"], {}, {}, jobs=1)
    # synth.b at the ratio of its kind, (49 + 1) / (10 + 1) = 4.5x: 45 s; train.x at its own 600 s
    assert line == "1 done, 2 to go, about 11 min left"


def test_a_progress_line_that_cannot_be_written_is_said_once_and_the_stage_goes_on(tmp_path: Path, caplog) -> None:
    import logging

    from thermalbench.reproduce.graph import _ProgressFile

    (tmp_path / "a-file").write_text("")  # the store is a file: no folder can be made there
    handler = _ProgressFile(tmp_path / "a-file" / ".progress-t")
    record = logging.LogRecord("thermalbench.progress", logging.INFO, __file__, 1, "step 1/4", None, None)
    with caplog.at_level(logging.WARNING, logger="thermalbench.reproduce.graph"):
        handler.emit(record)
        handler.emit(record)
    said = [r.getMessage() for r in caplog.records if "cannot keep the progress line" in r.getMessage()]
    assert len(said) == 1 and ".progress-t" in said[0]


_TERM_SCRIPT = """
import signal
import sys
from pathlib import Path
sys.path.insert(0, {repo!r})
from tests.helpers import toy_graph
from thermalbench.reproduce.graph import run_graph


def stop(signum, frame):  # as the CLI does: the signal unwinds the driver like an exception
    raise SystemExit(128 + signum)


if __name__ == "__main__":  # the workers are spawned: they import this file again
    signal.signal(signal.SIGTERM, stop)
    calls = Path(sys.argv[1])
    run_graph(toy_graph(calls, b={{"sleep_s": 120.0}}), Path(sys.argv[2]), jobs=1, code="c")
"""


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_the_driver_and_its_running_stage_within_5_s_and_a_rerun_reuses_the_finished(tmp_path, signum):
    script = tmp_path / "run.py"
    script.write_text(_TERM_SCRIPT.format(repo=str(REPO)))
    proc = subprocess.Popen([sys.executable, str(script), str(tmp_path / "calls"), str(tmp_path / "store")],
                            start_new_session=True)
    try:
        deadline = time.time() + 90
        while not (tmp_path / "started.b").exists():
            assert time.time() < deadline and proc.poll() is None, "stage b never started"
            time.sleep(0.05)
        worker = int((tmp_path / "started.b").read_text())
        t0 = time.perf_counter()
        os.kill(proc.pid, signum)  # the driver alone, as a scheduler's stop or a kill does
        proc.wait(30)
        took = time.perf_counter() - t0
        gone = False
        while time.perf_counter() - t0 < 5.0 and not gone:
            try:
                os.kill(worker, 0)
                time.sleep(0.05)
            except ProcessLookupError:
                gone = True
        assert took < 5.0 and gone, (took, gone)
        print(f"signal {int(signum)}: the driver exited in {took:.2f} s, its worker gone in "
              f"{time.perf_counter() - t0:.2f} s")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    res = run_graph(toy_graph(tmp_path / "calls"), tmp_path / "store", jobs=1, code="c")
    assert {n: o.status for n, o in res.outcomes.items()} == {"a": "cached", "b": "done", "c": "done", "d": "done"} \
        or res.outcomes["a"].status == "cached"
    assert res.outcomes["d"].result["value"] == 15 and calls_of(tmp_path / "calls").count("a") == 1
    assert not list((tmp_path / "store").glob(".tmp-*"))
