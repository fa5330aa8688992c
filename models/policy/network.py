"""The student policy (paper Section 3.2): RGB images, attitude and heading to three candidate paths.

A pure ``nn.Module``: no I/O, no losses, no terrain. It reads in build order:

1. **Depth branch.** The forward and the tilted RGB image each go through one ResNet encoder.
   The two images *share* the encoder's weights: they are the same modality from the same
   airframe, sharing halves the parameters (the ``lite`` checkpoint must stay under 20 MB) and
   one batched pass is faster on a CPU; the fusion convolution still tells them apart, because
   the pair is concatenated in a fixed order (forward first). The outputs of the four stages
   are concatenated pairwise and reduced back to one image's width by a 1x1 convolution
   (fused features 1–4). A decoder of five blocks (2x2 transposed convolution, ReLU, 3x3
   convolution, ReLU) starts from fused feature 4 and concatenates fused features 3, 2, 1 as it
   goes up; a 3x3 convolution reads out the forward log depth, scaled like the dataset
   (``log(depth_m) / 10``).
2. **Planning branch.** A second ResNet (its own weights) takes 7 channels — both RGB images
   and the estimated log depth — and is global-average-pooled (the fully connected layer
   removed). Attitude (roll, pitch) and the
   scaled heading go through an MLP; both are concatenated and an MLP produces, for each of M
   modes, N_T waypoints, a collision cost and a terrain elevation per waypoint.

Output frames (docs/method.md):

- Waypoints are in the vehicle's *yaw frame* (origin at the vehicle, x along its yaw, y left,
  z up, metres); ``world = position + Rz(yaw) @ waypoint``. The network predicts *offsets*
  from a straight, level prior: ``waypoint_k = (k * d, 0, 0) + d * raw_k`` with d the label
  spacing (10 m), so an untrained network already flies straight ahead at the sample spacing
  and its raw outputs stay of order one.
- The elevation head predicts ``Elevation(x_k, y_k) - z_vehicle`` at each predicted waypoint,
  in metres (raw output times d): relative to the vehicle, like everything it sees, so the
  prediction does not depend on the terrain's datum.
- The collision cost is one unscaled number per mode (labels lie in [0, 4]).

Image height and width must be multiples of 32 (the encoder downsamples five times).
"""

from __future__ import annotations

import sys

import torch

if not torch.cuda.is_available():
    # triton, torch's GPU kernel compiler (useless without CUDA), segfaults when it is imported
    # after a MuJoCo EGL context exists in the process, and torchvision imports it: a policy
    # loaded after a TerrainRenderer was made would crash the process. Keep it out.
    sys.modules.setdefault("triton", None)  # type: ignore[arg-type]  # None there makes `import triton` fail: the way to block a module

import torchvision  # noqa: E402
from torch import Tensor, nn  # noqa: E402
from torchvision.models.resnet import BasicBlock, conv1x1  # noqa: E402

from terrains.camera import CameraConfig  # noqa: E402
from terrains.errors import NoeError  # noqa: E402

from ..config import NoeConfig, PolicyConfig  # noqa: E402
from .output import PolicyOutput as PolicyOutput  # noqa: E402

RESNET50_CHANNELS = (256, 512, 1024, 2048)
"""Output channels of torchvision ResNet50's four stages."""


def _narrow_stage(in_channels: int, out_channels: int, blocks: int, stride: int) -> nn.Sequential:
    """A ResNet stage of torchvision ``BasicBlock``s at any width (torchvision's ResNet fixes 64-512)."""
    downsample = None
    if stride != 1 or in_channels != out_channels:
        downsample = nn.Sequential(conv1x1(in_channels, out_channels, stride), nn.BatchNorm2d(out_channels))
    layers = [BasicBlock(in_channels, out_channels, stride, downsample)]
    layers += [BasicBlock(out_channels, out_channels) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)


class ResNetEncoder(nn.Module):
    """A ResNet trunk that returns the outputs of its four stages (strides 4, 8, 16, 32)."""

    def __init__(self, in_channels: int, config: PolicyConfig) -> None:
        super().__init__()
        if config.encoder == "resnet50":
            net = torchvision.models.resnet50(weights=None)
            if in_channels != 3:
                net.conv1 = nn.Conv2d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
            self.stem = nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool)
            self.stages = nn.ModuleList([net.layer1, net.layer2, net.layer3, net.layer4])
            self.channels: tuple[int, ...] = RESNET50_CHANNELS
        else:
            w = config.widths
            self.stem = nn.Sequential(
                nn.Conv2d(in_channels, w[0], kernel_size=7, stride=2, padding=3, bias=False),
                nn.BatchNorm2d(w[0]),
                nn.ReLU(inplace=True),
                nn.MaxPool2d(kernel_size=3, stride=2, padding=1),
            )
            ins = (w[0], *w[:3])
            self.stages = nn.ModuleList(
                _narrow_stage(ins[k], w[k], config.blocks[k], 1 if k == 0 else 2) for k in range(4)
            )
            self.channels = tuple(w)

    def forward(self, x: Tensor) -> list[Tensor]:
        x = self.stem(x)  # (B, C0, H/4, W/4)
        features = []
        for stage in self.stages:
            x = stage(x)
            features.append(x)  # (B, C_k, H/2^(k+2), W/2^(k+2))
        return features


class DecoderBlock(nn.Sequential):
    """Upsample by 2: transposed convolution, ReLU, convolution, ReLU."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__(
            nn.ConvTranspose2d(in_channels, out_channels, kernel_size=2, stride=2),
            nn.ReLU(inplace=True),
            nn.Conv2d(out_channels, out_channels, kernel_size=3, padding=1),
            nn.ReLU(inplace=True),
        )


class DepthBranch(nn.Module):
    """Two RGB images to the forward log depth, through fused multi-scale features."""

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        self.encoder = ResNetEncoder(3, config)
        c1, c2, c3, c4 = self.encoder.channels
        self.fuse = nn.ModuleList(nn.Conv2d(2 * c, c, kernel_size=1) for c in self.encoder.channels)
        c5 = max(c1 // 2, 8)
        c6 = max(c1 // 4, 8)
        self.decoder = nn.ModuleList(
            [DecoderBlock(c4, c3), DecoderBlock(2 * c3, c2), DecoderBlock(2 * c2, c1),
             DecoderBlock(2 * c1, c5), DecoderBlock(c5, c6)]
        )
        self.readout = nn.Conv2d(c6, 1, kernel_size=3, padding=1)

    def forward(self, rgb_forward: Tensor, rgb_tilted: Tensor) -> Tensor:
        B = rgb_forward.shape[0]
        features = self.encoder(torch.cat([rgb_forward, rgb_tilted], dim=0))  # shared weights, (2B, ...)
        fused = [fuse(torch.cat([f[:B], f[B:]], dim=1)) for fuse, f in zip(self.fuse, features, strict=True)]
        x = self.decoder[0](fused[3])  # (B, C3, H/16, W/16)
        x = self.decoder[1](torch.cat([x, fused[2]], dim=1))  # (B, C2, H/8, W/8)
        x = self.decoder[2](torch.cat([x, fused[1]], dim=1))  # (B, C1, H/4, W/4)
        x = self.decoder[3](torch.cat([x, fused[0]], dim=1))  # (B, C5, H/2, W/2)
        x = self.decoder[4](x)  # (B, C6, H, W)
        with torch.autocast(x.device.type, enabled=False):  # log depth / 10 needs more than bfloat16's 8 bits
            return self.readout(x.float())  # (B, 1, H, W)


class StudentPolicy(nn.Module):
    """The student network; see the module docstring for its frames and scales."""

    def __init__(self, config: PolicyConfig, camera: CameraConfig, n_waypoints: int,
                 spacing_m: float = 10.0) -> None:
        super().__init__()
        if camera.height % 32 or camera.width % 32:
            raise NoeError(f"image size {camera.width}x{camera.height} must be a multiple of 32 both ways")
        self.config = config
        self.n_waypoints = n_waypoints
        self.spacing_m = float(spacing_m)
        M, N, h = config.n_modes, n_waypoints, config.mlp_hidden
        self.depth = DepthBranch(config)
        self.planner_encoder = ResNetEncoder(7, config)
        self.planner_pool = nn.AdaptiveAvgPool2d(1)
        self.pose_mlp = nn.Sequential(
            nn.Linear(config.attitude_dim + 3, h), nn.ReLU(inplace=True), nn.Linear(h, h), nn.ReLU(inplace=True)
        )
        self.head = nn.Sequential(
            nn.Linear(self.planner_encoder.channels[-1] + h, h), nn.ReLU(inplace=True),
            nn.Linear(h, M * (3 * N + 1 + N)),
        )
        steps = torch.arange(1, N + 1, dtype=torch.float32) * self.spacing_m
        prior = torch.zeros(N, 3)
        prior[:, 0] = steps
        self.register_buffer("prior", prior, persistent=False)  # (N_T, 3) straight and level

    def forward(self, rgb_forward: Tensor, rgb_tilted: Tensor, attitude: Tensor, heading: Tensor,
                log_depth: Tensor | None = None) -> PolicyOutput:
        """Images (B, 3, H, W) in [0, 1], attitude (B, 2) radians, heading (B, 3) yaw frame / 100;
        ``log_depth`` (B, 1, H, W), when given, stands in for the depth branch's output (a frozen
        branch's prediction, which the training loop computes once per sample)."""
        B, M, N = rgb_forward.shape[0], self.config.n_modes, self.n_waypoints
        if log_depth is None:
            log_depth = self.depth(rgb_forward, rgb_tilted)  # (B, 1, H, W)
        x = torch.cat([rgb_forward, rgb_tilted, log_depth], dim=1)  # (B, 7, H, W)
        visual = self.planner_pool(self.planner_encoder(x)[-1].float()).flatten(1)  # (B, C4)
        with torch.autocast(x.device.type, enabled=False):  # metres of waypoints: float32 under any autocast
            pose = self.pose_mlp(torch.cat([attitude, heading], dim=1))  # (B, h)
            raw = self.head(torch.cat([visual, pose], dim=1)).view(B, M, 3 * N + 1 + N)
        waypoints = self.prior + self.spacing_m * raw[..., : 3 * N].reshape(B, M, N, 3)  # (B, M, N, 3)
        cost = raw[..., 3 * N]  # (B, M)
        elevation = self.spacing_m * raw[..., 3 * N + 1 :]  # (B, M, N)
        return PolicyOutput(log_depth, waypoints, cost, elevation)


def build_policy(config: NoeConfig) -> StudentPolicy:
    """The policy a whole configuration describes (the factory checkpoints and training use)."""
    return StudentPolicy(config.policy, config.camera, config.data.n_waypoints, config.data.spacing_m)


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
