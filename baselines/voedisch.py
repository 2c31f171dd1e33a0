"""``voedisch``: CL-SLAM's loop closure (Voedisch et al.), composed with a learned odometry (default: the
``sc-sfmlearner`` PoseNet), so that the loop table compares it with DarkSLAM's LoopNet on the same odometry.

As CL-SLAM does it: a global descriptor per frame (MobileNetV3-small features, average-pooled, L2-normalised:
576-d), an inner-product search of the earlier frames outside an exclusion window (250 frames), the best
candidate accepted when its cosine similarity exceeds 0.99, a query every 5th frame and none within 150 frames
of the last closure; the loop edge is the odometry PoseNet's relative pose between the current frame and the
match, without geometric verification; an SE(3) pose graph (gtsam, Levenberg-Marquardt) with odometry
information ``inv(diag(1, 1, 0.1, 1, 1, 0.1))`` and loop information half of it, no robust kernel.
CL-SLAM searches the top 100 by inner product and keeps the best; keeping the best of all is the same.

The original descriptor has ImageNet weights, which cannot be downloaded here: ``descriptor_checkpoint`` takes
a local torchvision ``mobilenet_v3_small`` state dict; without one the network is randomly initialised
(``descriptor_seed``), and ``meta.yaml`` and ``run.json`` say so.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from baselines.method import Method, Preset
from baselines.slam.loopsearch import LoopSearchConfig
from thermalbench.dataset import Sequence
from thermalbench.errors import ConfigError
from thermalbench.harness.writer import SubmissionSequence

if TYPE_CHECKING:
    from baselines.darkslam.run import SlamRunner

log = logging.getLogger(__name__)

ODOMETRIES = ("sc-sfmlearner", "darkslam", "darkslam-no-eca", "darkslam-no-ska")  # PoseNets SlamRunner loads
ODOMETRY_INFORMATION = (1.0, 1.0, 10.0, 1.0, 1.0, 10.0)  # inv(diag(1, 1, 0.1, 1, 1, 0.1))
LOOP_INFORMATION_FACTOR = 0.5


@dataclass(frozen=True)
class VoedischConfig:
    weights: str | None = None  # the odometry's run folder (`thermalbench train sc-sfmlearner`)
    odometry: str = "sc-sfmlearner"  # the method that trained those weights
    descriptor_checkpoint: str | None = None  # a torchvision mobilenet_v3_small state dict; none: random init
    descriptor_seed: int = 0
    threshold: float = 0.99
    exclusion_frames: int = 250
    suspension_frames: int = 150
    query_every: int = 5
    depth_every: int = 0  # the odometry's depth for every N-th frame (0: none)
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.odometry not in ODOMETRIES:
            raise ConfigError(f"voedisch: odometry must be one of {', '.join(ODOMETRIES)}, got {self.odometry!r}")
        if not -1.0 <= self.threshold <= 1.0:
            raise ConfigError(f"voedisch: threshold is a cosine similarity in [-1, 1], got {self.threshold}")
        if self.query_every < 1 or self.exclusion_frames < 0 or self.suspension_frames < 0 or self.depth_every < 0:
            raise ConfigError("voedisch: query_every >= 1 and non-negative frame counts are required")


def search_config(c: VoedischConfig) -> LoopSearchConfig:
    """CL-SLAM's search as a :class:`LoopSearchConfig`: a query every ``query_every`` frames against the earlier
    queries outside ``exclusion_frames``, ``threshold``, ``suspension_frames`` after a closure."""
    return LoopSearchConfig(c.query_every, c.exclusion_frames, c.suspension_frames, c.threshold)


class Voedisch(Method):
    name = "voedisch"
    display_name = "Voedisch et al."  # the paper's loop table row
    summary = ("CL-SLAM's loop closure (MobileNetV3-small descriptor, cosine search, PoseNet loop edges, SE(3) "
               "pose graph) on a learned odometry")
    inputs = frozenset({"thermal"})
    tasks = frozenset({"trajectory", "depth", "loops"})
    Config = VoedischConfig
    presets = {"paper": Preset(VoedischConfig(), "Voedisch et al.",
                               "CL-SLAM's settings on the sc-sfmlearner PoseNet (needs --weights)")}

    def __init__(self, config: VoedischConfig) -> None:
        super().__init__(config)
        self._runner: SlamRunner | None = None
        self._descriptor: Any = None

    def _descriptor_net(self) -> Any:
        import torch

        from baselines.nn.mobilenet import MobileNetV3Small, load_torchvision_checkpoint

        torch.manual_seed(self.config.descriptor_seed)
        net = MobileNetV3Small()
        if self.config.descriptor_checkpoint is not None:
            load_torchvision_checkpoint(net, self.config.descriptor_checkpoint)
        return net.to(self.config.device).eval()

    def prepare(self) -> None:
        """Load the odometry's networks and the descriptor.

        Raises:
            ConfigError: no odometry weights, weights of another method, a descriptor checkpoint that is not
                MobileNetV3-small's.
        """
        import torch

        from baselines.darkslam.config import SlamConfig
        from baselines.darkslam.run import LoopClosure, SlamRunner
        from baselines.nn.mobilenet import global_descriptor
        from baselines.slam.posegraph import PoseGraphConfig

        c = self.config
        if c.weights is None:
            raise ConfigError(f"voedisch needs the odometry's weights (--weights: a `thermalbench train {c.odometry}` "
                              "run folder)")
        net = self._descriptor_net()
        self._descriptor = net

        def embed(raw: NDArray[np.float32]) -> NDArray[np.float64]:
            with torch.no_grad():
                x = torch.from_numpy(np.ascontiguousarray(raw, np.float32)).reshape(1, 1, *raw.shape[-2:]).to(c.device)
                return global_descriptor(net, x)[0].double().cpu().numpy()

        loops = LoopClosure(embed, search_config(c),
                            PoseGraphConfig.from_information(ODOMETRY_INFORMATION, LOOP_INFORMATION_FACTOR),
                            [Path(c.descriptor_checkpoint)] if c.descriptor_checkpoint else [])
        self._runner = SlamRunner(SlamConfig(weights=c.weights, loop_closure=False, depth_every=c.depth_every,
                                             device=c.device), c.odometry, loops)

    def _ready(self) -> SlamRunner:
        if self._runner is None:
            self.prepare()
        if self._runner is None:
            raise ConfigError("voedisch: prepare() did not load the odometry")
        return self._runner

    def run(self, sequence: Sequence, writer: SubmissionSequence) -> None:
        self._ready().run(sequence, writer)

    def embed_keyframes(self, sequence: Sequence) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Every ``query_every``-th frame and its descriptor ``(K, 576)`` (for ``calibrate-loops``)."""
        runner = self._ready()
        frames = runner.frames(sequence)
        keys = np.arange(0, len(sequence), self.config.query_every, dtype=np.int64)
        loops = runner.loops
        if loops is None:
            raise ConfigError("voedisch: the runner has no loop closure")
        return keys, np.stack([loops.embed(frames.frame(int(i))) for i in keys])

    def weight_files(self) -> list[Path]:
        return list(self._runner.files) if self._runner is not None else []

    def hardware(self) -> str:
        import torch

        return f"{self.config.device} (torch {torch.__version__})"

    def input_resolution(self) -> str | None:
        r = self._runner
        return f"{r.train_cfg.width}x{r.train_cfg.height}" if r is not None else None

    def precision(self) -> str:
        return "float32"

    def run_display_name(self) -> str:
        own = self.config.odometry == "sc-sfmlearner"  # the default: the row of the paper's loop table
        return self.display_name if own else f"{self.display_name} on the {self.config.odometry} PoseNet"

    def describe(self) -> str:
        c = self.config
        weights = (f"ImageNet checkpoint {Path(c.descriptor_checkpoint).name}" if c.descriptor_checkpoint else
                   f"randomly initialised (seed {c.descriptor_seed}: no ImageNet weights given)")
        return f"{self.summary}; odometry {c.odometry}; descriptor {weights}; threshold {c.threshold}"

    def sequence_record(self, name: str) -> dict[str, Any]:
        c = self.config
        return {"descriptor": "imagenet-checkpoint" if c.descriptor_checkpoint else f"random-init seed {c.descriptor_seed}"}

    def notes(self) -> list[str]:
        return [f"{self._runner.loops_found} loop closures"] if self._runner is not None else []


__all__ = ["Voedisch", "VoedischConfig", "search_config"]
