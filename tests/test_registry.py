"""The method interface: every registered method is made from its default config, the CLI lists them and
runs any of them without naming one, a toy method defined here runs through the CLI, and an option a
method does not take is refused by name."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import yaml

from baselines import registry
from baselines.method import Method, Preset, resolve
from thermalbench.cli import main
from thermalbench.errors import ConfigError, SubmissionError
from thermalbench.harness.writer import SubmissionWriter

CLI = Path(__file__).resolve().parents[1] / "thermalbench" / "cli"


@pytest.mark.parametrize("name", registry.names())
def test_every_registered_method_is_made_from_its_default_config(name):
    cls = registry.get(name)
    for presets, config_type in ((cls.presets, cls.Config), (cls.train_presets, cls.TrainConfig)):
        for preset in presets:
            assert isinstance(resolve(config_type, presets, preset, {}, name), config_type)
    method = cls(resolve(cls.Config, cls.presets, None, {}, name))
    assert method.tasks and method.inputs <= {"thermal", "rgb", "lidar", "gnss", "external_data"}


def test_no_method_is_named_in_the_cli_code():
    for f in CLI.glob("*.py"):
        text = f.read_text()
        assert '"darkslam"' not in text and '"loopnet"' not in text, f


def test_methods_lists_every_method_with_its_presets_and_paper_rows(capsys):
    assert main(["methods", "--json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)["methods"]}
    assert list(rows) == registry.names()
    dark = rows["darkslam"]
    assert dark["trainable"] and dark["resumable"] and dark["inputs"] == ["thermal"]
    # SC-SfM-Learner and the paper's two ablations: registered, each a preset of DarkSLAM's one TrainConfig
    for name, row in (("sc-sfmlearner", "SC-SfM-Learner"), ("darkslam-no-eca", "DarkSLAM without ECA"),
                      ("darkslam-no-ska", "DarkSLAM without SKA")):
        assert {p["name"]: p["paper_row"] for p in rows[name]["train_presets"]}["paper"] == row
        assert rows[name]["train_keys"] == dark["train_keys"]
    assert rows["sc-sfmlearner"]["tasks"] == ["depth", "trajectory"]  # no loop closure
    assert rows["constant-velocity"]["tasks"] == ["trajectory"] and not rows["constant-velocity"]["trainable"]
    assert main(["methods"]) == 0
    assert "sc-sfmlearner: SC-SfM-Learner" in capsys.readouterr().out


def test_the_ablation_presets_differ_from_darkslams_only_where_they_say():
    dark = registry.get("darkslam").train_presets
    for method, scale, changed in (
            ("darkslam-no-eca", "paper", {"name", "eca"}), ("darkslam-no-ska", "paper", {"name", "ska"}),
            ("darkslam-no-eca", "cpu-small", {"name", "eca"}), ("darkslam-no-ska", "cpu-small", {"name", "ska"}),
            ("sc-sfmlearner", "paper", {"name", "eca", "ska", "lr", "epochs", "pose_order"}),
            # cpu-small asks PoseNet in time order as DarkSLAM does (2026-12-17: both orders left it order-blind)
            ("sc-sfmlearner", "cpu-small", {"name", "eca", "ska"})):
        base = dataclasses.asdict(dark[scale].config)
        other = dataclasses.asdict(registry.get(method).train_presets[scale].config)
        assert {k for k in base if base[k] != other[k]} == changed, (method, scale)


@dataclass(frozen=True)
class ToyConfig:
    speed: float = 2.0
    weights: str | None = None


class Toy(Method):
    """Goes along x at ``speed`` metres per frame and, with weights, says every 20th frame closes a loop."""

    name = "toy"
    display_name = "Toy"
    summary = "a method defined in a test"
    inputs = frozenset({"gnss"})
    tasks = frozenset({"trajectory", "loops"})
    Config = ToyConfig
    presets = {"default": Preset(ToyConfig()), "slow": Preset(ToyConfig(speed=0.5), "Toy (paper)")}

    def run(self, sequence, writer):
        poses = np.broadcast_to(np.eye(4), (len(sequence), 4, 4)).copy()
        poses[:, 0, 3] = self.config.speed * np.arange(len(sequence))
        writer.trajectory(sequence.stamps_ns, poses)
        if self.config.weights:
            writer.loops([(i, i - 20, 0.5) for i in range(20, len(sequence), 20)])


@pytest.fixture
def toy():
    registry.register(Toy)
    yield Toy
    registry.unregister("toy")


def test_a_toy_method_runs_through_the_cli_into_a_submission_the_harness_scores(toy, tiny_dataset, tmp_path, capsys):
    ds, seq = tiny_dataset
    assert "toy" in registry.names()
    sub = tmp_path / "sub"
    assert main(["run", "toy", "--dataset", str(ds), "--sequence", seq, "--out", str(sub), "--preset", "slow",
                 "--set", "speed=3", "--weights", "w"]) == 0
    assert "toy on" in capsys.readouterr().out
    meta = yaml.safe_load((sub / "meta.yaml").read_text())
    assert meta["method"] == "Toy" and meta["inputs"]["gnss"] and not meta["inputs"]["thermal"]
    assert meta["efficiency_measured"] and meta["fps"] > 0
    run = json.loads((sub / "run.json").read_text())
    assert run["config"] == {"speed": 3.0, "weights": "w"} and run["preset"] == "slow"
    assert main(["score", str(sub), "--dataset", str(ds), "--json", str(tmp_path / "r.json")]) == 0
    assert set(json.loads((tmp_path / "r.json").read_text())["submission"]["tasks"]) == {"trajectory", "loops"}
    # every sequence of a split into one submission
    assert main(["run", "toy", "--dataset", str(ds), "--split", "nope", "--out", str(tmp_path / "s2")]) == 2
    assert "no split 'nope'" in capsys.readouterr().err


def test_bad_method_names_and_options_are_one_line_errors(toy, capsys):
    cases = [
        (["run", "orb-slam-9", "--dataset", "d", "--sequence", "s", "--out", "o"],
         f"unknown method 'orb-slam-9'; methods: {', '.join(registry.names())}"),
        (["run", "constant-velocity", "--dataset", "d", "--sequence", "s", "--out", "o", "--weights", "w"],
         "constant-velocity takes no --weights; its options: --preset default, --config/--set keys step_m"),
        (["run", "toy", "--dataset", "d", "--sequence", "s", "--out", "o", "--device", "cuda"],
         "toy takes no --device"),
        (["run", "toy", "--dataset", "d", "--sequence", "s", "--out", "o", "--set", "speed=fast"],
         "toy: speed must be a float, got 'fast'"),
        (["run", "toy", "--dataset", "d", "--sequence", "s", "--out", "o", "--set", "speed"], "expected KEY=VALUE"),
        (["run", "toy", "--dataset", "d", "--sequence", "s", "--out", "o", "--preset", "fast"],
         "toy: unknown preset 'fast'; presets: default, slow"),
        (["train", "toy", "--dataset", "d", "--out", "o"],
         "toy is not trainable; trainable: " + ", ".join(n for n in registry.names() if registry.get(n).trainable())),
        (["calibrate-loops", "constant-velocity", "--dataset", "d", "--sequence", "s", "--weights", "w"],
         "constant-velocity takes no --weights"),
    ]
    for argv, msg in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert msg in err and err.count("\n") == 1, (argv, err)


def test_the_writer_refuses_undeclared_tasks_and_leaves_nothing_behind(tmp_path):
    with pytest.raises(SubmissionError, match="declared the tasks trajectory, not depth"):
        with SubmissionWriter(tmp_path / "sub", {"trajectory"}) as w:
            w.sequence("s", 10).depth(0, np.ones((4, 4), np.float32))
    assert list(tmp_path.iterdir()) == []
    with SubmissionWriter(tmp_path / "sub", {"trajectory", "loops"}) as w:
        s = w.sequence("s", 10)
        with pytest.raises(SubmissionError, match=r"loop detection \(3, 5, 0.9\) needs 0 <= match < query < 10"):
            s.loops([(3, 5, 0.9)])
        with pytest.raises(SubmissionError, match="11 poses for 10 frames"):
            s.trajectory(np.arange(11), np.tile(np.eye(4), (11, 1, 1)))
        with pytest.raises(SubmissionError, match="written already"):
            w.sequence("s", 10)
        with pytest.raises(SubmissionError, match="the method wrote nothing"):
            w.commit(None, {})  # type: ignore[arg-type]
    assert list(tmp_path.iterdir()) == []  # not committed: removed
    with pytest.raises(SubmissionError, match="unknown task"):
        SubmissionWriter(tmp_path / "x", {"poses"})
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "f").write_text("x")
    with pytest.raises(SubmissionError, match="exists and is not empty"):
        SubmissionWriter(tmp_path / "full", {"trajectory"})


def test_resolve_checks_every_key():
    presets = {"default": Preset(ToyConfig())}
    assert resolve(ToyConfig, presets, None, {"speed": 1}, "toy").speed == 1.0
    with pytest.raises(ConfigError, match="toy: unknown keys sped; its keys: speed, weights"):
        resolve(ToyConfig, presets, None, {"sped": 1}, "toy")
    with pytest.raises(ConfigError, match="method name 'toy' is taken"):
        registry.register(Toy)
        registry.register(type("Toy2", (Toy,), {}))
    registry.unregister("toy")
    with pytest.raises(ConfigError, match="does not declare display_name"):
        registry.register(type("Bad", (Method,), {"name": "bad", "run": lambda *a: None}))


def test_a_run_differing_from_its_paper_row_in_loop_closure_is_its_own_leaderboard_row():
    # the computed rows of darkslam's odometry and slam runs both read "DarkSLAM 0.1.0" before (2026-12-16)
    names = {}
    for method, preset in (("darkslam", "slam"), ("darkslam", "odometry"), ("darkslam-no-eca", "odometry"),
                           ("darkslam-no-eca", "slam"), ("sc-sfmlearner", "odometry")):
        cls = registry.get(method)
        names[method, preset] = cls(resolve(cls.Config, cls.presets, preset, {}, method)).run_display_name()
    assert names == {("darkslam", "slam"): "DarkSLAM", ("darkslam", "odometry"): "DarkSLAM (odometry only)",
                     ("darkslam-no-eca", "odometry"): "DarkSLAM without ECA",
                     ("darkslam-no-eca", "slam"): "DarkSLAM without ECA, with loop closure",
                     ("sc-sfmlearner", "odometry"): "SC-SfM-Learner"}
