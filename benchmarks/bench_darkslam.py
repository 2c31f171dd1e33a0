"""Benchmark: DarkSLAM inference frames/s and peak memory per backend and precision, its floors, the accuracy
cost against fp32 torch, and training iterations/s.

Usage::

    python benchmarks/bench_darkslam.py [--json OUT] [--combos torch:fp32,onnxruntime:int8,...]
        [--resolutions 640x480,96x64] [--frames N] [--depth-frames N]
        [--weights RUN --loop-weights LOOP_RUN --dataset DATASET --sequence SEQ [--threshold T]]
        [--train] [--train-steps N] [--device cpu|cuda]

Speed (``speed`` in the JSON): each (backend, precision, resolution, workload) runs in its own process, so each
peak RSS is that workload's own. The networks are randomly initialised (seed 0) with the architecture of the
preset of that resolution (640x480: ``paper``, ResNet-50 DepthNet; 96x64: ``cpu-small``, ResNet-18 DepthNet), the
frames random: speed does not depend on the weights. The int8 models of the speed runs are calibrated on 4 random
frames (their speed does not depend on the calibration either).

- ``pose``: PoseNet on each consecutive pair (the odometry of ``thermalbench run darkslam``).
- ``pose+loop``: the same plus LoopNet on every 15th frame (the keyframes) and the cosine search, in line (the
  SLAM run embeds keyframes on a thread of its own; this is the cost without that overlap).
- ``depth``: DepthNet's full-resolution disparity on each frame.
- floors, in the same backend and precision: ``floor-pose`` the bare ResNet-18 encoder on a pair, ``floor-depth``
  the bare depth encoder on a frame; each workload's ``ratio_to_floor`` is its rate over its floor's.
- ``peak``: the backend's convolution throughput, four 3x3 convolutions of 512 to 512 channels at 80x60 (45.3
  GMAC a call, whatever the resolution): what its kernels reach on a large regular convolution. Each workload's
  ``gmac_per_frame`` (its networks' multiply-accumulates, :func:`baselines.nn.macs.count_macs`) over the peak's
  GMAC/s gives ``frames_per_s_at_peak``, the most frames/s that backend and precision could give on this machine
  were every layer as regular, and ``ratio_to_peak`` its GMAC/s over the peak's.

A bf16 combination on a CPU without native bf16 falls back to fp32 (``precision_ran``) and is not timed again.

Accuracy (``accuracy``; with ``--weights``, ``--loop-weights``, ``--dataset`` and ``--sequence``): the trained
checkpoint exported (int8 calibrated on 32 frames of the dataset's train split), then for each combination the
whole SLAM run on the sequence (loop closure, depth of every frame) through ``thermalbench run``'s library call,
scored by the harness: its ATE and AbsRel and their relative difference from the fp32 torch run, the median and
95th percentile of the relative difference of PoseNet's 6-DoF outputs on the sequence's consecutive pairs, and
the run's own frames/s (reading, the reader thread, LoopNet's thread and the depth writing included).

Training (``--train``): optimiser steps per second of the presets' full loss at their resolution and batch.
The JSON's keys are listed in benchmarks/README.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from _machine import Meter, describe

SCHEMA = "bench_darkslam/1"
WORKLOADS = ("peak", "floor-pose", "pose", "pose+loop", "floor-depth", "depth")
PEAK_INPUT = (1, 512, 60, 80)  # the peak workload's input, (B, C, H, W)
KEYFRAME_EVERY = 15  # pose+loop embeds every 15th frame
PEAK_CALLS = 3  # timed calls of the peak workload
DEFAULT_COMBOS = ("torch:fp32", "torch:bf16", "onnxruntime:fp32", "onnxruntime:int8", "openvino:fp32",
                  "openvino:bf16", "openvino:int8")
PRESET_OF = {(640, 480): "paper", (96, 64): "cpu-small"}
FLOOR = {"pose": "floor-pose", "pose+loop": "floor-pose", "depth": "floor-depth"}


def _networks(width: int, height: int, names: tuple[str, ...] | None = None) -> dict[str, Any]:
    """The networks of the speed runs at ``width x height`` (``names`` of them, default all), each from seed 0:
    name -> (module, its input names); ``_preset``: the preset whose architecture they have."""
    import torch
    from torch import nn

    from baselines.darkslam.config import resolve_config
    from baselines.darkslam.export import FullDisparity
    from baselines.darkslam.models import DepthNet, LoopNet, PoseNet
    from baselines.nn.resnet import resnet18, resnet50

    class Last(nn.Module):  # a bare encoder's deepest features: the floor
        def __init__(self, enc: nn.Module) -> None:
            super().__init__()
            self.enc = enc

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return self.enc(x)[-1]

    class Pair(nn.Module):  # the pose floor takes the pair as PoseNet does: two frames, stacked inside
        def __init__(self) -> None:
            super().__init__()
            self.enc = resnet18(2)

        def forward(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
            return self.enc(torch.cat([a, b], 1))[-1]

    preset = PRESET_OF.get((width, height), "paper")
    cfg = resolve_config(preset, {"width": width, "height": height})
    make = {"posenet": (lambda: PoseNet(1, cfg.eca, cfg.rot_scale, cfg.trans_scale), ("tgt", "src")),
            "depthnet": (lambda: FullDisparity(DepthNet(1, cfg.ska, cfg.depth_encoder)), ("image",)),
            "loopnet": (lambda: LoopNet(1), ("image",)), "floor-pose": (Pair, ("tgt", "src")),
            "floor-depth": (lambda: Last(resnet50(1) if cfg.depth_encoder == "resnet50" else resnet18(1)), ("image",)),
            "peak": (lambda: nn.Sequential(*[nn.Conv2d(512, 512, 3, padding=1) for _ in range(4)]), ("x",))}
    out: dict[str, Any] = {"_preset": preset}
    for name in names or tuple(make):
        torch.manual_seed(0)
        out[name] = (make[name][0]().eval(), make[name][1])
    return out


NETS_OF = {"peak": ("peak",), "floor-pose": ("floor-pose",), "pose": ("posenet",), "pose+loop": ("posenet", "loopnet"),
           "floor-depth": ("floor-depth",), "depth": ("depthnet",)}


def _prepare(width: int, height: int, work: Path, exported: bool) -> tuple[str, dict[str, float]]:
    """Save the networks' weights (the torch workers load them) and, with ``exported``, their ONNX and int8
    models into ``work``; returns the preset whose architecture they have and each network's GMAC per call."""
    import numpy as np
    import torch

    from baselines.darkslam.export import INT8_SCOPE
    from baselines.nn.engines import export_onnx, quantize_int8
    from baselines.nn.macs import count_macs

    nets = _networks(width, height)
    preset = nets.pop("_preset")
    work.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(1)
    gmac: dict[str, float] = {}
    for name, (net, inputs) in nets.items():
        torch.save(net.state_dict(), work / f"{name}.pt")
        shape = PEAK_INPUT if name == "peak" else (1, 1, height, width)
        gmac[name] = sum(count_macs(net, *[torch.zeros(shape) for _ in inputs]).values()) / 1e9
        if exported:
            export_onnx(net, [torch.zeros(shape) for _ in inputs], inputs, work / f"{name}.onnx")
            cal = [{k: rng.random(shape, dtype=np.float32) for k in inputs} for _ in range(4)]
            quantize_int8(work / f"{name}.onnx", work / f"{name}.int8.onnx", cal, INT8_SCOPE.get(name))
    return preset, gmac


def workload_gmac(workload: str, gmac: dict[str, float], frames: int) -> float:
    """GMAC per frame of ``workload`` from its networks' GMAC per call (``pose+loop``: PoseNet on every pair,
    LoopNet on the keyframes of ``frames`` timed frames)."""
    if workload == "pose+loop":
        return gmac["posenet"] + gmac["loopnet"] * len(range(0, frames, KEYFRAME_EVERY)) / frames
    return sum(gmac[n] for n in NETS_OF[workload])


def _worker(spec: dict[str, Any]) -> dict[str, Any]:
    import numpy as np
    import torch

    from baselines.nn.engines import make_engine
    from baselines.slam.loopsearch import LoopDetector, LoopSearchConfig

    w, h = spec["resolution"]
    work, device, frames = Path(spec["work"]), spec["device"], spec["frames"]
    nets = _networks(w, h, NETS_OF[spec["workload"]])
    engines = {}
    for name in NETS_OF[spec["workload"]]:
        net = nets[name][0]
        net.load_state_dict(torch.load(work / f"{name}.pt", weights_only=True))
        engines[name] = make_engine(net.to(device), name, spec["backend"], spec["precision"], work, device)
    ran = sorted({e.precision for e in engines.values()})
    if spec["precision"] not in ran:
        return {"precision_ran": "/".join(ran), "skipped": f"{spec['precision']} fell back to {'/'.join(ran)}"}
    rng = np.random.default_rng(0)
    shape = PEAK_INPUT if spec["workload"] == "peak" else (1, 1, h, w)
    imgs = [rng.random(shape, dtype=np.float32) for _ in range(4)]  # cycled: reading is not the workload
    detector = LoopDetector(LoopSearchConfig(threshold=0.99))

    def work_on(i: int) -> None:
        prev, cur = imgs[i % 4], imgs[(i + 1) % 4]
        if spec["workload"] in ("floor-pose", "pose", "pose+loop"):
            engines[NETS_OF[spec["workload"]][0]](prev, cur)
            if "loopnet" in engines and i % KEYFRAME_EVERY == 0:
                detector.add(i, engines["loopnet"](cur)[0])
        else:
            engines[NETS_OF[spec["workload"]][0]](cur)

    work_on(0)  # warm-up: allocator, kernels, the backends' first-run compilation
    detector = LoopDetector(LoopSearchConfig(threshold=0.99))  # the timed run starts from no keyframes
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for i in range(frames):
        work_on(i)
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    dt = time.perf_counter() - t0
    return {"precision_ran": spec["precision"], "frames_per_s": frames / dt, "seconds": dt, "frames": frames}


def _profile(spec: dict[str, Any]) -> dict[str, Any]:
    """ONNX Runtime's per-node profile of one network over ``frames`` frames, summed per module: the encoder's
    stages (``encoder/conv1``, ``encoder/layer1`` ... ``layer4``) and the other modules by name (PoseNet's
    ``squeeze``, ``conv1``, ``eca1``...; DepthNet's decoder ``up0.k``, ``fuse.k`` (Selective Kernel), ``up1.k``,
    ``heads.k``, level k = 0 at 1/32 of the input to 4 at full resolution): milliseconds per frame."""
    import collections

    import numpy as np
    import onnxruntime as ort
    import torch

    from baselines.nn.engines import model_file, threads
    from baselines.nn.macs import count_macs

    w, h = spec["resolution"]
    so = ort.SessionOptions()
    so.intra_op_num_threads, so.inter_op_num_threads, so.log_severity_level = threads(), 1, 3
    so.enable_profiling = True
    so.profile_file_prefix = str(Path(spec["work"]) / f"profile-{spec['network']}-{spec['precision']}")
    sess = ort.InferenceSession(str(model_file(Path(spec["work"]), spec["network"], spec["precision"])), so,
                                providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    feed = {i.name: rng.random((1, 1, h, w), dtype=np.float32) for i in sess.get_inputs()}
    sess.run(None, feed)  # warm-up, left out below
    t0 = time.perf_counter()
    for _ in range(spec["frames"]):
        sess.run(None, feed)
    wall = (time.perf_counter() - t0) / spec["frames"]
    events = json.loads(Path(sess.end_profiling()).read_text())
    runs = [e for e in events if e.get("cat") == "Session" and e.get("name") == "model_run"]
    first_timed = runs[1]["ts"] if len(runs) > 1 else 0
    groups: dict[str, float] = collections.defaultdict(float)
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time") and e["ts"] >= first_timed:
            parts = [p for p in e["name"].removesuffix("_kernel_time").split("/") if p and p != "depth"]
            key = ("/".join(parts[:2]) if parts[0] == "encoder" else parts[0]) if len(parts) > 1 else "(other nodes)"
            groups[key] += e["dur"] / 1000.0
    per_frame = {k: v / spec["frames"] for k, v in sorted(groups.items(), key=lambda kv: -kv[1])}
    net, inputs = _networks(w, h, (spec["network"],))[spec["network"]]
    gmac = {k: v / 1e9 for k, v in count_macs(net, *[torch.zeros(1, 1, h, w) for _ in inputs], key=_module_key).items()}
    rate = {k: gmac[k] / (ms / 1000) for k, ms in per_frame.items() if k in gmac and ms > 0}
    return {"ms_per_frame_wall": 1000 * wall, "ms_per_frame_nodes": sum(per_frame.values()), "modules": per_frame,
            "gmac": gmac, "gmac_per_s": rate}


def _module_key(name: str) -> str:
    """The profile's module of a layer's dotted name, as ONNX names it: ``encoder/layer1`` for the encoder's stages,
    else the top-level module with its list index (``fuse.2``, ``squeeze``); DepthNet's export wrapper left out."""
    parts = name.split(".")
    if parts[0] == "depth" and len(parts) > 1:
        parts = parts[1:]
    if parts[0] == "encoder" and len(parts) > 1:
        return f"encoder/{parts[1]}"
    return parts[0] + (f".{parts[1]}" if len(parts) > 1 and parts[1].isdigit() else "")


def _train_worker(preset: str, device: str, steps: int) -> dict[str, Any]:
    import numpy as np
    import torch

    from baselines.darkslam.config import resolve_config
    from baselines.darkslam.models import make_networks
    from baselines.darkslam.train import step_loss

    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    cfg = resolve_config(preset, {"tensorboard": False})
    pose, depth = make_networks(cfg)
    pose, depth = pose.to(device), depth.to(device)
    opt = torch.optim.Adam(list(depth.parameters()) + list(pose.parameters()), lr=cfg.lr)
    K = torch.tensor([[0.9 * cfg.width, 0, cfg.width / 2], [0, 0.9 * cfg.width, cfg.height / 2], [0, 0, 1]],
                     device=device).expand(cfg.batch, 3, 3)

    def batch() -> torch.Tensor:
        return torch.from_numpy(rng.random((cfg.batch, 1, cfg.height, cfg.width), dtype=np.float32)).to(device)

    def step() -> None:
        loss = step_loss(depth, pose, batch(), [batch() for _ in cfg.sources], K, cfg)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()

    step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    dt = time.perf_counter() - t0
    return {"iterations_per_s": steps / dt, "seconds": dt, "steps": steps, "resolution": f"{cfg.width}x{cfg.height}",
            "batch": cfg.batch}


def _peak_rss_mib() -> float:
    """This process's own peak RSS: VmHWM (getrusage's ru_maxrss keeps the parent's peak across exec on Linux)."""
    status = Path("/proc/self/status")
    lines = status.read_text().splitlines() if status.is_file() else []
    hwm = [int(ln.split()[1]) for ln in lines if ln.startswith("VmHWM:")]
    return hwm[0] / 1024 if hwm else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _child(args: list[str]) -> tuple[dict[str, Any] | None, str, Any]:
    with Meter() as m:
        out = subprocess.run([sys.executable, str(Path(__file__).resolve()), *args], capture_output=True, text=True,
                             check=False)
    if out.returncode:
        return None, out.stderr[-2000:], m.span
    return json.loads(out.stdout.strip().splitlines()[-1]), "", m.span


def _accuracy(a: argparse.Namespace, combos: list[tuple[str, str]], work: Path) -> list[dict[str, Any]]:
    """The accuracy cost of each combination against fp32 torch on a trained checkpoint (see the docstring)."""
    import numpy as np

    from baselines.darkslam.config import SlamConfig
    from baselines.darkslam.export import export_darkslam
    from baselines.darkslam.frames import Triplets
    from baselines.darkslam.method import DarkSLAM
    from baselines.darkslam.run import SlamRunner
    from baselines.nn.engines import relative_difference
    from baselines.runner import run_method
    from thermalbench.dataset import Dataset
    from thermalbench.harness.score import score_submission

    models = work / "models"
    ex = export_darkslam(a.weights, models, loop_weights=a.loop_weights, dataset=a.dataset, calibration_frames=32)
    print(f"accuracy: {ex.summary()}")
    ds = Dataset(a.dataset)
    rows: list[dict[str, Any]] = []
    ref: dict[str, Any] = {}
    outputs: dict[tuple[str, str], Any] = {}
    for backend, precision in [("torch", "fp32"), *[c for c in combos if c != ("torch", "fp32")]]:
        cfg = SlamConfig(weights=a.weights, loop_weights=a.loop_weights, threshold=a.threshold,
                         backend=backend, precision=precision, models=str(models) if backend != "torch" else None)
        runner = SlamRunner(cfg)
        if precision not in runner.pose.precision:
            rows.append({"backend": backend, "precision": precision, "precision_ran": runner.pose.precision,
                         "skipped": f"{precision} fell back to {runner.pose.precision}"})
            continue
        outs = []
        for name in a.sequence:
            t = Triplets(ds.sequence(name), runner.train_cfg)
            pairs = [i for i in t.targets if i + 1 < len(t.seq)][: a.pairs]
            outs += [runner.pose(t.image(i)[None], t.image(i + 1)[None])[0] for i in pairs]
        outputs[(backend, precision)] = outs
        ate: dict[str, float] = {}
        abs_rel: dict[str, float] = {}
        frames, seconds, loops = 0, 0.0, 0
        for name in a.sequence:  # depth of every frame where the sequence has depth ground truth
            depth = bool(ds.sequence(name).frames_with("depth"))
            method = DarkSLAM(dataclasses.replace(cfg, depth_every=1 if depth else 0))
            sub = work / f"sub-{backend}-{precision}-{name}"
            rep = run_method(method, ds, sub, sequences=[name])
            sc = score_submission(sub, a.dataset).report
            ate |= {n: t.ate_rmse_m for n, t in sc.trajectory.items()}
            abs_rel |= {n: d.abs_rel for n, d in sc.depth.items()}
            frames, seconds = frames + sum(rep.frames.values()), seconds + sum(rep.seconds.values())
            loops += method._runner.loops_found if method._runner is not None else 0
        row: dict[str, Any] = {
            "backend": backend, "precision": precision,
            "precision_ran": "/".join(sorted({e.precision for e in (runner.pose, runner.depth)})),
            "slam_frames_per_s": frames / seconds, "frames": frames, "ate_m": ate,
            "ate_mean_m": float(np.mean(list(ate.values()))), "abs_rel": abs_rel,
            "abs_rel_mean": float(np.mean(list(abs_rel.values()))) if abs_rel else None,
            "loop_closures": loops}
        if (backend, precision) == ("torch", "fp32"):
            ref = row
        per_pair = [relative_difference(x, y) for x, y in zip(outs, outputs[("torch", "fp32")])]
        row["pose_rel_diff_median"] = float(np.median(per_pair))
        row["pose_rel_diff_p95"] = float(np.percentile(per_pair, 95))
        row["pose_pairs"] = len(per_pair)
        row["ate_rel_diff"] = abs(row["ate_mean_m"] - ref["ate_mean_m"]) / ref["ate_mean_m"]
        if row["abs_rel_mean"] is not None and ref.get("abs_rel_mean"):
            row["abs_rel_rel_diff"] = abs(row["abs_rel_mean"] - ref["abs_rel_mean"]) / ref["abs_rel_mean"]
        rows.append(row)
        depth = (f"AbsRel {row['abs_rel_mean']:.4f} ({100 * row['abs_rel_rel_diff']:.2f} %)"
                 if "abs_rel_rel_diff" in row else "")
        print(f"accuracy {backend:11s} {precision}: SLAM run {row['slam_frames_per_s']:.1f} frames/s, mean ATE "
              f"{row['ate_mean_m']:.3f} m ({100 * row['ate_rel_diff']:.2f} % from fp32 torch), {depth}, "
              f"{row['loop_closures']} loop closures, pose outputs {row['pose_rel_diff_median']:.2e} median / "
              f"{row['pose_rel_diff_p95']:.2e} p95 relative difference")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, help="write every figure here (keys: benchmarks/README.md)")
    ap.add_argument("--combos", default=",".join(DEFAULT_COMBOS), help="backend:precision, comma-separated")
    ap.add_argument("--resolutions", default="640x480,96x64")
    ap.add_argument("--workloads", default=",".join(WORKLOADS))
    ap.add_argument("--frames", type=int, default=20, help="timed frames of the pose workloads")
    ap.add_argument("--depth-frames", type=int, default=6, help="timed frames of the depth workloads")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--weights", help="a trained DarkSLAM run: the accuracy runs")
    ap.add_argument("--loop-weights", help="its LoopNet run")
    ap.add_argument("--dataset", help="the dataset of the accuracy runs (train split: int8 calibration)")
    ap.add_argument("--sequence", action="append", default=[],
                    help="a sequence the accuracy runs are scored on (repeatable; ground truth of poses, depth)")
    ap.add_argument("--threshold", type=float, default=0.9, help="LoopNet's threshold in the accuracy runs")
    ap.add_argument("--pairs", type=int, default=200, help="consecutive pairs of the 6-DoF comparison")
    ap.add_argument("--train", action="store_true", help="also time the training presets")
    ap.add_argument("--train-steps", type=int, default=3)
    ap.add_argument("--profile", action="store_true",
                    help="also profile each network per module under ONNX Runtime (fp32 and int8)")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--profile-worker", help=argparse.SUPPRESS)
    ap.add_argument("--train-worker", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker or a.train_worker or a.profile_worker:
        res = (_worker(json.loads(a.worker)) if a.worker else _profile(json.loads(a.profile_worker)) if a.profile_worker
               else _train_worker(a.train_worker, a.device, a.train_steps))
        res["peak_rss_mib"] = _peak_rss_mib()
        if a.device.startswith("cuda"):
            import torch

            res["cuda_peak_mib"] = torch.cuda.max_memory_allocated() / 2**20
        print(json.dumps(res))
        return
    import torch

    from baselines.nn.engines import backend_version, cpu_has_bf16, cpu_isa

    combos = [tuple(c.split(":", 1)) for c in a.combos.split(",") if c]
    resolutions = [tuple(int(x) for x in r.split("x")) for r in a.resolutions.split(",") if r]
    workloads = [w for w in a.workloads.split(",") if w]
    machine = {"host": describe(), "cpu_isa": cpu_isa(), "native_bf16": cpu_has_bf16(), "device": a.device,
               "torch_threads": torch.get_num_threads(),
               "versions": {b: backend_version(b) for b in ("torch", "onnxruntime", "openvino")}}
    print(f"machine: {machine['host']}; {machine['cpu_isa']}; native bf16 {machine['native_bf16']}; "
          f"{', '.join(machine['versions'].values())}; {machine['torch_threads']} threads")
    doc: dict[str, Any] = {"schema": SCHEMA, "machine": machine, "settings": {
        "frames": a.frames, "depth_frames": a.depth_frames, "combos": [":".join(c) for c in combos],
        "resolutions": [f"{w}x{h}" for w, h in resolutions]}, "speed": [], "gmac": {}, "accuracy": [], "train": [], "profile": []}
    with Meter() as total, tempfile.TemporaryDirectory(prefix="bench-darkslam-") as tmp:
        for w, h in resolutions:
            work = Path(tmp) / f"{w}x{h}"
            with Meter() as m:
                preset, gmac = _prepare(w, h, work, any(b != "torch" for b, _ in combos))
            print(f"{w}x{h} ({preset} architecture): weights and exports in {m.span}; GMAC per call: "
                  + ", ".join(f"{k} {v:.2f}" for k, v in gmac.items()))
            doc["gmac"][f"{w}x{h}"] = gmac
            for backend, precision in combos:
                got: dict[str, float] = {}
                for wl in workloads:
                    n = PEAK_CALLS if wl == "peak" else a.depth_frames if "depth" in wl else a.frames
                    spec = {"workload": wl, "backend": backend, "precision": precision, "resolution": [w, h],
                            "work": str(work), "device": a.device, "frames": n}
                    res, err, span = _child(["--worker", json.dumps(spec), "--device", a.device])
                    row = {"backend": backend, "precision": precision, "resolution": f"{w}x{h}", "preset": preset,
                           "workload": wl, "wall_s": span.wall_s, "cpu_s": span.cpu_s, "steal_pct": span.steal_pct}
                    if res is None:
                        row["error"] = err.strip().splitlines()[-1] if err.strip() else "failed"
                        print(f"{w}x{h} {backend}:{precision} {wl}: failed\n{err}")
                    else:
                        row |= res
                    doc["speed"].append(row)
                    if "frames_per_s" not in row:
                        if "skipped" in row:
                            print(f"{w}x{h} {backend}:{precision}: {row['skipped']}; not timed")
                            break
                        continue
                    got[wl] = row["frames_per_s"]
                    floor = FLOOR.get(wl)
                    if floor in got:
                        row["floor"], row["ratio_to_floor"] = floor, row["frames_per_s"] / got[floor]
                    row["gmac_per_frame"] = workload_gmac(wl, gmac, n)
                    row["gmac_per_s"] = row["frames_per_s"] * row["gmac_per_frame"]
                    if "peak" in got and wl != "peak":
                        peak = got["peak"] * gmac["peak"]
                        row["ratio_to_peak"] = row["gmac_per_s"] / peak
                        row["frames_per_s_at_peak"] = peak / row["gmac_per_frame"]
                    ratio = f", {row['ratio_to_floor']:.2f}x {floor}" if "ratio_to_floor" in row else ""
                    arith = (f"; {row['gmac_per_frame']:.2f} GMAC a {'call' if wl == 'peak' else 'frame'}, "
                             f"{row['gmac_per_s']:.1f} GMAC/s"
                             + (f" ({row['ratio_to_peak']:.2f}x the peak; at the peak "
                                f"{row['frames_per_s_at_peak']:.2f} frames/s)" if "ratio_to_peak" in row else ""))
                    print(f"{w}x{h} {backend:11s} {precision} {wl:11s}: {row['frames_per_s']:6.2f} frames/s ({n} in "
                          f"{row['seconds']:.1f} s){ratio}{arith}; peak RSS {row['peak_rss_mib']:.0f} MiB [{span}]")
            for precision in ("fp32", "int8") if a.profile else ():
                for net in ("posenet", "loopnet", "depthnet"):
                    n = a.depth_frames if net == "depthnet" else a.frames
                    spec = {"network": net, "precision": precision, "resolution": [w, h], "work": str(work), "frames": n}
                    res, err, span = _child(["--profile-worker", json.dumps(spec)])
                    if res is None:
                        print(f"profile {net} {precision}: failed\n{err}")
                        continue
                    doc["profile"].append({"backend": "onnxruntime", "precision": precision, "resolution": f"{w}x{h}",
                                           "network": net, **res})
                    top = ", ".join(f"{k} {v:.1f}" + (f" ({res['gmac'][k]:.2f} GMAC, {res['gmac_per_s'][k]:.0f} GMAC/s)"
                                                      if k in res["gmac_per_s"] else "")
                                    for k, v in list(res["modules"].items())[:8])
                    print(f"profile {w}x{h} onnxruntime {precision} {net}: {res['ms_per_frame_wall']:.1f} ms/frame wall, "
                          f"{res['ms_per_frame_nodes']:.1f} in nodes; ms per frame by module: {top}")
        if a.weights:
            if not (a.loop_weights and a.dataset and a.sequence):
                raise SystemExit("--weights needs --loop-weights, --dataset and --sequence")
            doc["accuracy"] = _accuracy(a, combos, Path(tmp))  # type: ignore[arg-type]
        if a.train:
            for preset in ("cpu-small", "paper"):
                res, err, span = _child(["--train-worker", preset, "--device", a.device, "--train-steps",
                                         str(a.train_steps)])
                if res is None:
                    print(f"train {preset}: failed\n{err}")
                    continue
                doc["train"].append({"preset": preset, **res, "steal_pct": span.steal_pct})
                print(f"train {preset} {res['resolution']} batch {res['batch']}: {res['iterations_per_s']:.3f} "
                      f"iterations/s; peak RSS {res['peak_rss_mib']:.0f} MiB [{span}]")
    doc["total"] = dataclasses.asdict(total.span)
    print(f"total: {total.span}")
    if a.json:
        a.json.write_text(json.dumps(doc, indent=2) + "\n")


if __name__ == "__main__":
    main()
