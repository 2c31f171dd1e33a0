"""Inference backends for the networks of a SLAM run: one :class:`Engine` interface over eager torch, ONNX
Runtime and OpenVINO, each at fp32, bf16 or int8.

An engine takes float32 arrays ``(B, C, H, W)`` (one per network input, in the network's order) and returns its
first output as a float32 array. What each backend runs:

================  =====================================  ============================================
backend           fp32                                   bf16 / int8
================  =====================================  ============================================
``torch``         the module, eager                      bf16: oneDNN autocast with channels_last
                                                         where the CPU has bf16 (AVX-512 BF16 or AMX);
                                                         int8: refused (ONNX Runtime and OpenVINO run it)
``onnxruntime``   the exported ``NAME.onnx``             int8: the calibrated ``NAME.int8.onnx`` (QDQ,
                                                         per-channel weights: VNNI / AMX where present,
                                                         AVX2 otherwise); bf16: its CPU provider has no
                                                         bf16 convolutions, so fp32 (logged)
``openvino``      the exported ``NAME.onnx``             bf16: the inference precision hint where the
                                                         CPU reports BF16; int8: the same QDQ model,
                                                         which OpenVINO runs as int8
================  =====================================  ============================================

A precision the CPU cannot run falls back to fp32 with a warning; :attr:`Engine.precision` is what runs.
The stated tolerances (:data:`TOLERANCE`) bound each backend's relative difference from fp32 torch on the
same inputs (``tests/test_engines.py`` checks them).
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import tempfile
import warnings
from abc import ABC, abstractmethod
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import torch

from baselines.method import BACKENDS, PRECISIONS, check_backend
from thermalbench.errors import ConfigError

log = logging.getLogger(__name__)

# the extra of thermalbench's pyproject that installs each backend's package
EXTRAS = {"onnxruntime": ("onnxruntime", "onnx"), "openvino": ("openvino", "openvino")}
# relative difference ||y - y_fp32_torch|| / ||y_fp32_torch|| each (backend, precision) is held to on fixed inputs
# (tests/test_engines.py): fp32 backends differ by summation order only (measured up to 1.3e-6); int8 has 256
# levels per activation tensor (measured up to 0.052, LoopNet's embedding, 2026-12-17); bf16 keeps 8 mantissa bits, bounded as
# int8 (not measured: the development VM has no native bf16, so bf16 falls back to fp32 there)
TOLERANCE = {("torch", "fp32"): 0.0, ("onnxruntime", "fp32"): 1e-4, ("openvino", "fp32"): 1e-4,
             ("torch", "bf16"): 0.1, ("onnxruntime", "bf16"): 1e-4, ("openvino", "bf16"): 0.1,
             ("onnxruntime", "int8"): 0.1, ("openvino", "int8"): 0.1}
OPSET = 17


def require(backend: str) -> object:
    """The backend's Python package, imported.

    Raises:
        ConfigError: it is not installed, naming the thermalbench extra that provides it.
    """
    package, extra = EXTRAS.get(backend, (backend, "learn"))
    try:
        return importlib.import_module(package)
    except ImportError as exc:
        raise ConfigError(f"backend {backend} needs the {package} package, which is not installed: "
                          f"pip install 'thermalbench[{extra}]'") from exc


def backend_version(backend: str) -> str:
    """``NAME VERSION`` of a backend's package (``NAME`` alone when it is not installed)."""
    if backend == "torch":
        return f"torch {torch.__version__}"
    try:
        return f"{backend} {getattr(importlib.import_module(backend), '__version__', '?')}"
    except ImportError:
        return backend


def cpu_has_bf16() -> bool:
    """Whether oneDNN runs bf16 natively on this CPU (AVX-512 BF16 or AMX)."""
    return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())


def cpu_isa() -> str:
    """The CPU's widest vector extensions relevant to bf16 / int8, from /proc/cpuinfo (``unknown`` elsewhere)."""
    try:
        flags = next((ln.split(":", 1)[1].split() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                      if ln.startswith("flags")), [])
    except OSError:
        return "unknown"
    have = [f for f in ("amx_bf16", "amx_int8", "avx512_bf16", "avx512_vnni", "avx_vnni", "avx512f", "avx2")
            if f in flags]
    return " ".join(have) or "none of avx2, avx512, amx"


def threads() -> int:
    return max(1, torch.get_num_threads())


class Engine(ABC):
    """A network behind one backend at one precision: ``engine(*inputs) -> output`` (float32 numpy)."""

    backend: str = "torch"
    precision: str = "fp32"  # what runs (after any fallback)

    @abstractmethod
    def __call__(self, *inputs: np.ndarray) -> np.ndarray:
        """Inputs ``(B, C, H, W)`` float32, in the network's order -> its first output, float32."""


class TorchEngine(Engine):
    """Eager torch: fp32, or bf16 autocast with channels_last (the module's weights stay fp32)."""

    backend = "torch"

    def __init__(self, module: torch.nn.Module, precision: str = "fp32", device: str = "cpu", name: str = "network") -> None:
        check_backend("torch", precision)
        self.module, self.device = module.eval(), device
        if precision == "bf16" and device == "cpu" and not cpu_has_bf16():
            log.warning("%s: bf16 asked for, but this CPU has no native bf16 (%s); running fp32 (emulated bf16 "
                        "was 70x slower than fp32 here)", name, cpu_isa())
            precision = "fp32"
        self.precision = precision
        if precision == "bf16":
            self.module = self.module.to(memory_format=torch.channels_last)  # type: ignore[call-overload]

    def __call__(self, *inputs: np.ndarray) -> np.ndarray:
        xs = [torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)).to(self.device) for x in inputs]
        if self.precision == "bf16":
            xs = [x.contiguous(memory_format=torch.channels_last) for x in xs]
        ctx = torch.autocast(self.device.split(":")[0], dtype=torch.bfloat16) if self.precision == "bf16" \
            else contextlib.nullcontext()
        with torch.no_grad(), ctx:
            y = self.module(*xs)
        return y.float().cpu().numpy()


class OrtEngine(Engine):
    """ONNX Runtime's CPU provider on an exported model (``int8``: its calibrated QDQ model)."""

    backend = "onnxruntime"

    def __init__(self, model: Path, precision: str, name: str = "network") -> None:
        ort = require("onnxruntime")
        if precision == "bf16":
            log.warning("%s: onnxruntime's CPU provider has no bf16 convolutions; running fp32", name)
            precision = "fp32"
        self.precision = precision
        so = ort.SessionOptions()  # type: ignore[attr-defined]
        so.intra_op_num_threads = threads()
        so.inter_op_num_threads = 1
        so.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(model), so, providers=["CPUExecutionProvider"])  # type: ignore[attr-defined]
        except Exception as exc:  # onnxruntime raises its own classes, not exported in one place
            raise ConfigError(f"{model}: onnxruntime cannot load it: {str(exc).splitlines()[0][:300]}") from exc
        self.inputs = [i.name for i in self.session.get_inputs()]

    def __call__(self, *inputs: np.ndarray) -> np.ndarray:
        feed = {n: np.ascontiguousarray(x, dtype=np.float32) for n, x in zip(self.inputs, inputs)}
        return np.asarray(self.session.run(None, feed)[0], dtype=np.float32)


class OpenVinoEngine(Engine):
    """OpenVINO's CPU plugin on an exported model (``bf16``: its precision hint; ``int8``: the QDQ model)."""

    backend = "openvino"

    def __init__(self, model: Path, precision: str, name: str = "network") -> None:
        ov = require("openvino")
        core = ov.Core()  # type: ignore[attr-defined]
        caps = core.get_property("CPU", "OPTIMIZATION_CAPABILITIES")
        config: dict[str, object] = {"INFERENCE_NUM_THREADS": threads(), "PERFORMANCE_HINT": "LATENCY",
                                     "INFERENCE_PRECISION_HINT": "f32"}
        if precision == "bf16":
            if "BF16" in caps:
                config["INFERENCE_PRECISION_HINT"] = "bf16"
            else:
                log.warning("%s: bf16 asked for, but OpenVINO's CPU plugin reports no BF16 on this CPU (%s; it has "
                            "%s); running fp32", name, cpu_isa(), ", ".join(caps))
                precision = "fp32"
        self.precision = precision
        try:
            self.compiled = core.compile_model(str(model), "CPU", config)
        except RuntimeError as exc:
            raise ConfigError(f"{model}: openvino cannot compile it: {str(exc).splitlines()[0][:300]}") from exc
        self.request = self.compiled.create_infer_request()
        self.inputs = [p.get_any_name() for p in self.compiled.inputs]

    def __call__(self, *inputs: np.ndarray) -> np.ndarray:
        feed = {n: np.ascontiguousarray(x, dtype=np.float32) for n, x in zip(self.inputs, inputs)}
        out = self.request.infer(feed)
        return np.asarray(out[self.compiled.outputs[0]], dtype=np.float32)


def model_file(folder: Path, name: str, precision: str) -> Path:
    """The exported file of network ``name`` that ``precision`` runs: ``NAME.int8.onnx`` or ``NAME.onnx``."""
    return folder / (f"{name}.int8.onnx" if precision == "int8" else f"{name}.onnx")


def make_engine(module: torch.nn.Module, name: str, backend: str, precision: str, folder: Path | None,
                device: str = "cpu") -> Engine:
    """An engine for network ``name``: ``module`` itself on torch, else its export in ``folder``.

    Raises:
        ConfigError: unknown backend or precision; int8 on torch; a non-torch backend without an export
            folder, or without the file the precision needs; the backend's package not installed.
    """
    check_backend(backend, precision)
    if backend == "torch":
        return TorchEngine(module, precision, device, name)
    require(backend)
    if device != "cpu":
        raise ConfigError(f"backend {backend} runs on the CPU here; device {device} runs on backend torch")
    if folder is None:
        raise ConfigError(f"backend {backend} runs exported models: `thermalbench export` writes them, and the run "
                          "config's models key names their folder")
    f = model_file(folder, name, precision)
    if not f.is_file():
        why = " (export with --dataset: int8 is calibrated on training frames)" if precision == "int8" else ""
        raise ConfigError(f"{f}: no such file; {folder} holds no {precision} {name}{why}")
    return OrtEngine(f, precision, name) if backend == "onnxruntime" else OpenVinoEngine(f, precision, name)


def dense_grouped_convs(module: torch.nn.Module, max_group_channels: int = 8) -> torch.nn.Module:
    """A copy of ``module`` whose grouped convolutions of at most ``max_group_channels`` input channels per group
    are dense convolutions with block-diagonal weights: the same function (the other weights are zeros), which the
    CPU backends run faster than the grouped form (DepthNet's Selective Kernel branches at 640x480: OpenVINO int8
    2.11 frames/s against 1.42, ONNX Runtime int8 1.28 against 1.03, on 2 AVX2 cores)."""
    import copy

    from torch import nn

    out = copy.deepcopy(module)
    for parent in list(out.modules()):
        for name, c in list(parent.named_children()):
            if not isinstance(c, nn.Conv2d) or c.groups == 1 or c.in_channels // c.groups > max_group_channels:
                continue
            d = nn.Conv2d(c.in_channels, c.out_channels, c.kernel_size, c.stride, c.padding, c.dilation, 1,  # type: ignore[arg-type]
                          c.bias is not None, c.padding_mode)
            w = torch.zeros_like(d.weight)
            ci, co = c.in_channels // c.groups, c.out_channels // c.groups
            for k in range(c.groups):
                w[k * co:(k + 1) * co, k * ci:(k + 1) * ci] = c.weight.detach()[k * co:(k + 1) * co]
            d.weight.data = w
            if c.bias is not None and d.bias is not None:
                d.bias.data = c.bias.detach().clone()
            setattr(parent, name, d)
    return out.eval()


def export_onnx(module: torch.nn.Module, example: Sequence[torch.Tensor], names: Sequence[str], out: Path) -> None:
    """``module`` traced at ``example``'s shapes to ONNX (opset 17, fixed shapes), written to ``out`` atomically;
    its small grouped convolutions are exported dense (:func:`dense_grouped_convs`)."""
    from thermalbench.fileio import atomic_path

    module = dense_grouped_convs(module.eval())
    with atomic_path(out) as tmp, warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # the TorchScript exporter warns of itself and of traced shape checks
        torch.onnx.export(module, tuple(example), str(tmp), dynamo=False, input_names=list(names),
                          output_names=["output"], opset_version=OPSET, do_constant_folding=True)


def quantize_int8(model: Path, out: Path, batches: Iterable[dict[str, np.ndarray]], only: str | None = None) -> None:
    """A static int8 QDQ model of ``model`` (activations uint8, weights int8 per channel) calibrated on
    ``batches`` (input name -> float32 array), written to ``out`` atomically; with ``only``, the nodes whose
    names start with it are quantised and the others stay fp32.

    The weights use 7 of their 8 bits (``reduce_range``): ONNX Runtime's u8s8 kernels on CPUs without VNNI
    (AVX2, AVX-512F) can saturate their 16-bit intermediate sums with full-range weights. Measured on DepthNet
    of a cpu-small checkpoint, the mean relative depth difference from fp32 over 60 frames: 2.6 % full range,
    1.1 % reduced (onnxruntime; openvino 1.7 % and 0.9 %), 0.17 % reduced with the encoder alone quantised.

    Raises:
        ConfigError: onnxruntime (its quantisation tool) is not installed, or no calibration batch.
    """
    require("onnxruntime")
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    from thermalbench.fileio import atomic_path

    data = list(batches)
    if not data:
        raise ConfigError(f"{model}: no calibration frames for int8")

    class Reader(CalibrationDataReader):  # type: ignore[misc]
        def __init__(self) -> None:
            self.it = iter(data)

        def get_next(self) -> dict[str, np.ndarray] | None:
            return next(self.it, None)

    with tempfile.TemporaryDirectory(prefix=".quant-", dir=out.parent) as work, atomic_path(out) as tmp:
        pre = Path(work) / "pre.onnx"  # shape-inferred and folded, what the quantiser takes
        quant_pre_process(str(model), str(pre), skip_symbolic_shape=True)
        exclude = []
        if only is not None:
            import onnx

            exclude = [n.name for n in onnx.load(str(pre)).graph.node if not n.name.startswith(only)]
        quantize_static(str(pre), str(tmp), Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                        reduce_range=True, activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                        nodes_to_exclude=exclude)


def relative_difference(y: np.ndarray, ref: np.ndarray) -> float:
    """``||y - ref|| / ||ref||`` (0 for two zero arrays)."""
    den = float(np.linalg.norm(ref))
    num = float(np.linalg.norm(np.asarray(y, np.float64) - np.asarray(ref, np.float64)))
    return num / den if den else num


__all__ = ["BACKENDS", "EXTRAS", "PRECISIONS", "TOLERANCE", "Engine", "OpenVinoEngine", "OrtEngine",
           "TorchEngine", "backend_version", "cpu_has_bf16", "cpu_isa", "dense_grouped_convs", "export_onnx", "make_engine", "model_file",
           "quantize_int8", "relative_difference", "require"]
