"""Inference backends (baselines.nn.engines) and `thermalbench export`: each backend and precision within its
stated tolerance of fp32 torch on fixed inputs, a SLAM run on exported models, and the refusals."""

from __future__ import annotations

import importlib
import json
import logging

import numpy as np
import pytest
import yaml

from .helpers import fast_ingest

torch = pytest.importorskip("torch", reason="torch (the 'learn' extra) is needed for DarkSLAM")

from baselines.darkslam.config import SlamConfig  # noqa: E402
from baselines.darkslam.export import FullDisparity, export_darkslam, open_export  # noqa: E402
from baselines.darkslam.frames import Triplets  # noqa: E402
from baselines.darkslam.run import SlamRunner, load_loopnet, load_networks  # noqa: E402
from baselines.nn import engines  # noqa: E402
from baselines.nn.engines import TOLERANCE, make_engine, relative_difference  # noqa: E402
from thermalbench.cli import main  # noqa: E402
from thermalbench.dataset import Dataset  # noqa: E402
from thermalbench.errors import ConfigError, OutputError  # noqa: E402
from thermalbench.ingest import ingest  # noqa: E402
from thermalbench.synth import SynthConfig, synthesize  # noqa: E402

SMALL = {"height": 64, "width": 96, "batch": 2, "sources": [1], "depth_encoder": "resnet18", "val_every": 100,
         "checkpoint_every": 100, "val_frames": 2, "tensorboard": False}
COMBOS = [(b, p) for b in ("torch", "onnxruntime", "openvino") for p in ("fp32", "bf16", "int8")
          if (b, p) != ("torch", "int8")]


def _installed(backend: str) -> bool:
    return backend == "torch" or importlib.util.find_spec(backend) is not None


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A 4 s drive (train split ``s``), DarkSLAM and LoopNet trained a few steps, and their export with int8."""
    pytest.importorskip("onnxruntime", reason="the onnx extra is not installed (pip install -e '.[onnx]')")
    src = tmp_path_factory.mktemp("eng_src")
    synthesize(src, SynthConfig(duration_s=4.0, width=128, height=96, seed=4))
    ds = tmp_path_factory.mktemp("eng_ds")
    ingest([src / "recording.bag"], src / "calib.yaml", ds, "s", fast_ingest(write_rgb=False, depth_gt=False))
    d = tmp_path_factory.mktemp("eng_runs")
    (d / "small.yaml").write_text(yaml.safe_dump(SMALL))
    (d / "loop.yaml").write_text(yaml.safe_dump({"height": 64, "width": 96, "batch": 4, "steps": 3}))
    assert main(["-q", "train", "darkslam", "--dataset", str(ds), "--out", str(d / "run"), "--max-steps", "3",
                 "--config", str(d / "small.yaml")]) == 0
    assert main(["-q", "train", "loopnet", "--dataset", str(ds), "--out", str(d / "loop"), "--config",
                 str(d / "loop.yaml")]) == 0
    assert main(["-q", "export", "darkslam", "--weights", str(d / "run"), "--loop-weights", str(d / "loop"),
                 "--dataset", str(ds), "--calibration-frames", "8", "--out", str(d / "models")]) == 0
    return {"ds": ds, "run": d / "run", "loop": d / "loop", "models": d / "models", "dir": d}


def _inputs(exported):
    """Fixed inputs: three frames of the drive as the SLAM run reads them (raw [0, 1] and normalised)."""
    pose, depth, cfg, _ = load_networks(exported["run"] / "checkpoint.pt", "cpu")
    t = Triplets(Dataset(exported["ds"]).sequence("s"), cfg)
    raw = [t.frame(i)[None] for i in (5, 6, 20)]
    norm = [t.normalise(r) for r in raw]
    loop, _ = load_loopnet(exported["loop"] / "loopnet.pt", "cpu")
    return {"posenet": (pose, [(norm[0], norm[1]), (norm[1], norm[2])]),
            "depthnet": (FullDisparity(depth), [(norm[0],), (norm[2],)]),
            "loopnet": (loop, [(raw[0],), (raw[2],)])}


@pytest.mark.slow  # the exported fixture: DarkSLAM and LoopNet trained, then exported with int8 (SLOW_FIXTURES)
def test_the_export_folder_holds_each_network_its_int8_model_and_what_made_it(exported):
    names = sorted(p.name for p in exported["models"].iterdir())
    assert names == ["depthnet.int8.onnx", "depthnet.onnx", "loopnet.int8.onnx", "loopnet.onnx", "model.json",
                     "posenet.int8.onnx", "posenet.onnx"]
    meta = json.loads((exported["models"] / "model.json").read_text())
    assert meta["format"] == "thermalbench-export/1" and meta["input_spec"]["width"] == 96
    assert meta["calibration"]["frames"] == 8 and meta["calibration"]["sequences"] == ["s"]
    assert meta["networks"]["posenet"]["inputs"] == ["tgt", "src"] and len(meta["checkpoint"]["sha256"]) == 64
    assert meta["versions"]["thermalbench"] and meta["loop_checkpoint"]["file"].endswith("loopnet.pt")


@pytest.mark.parametrize("backend,precision", COMBOS)
@pytest.mark.slow  # the exported fixture: DarkSLAM and LoopNet trained, then exported with int8 (SLOW_FIXTURES)
def test_each_backend_and_precision_is_within_its_tolerance_of_fp32_torch(exported, backend, precision, caplog):
    if not _installed(backend):
        pytest.skip(f"{backend} is not installed (its extra: {engines.EXTRAS[backend][1]})")
    tol = TOLERANCE[(backend, precision)]
    for name, (net, cases) in _inputs(exported).items():
        ref = make_engine(net, name, "torch", "fp32", None)
        with caplog.at_level(logging.WARNING, logger="baselines.nn.engines"):
            eng = make_engine(net, name, backend, precision, exported["models"])
        if precision == "bf16" and eng.precision == "fp32":  # the fallback says so
            assert "running fp32" in caplog.text
        else:
            assert eng.precision == precision
        for xs in cases:
            y, y0 = eng(*xs), ref(*xs)
            assert y.shape == y0.shape and y.dtype == np.float32
            err = relative_difference(y, y0)
            assert err <= tol, f"{name} {backend} {precision}: {err:.3g} > {tol}"
            if precision == "int8":
                assert err > 0  # it is the quantised model that ran
        caplog.clear()


@pytest.mark.slow  # the exported fixture: DarkSLAM and LoopNet trained, then exported with int8 (SLOW_FIXTURES)
def test_a_slam_run_on_exported_int8_models_follows_the_fp32_run(exported, tmp_path):
    common = ["run", "darkslam", "--dataset", str(exported["ds"]), "--sequence", "s", "--weights",
              str(exported["run"]), "--set", f"loop_weights={exported['loop']}", "--set", "depth_every=5"]
    assert main(["-q", *common, "--out", str(tmp_path / "fp32")]) == 0
    assert main(["-q", *common, "--set", "backend=onnxruntime", "--set", "precision=int8", "--set",
                 f"models={exported['models']}", "--out", str(tmp_path / "int8")]) == 0
    a = np.loadtxt(tmp_path / "fp32" / "trajectories" / "s.tum")
    b = np.loadtxt(tmp_path / "int8" / "trajectories" / "s.tum")
    assert a.shape == b.shape and np.array_equal(a[:, 0], b[:, 0])
    path = np.linalg.norm(np.diff(a[:, 1:4], axis=0), axis=1).sum()
    assert np.abs(a[:, 1:4] - b[:, 1:4]).max() <= 0.1 * path + 1e-6  # the chain drifts apart by < 10 % of its path
    assert sorted(p.name for p in (tmp_path / "int8" / "depth" / "s").iterdir()) == \
        sorted(p.name for p in (tmp_path / "fp32" / "depth" / "s").iterdir())
    meta = yaml.safe_load((tmp_path / "int8" / "meta.yaml").read_text())
    assert meta["precision"] == "int8" and meta["hardware"].startswith("cpu (onnxruntime 1.")
    assert yaml.safe_load((tmp_path / "fp32" / "meta.yaml").read_text())["precision"] == "float32"
    assert "onnxruntime int8" in meta["description"]


@pytest.mark.slow  # the exported fixture: DarkSLAM and LoopNet trained, then exported with int8 (SLOW_FIXTURES)
def test_an_export_of_another_input_spec_or_checkpoint_is_refused(exported, tmp_path):
    import shutil

    models = tmp_path / "models"
    shutil.copytree(exported["models"], models)
    meta = json.loads((models / "model.json").read_text())
    meta["input_spec"]["width"] = 128
    (models / "model.json").write_text(json.dumps(meta))
    cfg = SlamConfig(weights=str(exported["run"]), loop_closure=False, backend="onnxruntime", models=str(models))
    with pytest.raises(ConfigError, match=r"exported for 128x64x1 .* the checkpoint takes 96x64x1 .*export it again"):
        SlamRunner(cfg)
    # the same spec, other weights: a checkpoint saved again at another step
    other = tmp_path / "other.pt"
    state = torch.load(exported["run"] / "checkpoint.pt", weights_only=False)
    state["step"] += 1
    torch.save(state, other)
    with pytest.raises(ConfigError, match=r"exported from .*checkpoint.pt \(sha256 [0-9a-f]{12}\), not from .*other.pt"):
        SlamRunner(SlamConfig(weights=str(other), loop_closure=False, backend="openvino",
                              models=str(exported["models"])))
    (models / "model.json").write_text("{}")
    with pytest.raises(ConfigError, match="not a thermalbench export"):
        SlamRunner(cfg)


@pytest.mark.slow  # the exported fixture: DarkSLAM and LoopNet trained, then exported with int8 (SLOW_FIXTURES)
def test_a_backend_that_is_not_installed_fails_naming_its_extra(exported, tmp_path, monkeypatch, capsys):
    real = importlib.import_module

    def missing(name, *a, **k):
        if name in ("openvino", "onnxruntime"):
            raise ImportError(f"No module named {name!r}")
        return real(name, *a, **k)

    monkeypatch.setattr(engines.importlib, "import_module", missing)
    with pytest.raises(ConfigError, match=r"backend openvino needs the openvino package, which is not installed: "
                                          r"pip install 'thermalbench\[openvino\]'"):
        SlamRunner(SlamConfig(weights=str(exported["run"]), loop_closure=False, backend="openvino",
                              models=str(exported["models"])))
    assert main(["run", "darkslam", "--dataset", str(exported["ds"]), "--sequence", "s", "--weights",
                 str(exported["run"]), "--preset", "odometry", "--set", "backend=onnxruntime", "--set",
                 f"models={exported['models']}", "--out", str(tmp_path / "sub")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install 'thermalbench[onnx]'" in err[0]
    with pytest.raises(ConfigError, match=r"pip install 'thermalbench\[onnx\]'"):
        export_darkslam(exported["run"], tmp_path / "m")
    assert not (tmp_path / "sub").exists() and not (tmp_path / "m").exists()


def test_small_grouped_convolutions_are_exported_dense_with_the_same_function():
    from baselines.nn.attention import SelectiveKernel
    from baselines.nn.engines import dense_grouped_convs

    torch.manual_seed(0)
    sk = SelectiveKernel(16, groups=8).eval()
    dense = dense_grouped_convs(sk)
    convs = [m for m in dense.modules() if isinstance(m, torch.nn.Conv2d)]
    assert len(convs) == 2 and all(c.groups == 1 for c in convs)
    assert all(m.groups == 8 for m in sk.modules() if isinstance(m, torch.nn.Conv2d))  # the original is left alone
    x = torch.randn(1, 16, 24, 32)
    with torch.no_grad():
        assert torch.allclose(dense(x), sk(x), atol=1e-5, rtol=1e-5)
    wide = SelectiveKernel(256, groups=8).eval()  # 32 channels per group: left grouped
    assert all(m.groups == 8 for m in dense_grouped_convs(wide).modules() if isinstance(m, torch.nn.Conv2d))


@pytest.mark.slow  # the exported fixture: DarkSLAM and LoopNet trained, then exported with int8 (SLOW_FIXTURES)
def test_config_and_export_errors(exported, tmp_path):
    with pytest.raises(ConfigError, match="precision int8 runs on backend onnxruntime or openvino"):
        SlamConfig(weights="w", precision="int8")
    with pytest.raises(ConfigError, match="backend must be one of torch, onnxruntime, openvino, got 'tensorrt'"):
        SlamConfig(weights="w", backend="tensorrt")
    with pytest.raises(ConfigError, match="precision must be one of fp32, bf16, int8, got 'fp16'"):
        SlamConfig(weights="w", precision="fp16")
    with pytest.raises(ConfigError, match="backend onnxruntime runs exported models: set models"):
        SlamConfig(weights="w", backend="onnxruntime")
    with pytest.raises(OutputError, match="exists and is not an empty folder"):
        export_darkslam(exported["run"], exported["models"])
    with pytest.raises(ConfigError, match="calibration frames must be >= 1"):
        export_darkslam(exported["run"], tmp_path / "m", calibration_frames=0)
    # exported without --dataset: fp32 only, and int8 is refused naming the fix
    res = export_darkslam(exported["run"], tmp_path / "fp32")
    assert res.networks == {"posenet": ["posenet.onnx"], "depthnet": ["depthnet.onnx"]}
    assert "no int8 models (export with --dataset" in res.summary()
    with pytest.raises(ConfigError, match=r"posenet.int8.onnx: no such file; .* holds no int8 posenet \(export with "
                                          r"--dataset"):
        SlamRunner(SlamConfig(weights=str(exported["run"]), loop_closure=False, backend="onnxruntime",
                              precision="int8", models=str(tmp_path / "fp32")))
    # an export without LoopNet, for a run that closes loops with it
    with pytest.raises(ConfigError, match="exported without LoopNet weights"):
        open_export(tmp_path / "fp32", _spec(exported), exported["run"] / "checkpoint.pt", exported["loop"] / "loopnet.pt")
    assert main(["export", "loopnet", "--weights", str(exported["loop"]), "--out", str(tmp_path / "l")]) == 2
    assert main(["export", "darkslam", "--weights", str(exported["run"]), "--calibration-frames", "0", "--out",
                 str(tmp_path / "c")]) == 2  # the CLI's options reach the one check
    assert not (tmp_path / "c").exists()


def _spec(exported):
    from baselines.darkslam.config import input_spec

    return input_spec(load_networks(exported["run"] / "checkpoint.pt", "cpu")[2])
