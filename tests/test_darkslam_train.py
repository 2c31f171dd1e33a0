"""DarkSLAM training: runs on a dataset sequence, writes its run folder, resumes, and rejects bad input."""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from .helpers import fast_ingest

torch = pytest.importorskip("torch", reason="torch (the 'learn' extra) is needed for training")

from baselines.darkslam.config import PRESETS  # noqa: E402
from thermalbench.cli import main  # noqa: E402
from thermalbench.errors import ConfigError  # noqa: E402
from thermalbench.ingest import ingest  # noqa: E402
from thermalbench.synth import SynthConfig, synthesize  # noqa: E402

SMALL = {"height": 64, "width": 96, "batch": 1, "sources": [1], "depth_encoder": "resnet18", "val_every": 3,
         "checkpoint_every": 2, "val_frames": 2}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    src = tmp_path_factory.mktemp("train_src")
    synthesize(src, SynthConfig(duration_s=5.0, width=128, height=96, seed=4))
    ds = tmp_path_factory.mktemp("train_ds")
    ingest([src / "recording.bag"], src / "calib.yaml", ds, "s", fast_ingest(write_rgb=False))
    return ds


def meta_frames(ds):
    from thermalbench.dataset import Dataset

    return len(Dataset(ds).sequence("s"))


@pytest.mark.slow  # trains a network (the fast twin: test_train_loopnet_writes_weights_that_run_darkslam_takes, 3 steps)
def test_train_writes_config_checkpoint_and_log_and_resumes(tiny, tmp_path, capsys, monkeypatch):
    cfg = tmp_path / "small.yaml"
    cfg.write_text(yaml.safe_dump(SMALL))
    run = tmp_path / "run"
    assert main(["train", "darkslam", "--dataset", str(tiny), "--out", str(run), "--max-steps", "3", "--config", str(cfg)]) == 0
    printed = capsys.readouterr()
    assert "trained 3 steps" in printed.out
    # the progress line: the last step always, with its losses, rate and the time it took
    assert re.search(r"^train darkslam: step 3/3 \(100%\), loss [0-9.]+, photo [0-9.]+, val abs rel [0-9.]+, "
                     r"[0-9.]+ steps/s, done in \d+s$", printed.err, re.M), printed.err
    conf = json.loads((run / "config.json").read_text())
    assert conf["preset"] == "cpu-small" and conf["config"]["depth_encoder"] == "resnet18" and conf["config"]["eca"]
    state = torch.load(run / "checkpoint.pt", weights_only=False)
    assert state["step"] == 3 and "posenet" in state and "depthnet" in state
    rows = list(csv.DictReader(open(run / "log.csv")))
    assert [int(r["step"]) for r in rows] == [1, 2, 3] and all(math.isfinite(float(r["loss"])) for r in rows)
    assert float(rows[-1]["val_abs_rel"]) > 0  # validated with thermalbench.metrics on frames with LiDAR depth
    assert list((run / "tensorboard").glob("events.out.tfevents.*"))  # TensorBoard beside the CSV
    assert conf["thermalbench"] and state["frame_size"] == [128, 96]
    # resume continues the same run
    assert main(["train", "darkslam", "--dataset", str(tiny), "--out", str(run), "--max-steps", "5", "--config", str(cfg),
                 "--resume"]) == 0
    assert torch.load(run / "checkpoint.pt", weights_only=False)["step"] == 5
    assert "train darkslam: step 5/5 (100%)" in capsys.readouterr().err
    # under torchrun only rank 0 reports: another rank prints neither progress nor its summary
    monkeypatch.setenv("RANK", "1")
    assert main(["train", "darkslam", "--dataset", str(tiny), "--out", str(run), "--max-steps", "6", "--config", str(cfg),
                 "--resume"]) == 0
    printed = capsys.readouterr()
    assert "trained" not in printed.out and "train darkslam" not in printed.err
    assert [int(r["step"]) for r in csv.DictReader(open(run / "log.csv"))] == [1, 2, 3, 4, 5]


def test_train_errors(tiny, tmp_path, capsys):
    cfg = tmp_path / "small.yaml"
    cfg.write_text(yaml.safe_dump(SMALL))
    run = tmp_path / "run"
    assert main(["train", "darkslam", "--dataset", str(tiny), "--out", str(run), "--max-steps", "1", "--config", str(cfg)]) == 0
    capsys.readouterr()
    cases = [
        (["--out", str(run), "--config", str(cfg)], "holds a run already; pass --resume"),
        (["--out", str(tmp_path / "b"), "--preset", "huge"], "unknown preset 'huge'; presets: cpu-small, paper"),
    ]
    bad = tmp_path / "bad.yaml"
    bad.write_text("heigth: 64\n")
    cases.append((["--out", str(tmp_path / "c"), "--config", str(bad)], "unknown keys heigth"))
    odd = tmp_path / "odd.yaml"
    odd.write_text("height: 50\n")
    cases.append((["--out", str(tmp_path / "d"), "--config", str(odd)], "multiples of 32"))
    flat = tmp_path / "flat.yaml"
    flat.write_text("input_std: 0\n")
    cases.append((["--out", str(tmp_path / "f"), "--config", str(flat)], "input_std must be positive, got 0"))
    for extra, msg in cases:
        assert main(["train", "darkslam", "--dataset", str(tiny), "--max-steps", "1", *extra]) == 2
        assert msg in capsys.readouterr().err
    assert main(["train", "orbslam", "--dataset", str(tiny), "--out", str(tmp_path / "e")]) == 2
    assert "unknown method 'orbslam'; methods: darkslam, darkslam-no-eca" in capsys.readouterr().err
    assert main(["train", "constant-velocity", "--dataset", str(tiny), "--out", str(tmp_path / "e")]) == 2
    from baselines import registry

    trainable = ", ".join(n for n in registry.names() if registry.get(n).trainable())
    assert trainable.startswith("darkslam, darkslam-no-eca, darkslam-no-ska, sc-sfmlearner, shin2022, loopnet")
    assert f"constant-velocity is not trainable; trainable: {trainable}" in capsys.readouterr().err
    assert main(["train", "loopnet", "--dataset", str(tiny), "--out", str(tmp_path / "e"), "--resume"]) == 2
    assert "loopnet does not resume an interrupted training (--resume)" in capsys.readouterr().err


def test_train_loopnet_writes_weights_that_run_darkslam_takes(tiny, tmp_path, capsys):
    cfg = tmp_path / "loop.yaml"
    cfg.write_text(yaml.safe_dump({"height": 64, "width": 96, "batch": 4, "steps": 3}))
    run = tmp_path / "loop"
    assert main(["train", "loopnet", "--dataset", str(tiny), "--out", str(run), "--config", str(cfg)]) == 0
    assert "trained LoopNet 3 steps" in capsys.readouterr().out
    from baselines.darkslam.run import load_loopnet

    _, spec = load_loopnet(run / "loopnet.pt", "cpu")  # loads: the keys match, and it says what it takes
    assert (spec.width, spec.height, spec.mean, spec.std, spec.undistort) == (96, 64, 0.0, 1.0, True)
    rows = list(csv.DictReader(open(run / "log.csv")))
    assert len(rows) == 3 and all(math.isfinite(float(r["loss"])) for r in rows)
    assert main(["train", "loopnet", "--dataset", str(tiny), "--out", str(run), "--config", str(cfg)]) == 2
    assert "holds a LoopNet run already" in capsys.readouterr().err


@pytest.mark.slow  # trains a network (the fast twin: test_train_loopnet_writes_weights_that_run_darkslam_takes, 3 steps)
def test_run_writes_a_submission_that_validates_and_scores(tiny, tmp_path, capsys):
    cfg = tmp_path / "small.yaml"
    cfg.write_text(yaml.safe_dump(SMALL))
    run = tmp_path / "run"
    assert main(["train", "darkslam", "--dataset", str(tiny), "--out", str(run), "--max-steps", "2", "--config", str(cfg)]) == 0
    from baselines.darkslam.models import LoopNet

    torch.manual_seed(0)
    torch.save(LoopNet(1).state_dict(), tmp_path / "loopnet.pt")
    sub = tmp_path / "sub"
    assert main(["run", "darkslam", "--dataset", str(tiny), "--sequence", "s", "--weights", str(run),
                 "--set", f"loop_weights={tmp_path / 'loopnet.pt'}", "--set", "depth_every=10",
                 "--set", f"map={tmp_path / 'map'}", "--out", str(sub)]) == 0
    out = capsys.readouterr().out
    assert "darkslam on s (" in out and "depth, loops, trajectory" in out and "frames/s" in out
    meta = yaml.safe_load((sub / "meta.yaml").read_text())
    assert meta["efficiency_measured"] and meta["fps"] > 0 and meta["memory_mb"] > 0
    assert (tmp_path / "map" / "s.ply").read_text().startswith("ply")
    record = json.loads((sub / "run.json").read_text())  # what made it: the config, the weights' digests
    assert record["method"] == "darkslam" and record["config"]["depth_every"] == 10
    assert sorted(Path(p).name for p in record["weights_sha256"]) == ["checkpoint.pt", "loopnet.pt"]
    assert record["sequences"]["s"]["frames"] == meta_frames(tiny)
    # the harness accepts and scores it: every task present
    assert main(["validate", str(sub), "--dataset", str(tiny)]) == 0
    assert main(["score", str(sub), "--dataset", str(tiny), "--json", str(tmp_path / "r.json")]) == 0
    res = json.loads((tmp_path / "r.json").read_text())
    assert set(res["submission"]["tasks"]) == {"trajectory", "depth", "loops"}
    assert res["trajectory"]["s"]["completeness"] == 1.0 and res["efficiency"]["source"] == "measured"
    # odometry only, and the errors
    assert main(["run", "darkslam", "--dataset", str(tiny), "--sequence", "s", "--weights", str(run / "checkpoint.pt"),
                 "--preset", "odometry", "--set", "depth_every=0", "--out", str(tmp_path / "odo")]) == 0
    assert not (tmp_path / "odo" / "loops").exists()
    capsys.readouterr()
    for extra, msg in ((["--out", str(sub), "--preset", "odometry"], "exists and is not empty"),
                       (["--out", str(tmp_path / "x")], "loop closure needs LoopNet weights"),
                       (["--out", str(tmp_path / "y"), "--preset", "odometry", "--sequence", "nope"], "no sequence 'nope'"),
                       (["--out", str(tmp_path / "y"), "--set", "loop_closure=maybe"], "loop_closure must be true or false"),
                       (["--out", str(tmp_path / "y"), "--set", "depth_every=-1"], "depth_every must be >= 0"),
                       (["--out", str(tmp_path / "y"), "--set", "treshold=0.9"], "unknown keys treshold; its keys: weights")):
        args = ["run", "darkslam", "--dataset", str(tiny), "--sequence", "s", "--weights", str(run / "checkpoint.pt"), *extra]
        assert main(args) == 2
        assert msg in capsys.readouterr().err
    assert main(["run", "darkslam", "--dataset", str(tiny), "--sequence", "s", "--weights", str(cfg), "--preset", "odometry",
                 "--out", str(tmp_path / "z")]) == 2
    assert "not a readable DarkSLAM checkpoint" in capsys.readouterr().err
    assert not (tmp_path / "z").exists() and not list(tmp_path.glob(".z.*"))  # nothing half-written


@pytest.mark.slow  # two torchrun processes (15 s)
def test_mixed_precision_and_two_process_ddp_on_cpu(tiny, tmp_path):
    import subprocess
    import sys

    cfg = tmp_path / "small.yaml"
    cfg.write_text(yaml.safe_dump(SMALL | {"amp": True}))
    assert main(["train", "darkslam", "--dataset", str(tiny), "--out", str(tmp_path / "amp"), "--max-steps", "2",
                 "--config", str(cfg)]) == 0
    rows = list(csv.DictReader(open(tmp_path / "amp" / "log.csv")))
    assert len(rows) == 2 and all(math.isfinite(float(r["loss"])) for r in rows)
    # torchrun with 2 processes (gloo on CPU): one run folder, written by the first process
    cfg.write_text(yaml.safe_dump(SMALL))
    res = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                          "-m", "thermalbench", "-q", "train", "darkslam", "--dataset", str(tiny), "--out",
                          str(tmp_path / "ddp"), "--max-steps", "3", "--config", str(cfg)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    assert json.loads((tmp_path / "ddp" / "config.json").read_text())["processes"] == 2
    # 3 steps: DDP's static-graph mode failed only at the third
    assert [int(r["step"]) for r in csv.DictReader(open(tmp_path / "ddp" / "log.csv"))] == [1, 2, 3]
    assert torch.load(tmp_path / "ddp" / "checkpoint.pt", weights_only=False)["step"] == 3


@pytest.mark.slow  # trains a network (the fast twin: test_train_loopnet_writes_weights_that_run_darkslam_takes, 3 steps)
def test_run_rejects_other_architectures_short_sequences_and_logs_a_resize(tiny, tmp_path, capsys, caplog):
    cfg = tmp_path / "small.yaml"
    cfg.write_text(yaml.safe_dump(SMALL))
    run = tmp_path / "run"
    assert main(["train", "darkslam", "--dataset", str(tiny), "--out", str(run), "--max-steps", "1", "--config", str(cfg)]) == 0
    state = torch.load(run / "checkpoint.pt", weights_only=False)
    from baselines.darkslam.models import LoopNet

    wrong = tmp_path / "wrong.pt"  # LoopNet weights where PoseNet's belong
    torch.save(state | {"posenet": LoopNet(1).state_dict()}, wrong)
    capsys.readouterr()
    args = ["run", "darkslam", "--dataset", str(tiny), "--sequence", "s", "--preset", "odometry", "--set", "depth_every=0"]
    assert main([*args, "--weights", str(wrong), "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert "(posenet): weights of another architecture than PoseNet" in err and "missing keys" in err
    assert "unexpected keys 2: proj.weight, proj.bias" in err
    assert "shape mismatches 1: encoder.conv1.weight (64, 1, 7, 7) != (64, 2, 7, 7)" in err
    state["config"]["eca"] = False  # a decoder without ECA: ECA's keys are unexpected
    torch.save(state, wrong)
    assert main([*args, "--weights", str(wrong), "--out", str(tmp_path / "b")]) == 2
    assert "unexpected keys 2: eca1.conv.weight, eca2.conv.weight" in capsys.readouterr().err
    # a checkpoint of another method; LoopNet weights trained on other frames than DarkSLAM's
    small_loop = ["--set", "steps=1", "--set", "batch=2", "--set", "height=32", "--set", "width=64"]
    assert main(["train", "loopnet", "--dataset", str(tiny), "--out", str(tmp_path / "loop"), *small_loop]) == 0
    capsys.readouterr()
    assert main([*args, "--weights", str(tmp_path / "loop" / "loopnet.pt"), "--out", str(tmp_path / "b2")]) == 2
    assert "loopnet.pt: a checkpoint of loopnet, not of darkslam" in capsys.readouterr().err
    slam = ["run", "darkslam", "--dataset", str(tiny), "--sequence", "s", "--weights", str(run)]
    assert main([*slam, "--set", f"loop_weights={tmp_path / 'loop'}", "--out", str(tmp_path / "b3")]) == 2
    assert ("LoopNet was trained on 64x32x1 [0, 1], undistorted frames; DarkSLAM's frames are 96x64x1 [0, 1]"
            in capsys.readouterr().err)
    assert torch.load(run / "checkpoint.pt", weights_only=False)["input_spec"]["width"] == 96  # it says what it takes
    assert main([*args, "--out", str(tmp_path / "c")]) == 2
    assert "darkslam needs weights (--weights" in capsys.readouterr().err
    # weights trained on other frames: resized, with a logged note
    state = torch.load(run / "checkpoint.pt", weights_only=False)
    torch.save(state | {"frame_size": [640, 480]}, tmp_path / "big.pt")
    with caplog.at_level("WARNING"):
        assert main([*args, "--weights", str(tmp_path / "big.pt"), "--out", str(tmp_path / "d")]) == 0
    assert "frames are 128x96, the weights were trained on 640x480 frames; both are resized to the network's 96x64" in caplog.text
    # a sequence shorter than one keyframe interval
    src = tmp_path / "short_src"
    synthesize(src, SynthConfig(duration_s=1.0, width=128, height=96, seed=5))
    # no edge margin: a 1 s drive keeps poses (an ingest without one pose has been an error since 2026-12-17)
    from thermalbench.ingest.config import GnssConfig

    ingest([src / "recording.bag"], src / "calib.yaml", tmp_path / "short", "s",
           fast_ingest(write_rgb=False, gnss=GnssConfig(edge_margin_s=0.0)))
    assert main(["run", "darkslam", "--dataset", str(tmp_path / "short"), "--sequence", "s", "--preset", "odometry",
                 "--weights", str(run / "checkpoint.pt"), "--out", str(tmp_path / "e")]) == 2
    assert "fewer than one keyframe interval (15 frames)" in capsys.readouterr().err


def test_constant_velocity_floor_is_a_straight_submission_the_harness_scores(tiny, tmp_path, capsys):
    from thermalbench.geometry import read_tum

    sub = tmp_path / "cv"
    assert main(["run", "constant-velocity", "--dataset", str(tiny), "--sequence", "s", "--out", str(sub)]) == 0
    assert "constant-velocity on s (" in capsys.readouterr().out
    assert "fps" not in yaml.safe_load((sub / "meta.yaml").read_text())  # a floor's speed means nothing
    traj = read_tum(sub / "trajectories" / "s.tum")
    assert abs(traj.poses[:, :3, :3] - torch.eye(3).numpy()).max() < 1e-9
    assert abs(traj.poses[1:, 2, 3] - traj.poses[:-1, 2, 3] - 1.0).max() < 1e-6
    assert main(["score", str(sub), "--dataset", str(tiny), "--json", str(tmp_path / "r.json")]) == 0
    res = json.loads((tmp_path / "r.json").read_text())
    assert res["trajectory"]["s"]["completeness"] == 1.0 and res["trajectory"]["s"]["ate_rmse_m"] > 0
    assert main(["run", "constant-velocity", "--dataset", str(tiny), "--sequence", "s", "--out", str(sub)]) == 2
    assert "exists and is not empty" in capsys.readouterr().err


def _ray_values(rays):
    """A smooth function of the viewing ray, 0..255 (an image of the world that any camera can take)."""
    return 127.5 + 100 * np.sin(7 * rays[..., 0]) * np.cos(6 * rays[..., 1])


def test_frames_are_undistorted_to_the_networks_pinhole_camera_and_depth_goes_back_to_the_sensor(tiny):
    from baselines.darkslam.config import resolve_config
    from baselines.darkslam.frames import Triplets
    from thermalbench.dataset import Dataset

    seq = Dataset(tiny).sequence("s")
    sensor = seq.calib.thermal
    assert sensor.distortion[0] < -0.1  # the synthetic rig's barrel distortion
    seq.thermal_enhanced = lambda i: np.round(_ray_values(sensor.pixel_rays())).astype(np.uint8)
    frames = Triplets(seq, resolve_config("cpu-small", SMALL))
    raw = Triplets(seq, resolve_config("cpu-small", {**SMALL, "undistort": False}))
    np.testing.assert_allclose(frames.K, raw.K)
    pinhole = _ray_values(frames.camera.pinhole.pixel_rays()) / 255
    inner = (slice(4, -4), slice(4, -4))
    err, err_raw = (np.abs(f.frame(0)[0] - pinhole)[inner] for f in (frames, raw))
    assert err.max() < 0.01 and err_raw.max() > 0.025, (err.max(), err_raw.max())  # measured 0.0047 and 0.035
    # what the networks take: SC-SfMLearner's normalisation of the [0, 1] frame
    np.testing.assert_allclose(frames.image(0), (frames.frame(0) - 0.45) / 0.225, rtol=1e-6)
    # a depth map over the network's pinhole input, back on the sensor's pixels (where the ground truth is)
    back = frames.depth_to_sensor(pinhole.astype(np.float32))
    assert back.shape == (96, 128)
    expected = _ray_values(sensor.pixel_rays()) / 255
    e, e_raw = (np.abs(f.depth_to_sensor(pinhole.astype(np.float32)) - expected)[inner].max() for f in (frames, raw))
    assert e < 0.01 and e_raw > 0.025, (e, e_raw)  # measured 0.0004 and 0.037
    with pytest.raises(ConfigError, match=r"depth_to_sensor: expected a 64x96 map, got \(96, 128\)"):
        frames.depth_to_sensor(back)


def test_checkpoints_without_the_input_keys_read_as_distorted_unnormalised_frames(tiny, tmp_path):
    from baselines.darkslam.run import load_networks

    cfg = tmp_path / "small.yaml"
    cfg.write_text(yaml.safe_dump(SMALL))
    assert main(["train", "darkslam", "--dataset", str(tiny), "--out", str(tmp_path / "run"), "--max-steps", "1",
                 "--config", str(cfg)]) == 0
    state = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    assert load_networks(tmp_path / "run" / "checkpoint.pt", "cpu")[2].undistort  # recorded: as trained
    for key in ("undistort", "input_mean", "input_std"):
        del state["config"][key]
    torch.save(state, tmp_path / "old.pt")
    old = load_networks(tmp_path / "old.pt", "cpu")[2]
    assert (old.undistort, old.input_mean, old.input_std) == (False, 0.0, 1.0)


def test_calibrate_loops_writes_a_threshold_that_run_takes_and_refuses_test_sequences(tiny, tmp_path, capsys):
    import shutil

    from thermalbench.dataset import write_dataset_json

    loop = tmp_path / "loop"
    assert main(["train", "loopnet", "--dataset", str(tiny), "--out", str(loop), "--set", "steps=2",
                 "--set", "batch=2"]) == 0
    assert main(["calibrate-loops", "loopnet", "--dataset", str(tiny), "--sequence", "s", "--weights", str(loop),
                 "--out", str(tmp_path / "t.yaml")]) == 0
    assert "loop threshold" in capsys.readouterr().out
    threshold = yaml.safe_load((tmp_path / "t.yaml").read_text())["threshold"]
    assert -1.0 <= threshold <= 1.0  # a 5 s drive has no revisit: no candidate, nothing false at any threshold
    sub = tmp_path / "sub"
    assert main(["run", "loopnet", "--dataset", str(tiny), "--sequence", "s", "--weights", str(loop),
                 "--config", str(tmp_path / "t.yaml"), "--out", str(sub)]) == 0
    assert json.loads((sub / "run.json").read_text())["config"]["threshold"] == threshold
    assert (sub / "loops" / "s.csv").read_text().startswith("query,match,score")
    assert not (sub / "trajectories").exists()
    assert main(["validate", str(sub), "--dataset", str(tiny)]) == 0
    # calibration reads ground truth: never on a test sequence
    ds = tmp_path / "ds"
    shutil.copytree(tiny, ds)
    write_dataset_json(ds, ["s"], {"test": ["s"]})
    capsys.readouterr()
    assert main(["calibrate-loops", "loopnet", "--dataset", str(ds), "--sequence", "s", "--weights", str(loop)]) == 2
    assert "s is a test sequence; calibration reads ground truth" in capsys.readouterr().err
    # and --split runs every sequence of a split
    assert main(["run", "loopnet", "--dataset", str(ds), "--split", "test", "--weights", str(loop),
                 "--out", str(tmp_path / "split")]) == 0
    assert (tmp_path / "split" / "loops" / "s.csv").is_file()


@pytest.mark.slow  # trains a network (the fast twin: test_train_loopnet_writes_weights_that_run_darkslam_takes, 3 steps)
def test_sc_sfmlearner_trains_runs_and_its_checkpoint_is_its_own(tiny, tmp_path, capsys):
    cfg = tmp_path / "small.yaml"
    cfg.write_text(yaml.safe_dump(SMALL))
    run = tmp_path / "sc"
    assert main(["train", "sc-sfmlearner", "--dataset", str(tiny), "--out", str(run), "--max-steps", "2",
                 "--config", str(cfg)]) == 0
    conf = json.loads((run / "config.json").read_text())
    # cpu-small asks PoseNet in time order (from random init both orders left it blind to the pair's order,
    # docs/baselines.md); the paper preset in both, as SC-SfMLearner's code
    assert conf["method"] == "sc-sfmlearner" and conf["config"]["pose_order"] == "time"
    assert PRESETS["sc-sfmlearner"].pose_order == "both"
    assert not conf["config"]["eca"] and not conf["config"]["ska"]
    sub = tmp_path / "sub"
    assert main(["run", "sc-sfmlearner", "--dataset", str(tiny), "--sequence", "s", "--weights", str(run),
                 "--out", str(sub)]) == 0
    meta = yaml.safe_load((sub / "meta.yaml").read_text())
    assert meta["method"] == "SC-SfM-Learner" and meta["resolution"] == "96x64" and meta["precision"] == "float32"
    assert main(["score", str(sub), "--dataset", str(tiny)]) == 0
    capsys.readouterr()
    assert main(["run", "darkslam", "--dataset", str(tiny), "--sequence", "s", "--weights", str(run),
                 "--preset", "odometry", "--out", str(tmp_path / "x")]) == 2
    assert "checkpoint.pt: a checkpoint of sc-sfmlearner, not of darkslam" in capsys.readouterr().err
    # voedisch on this odometry: CL-SLAM's search with a window, threshold and suspension this short drive can meet
    vd = tmp_path / "vd"
    assert main(["run", "voedisch", "--dataset", str(tiny), "--sequence", "s", "--weights", str(run), "--out", str(vd),
                 "--set", "exclusion_frames=20", "--set", "suspension_frames=10", "--set", "threshold=0.5"]) == 0
    assert "loop closures" in capsys.readouterr().out
    meta = yaml.safe_load((vd / "meta.yaml").read_text())
    assert "descriptor randomly initialised (seed 0" in meta["description"] and meta["resolution"] == "96x64"
    assert json.loads((vd / "run.json").read_text())["sequences"]["s"]["descriptor"] == "random-init seed 0"
    loops = (vd / "loops" / "s.csv").read_text().splitlines()
    assert len(loops) > 1 and all(int(r.split(",")[0]) % 5 == 0 for r in loops[1:])  # a query every 5th frame
    assert main(["score", str(vd), "--dataset", str(tiny)]) == 0
    assert main(["run", "voedisch", "--dataset", str(tiny), "--sequence", "s", "--weights", str(run),
                 "--set", "odometry=darkslam", "--out", str(tmp_path / "y")]) == 2
    assert "checkpoint.pt: a checkpoint of sc-sfmlearner, not of darkslam" in capsys.readouterr().err


@pytest.mark.slow  # trains a network (the fast twin: test_train_loopnet_writes_weights_that_run_darkslam_takes, 3 steps)
def test_shin2022_trains_on_raw_frames_and_runs(tiny, tmp_path, capsys):
    cfg = tmp_path / "small.yaml"
    cfg.write_text(yaml.safe_dump(SMALL | {"sources": [-5, 5]}))
    run = tmp_path / "shin"
    assert main(["train", "shin2022", "--dataset", str(tiny), "--out", str(run), "--max-steps", "2",
                 "--config", str(cfg), "--set", "tensorboard=false"]) == 0
    conf = json.loads((run / "config.json").read_text())
    assert conf["method"] == "shin2022"
    c = conf["config"]
    assert (c["input"], c["loss_image"], c["pose_encoder"], c["w_smooth"]) == ("raw", "shin", "shared", 0.01)
    # Shin et al.'s references and both-order PoseNet in the paper preset; cpu-small's -1 / +1 in time order
    # (with -5 / +5 the CPU-budget PoseNet learned no rotation: docs/baselines.md)
    assert (PRESETS["shin2022"].sources, PRESETS["shin2022"].pose_order) == ((-5, 5), "both")
    assert (PRESETS["shin2022-cpu-small"].sources, PRESETS["shin2022-cpu-small"].pose_order) == ((-1, 1), "time")
    state = torch.load(run / "checkpoint.pt", weights_only=False)
    assert state["input_spec"]["architecture"]["input"] == "raw / 16384"
    assert "encoder.conv1.weight" in state["posenet"]  # PoseNet's encoder is DepthNet's
    torch.testing.assert_close(state["posenet"]["encoder.conv1.weight"], state["depthnet"]["encoder.conv1.weight"])
    sub = tmp_path / "sub"
    assert main(["run", "shin2022", "--dataset", str(tiny), "--sequence", "s", "--weights", str(run),
                 "--set", "depth_every=10", "--out", str(sub)]) == 0
    assert yaml.safe_load((sub / "meta.yaml").read_text())["method"] == "Shin et al."
    assert main(["score", str(sub), "--dataset", str(tiny)]) == 0
    capsys.readouterr()
    assert main(["run", "sc-sfmlearner", "--dataset", str(tiny), "--sequence", "s", "--weights", str(run),
                 "--out", str(tmp_path / "x")]) == 2
    assert "a checkpoint of shin2022, not of sc-sfmlearner" in capsys.readouterr().err
