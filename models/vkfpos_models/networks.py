"""The VKFPos networks: one shared encoder, an APR head and an RPR head.

Encoder: a ResNet backbone (ResNet34 or ResNet18 with torchvision's state_dict
key names, so an ImageNet checkpoint such as ``resnet34-b627a593.pth`` loads by
name, or a small CPU-friendly backbone), global average pooling (optionally
with coordinate moments, see :class:`MomentPooling`), a linear
projection to the feature size and AtLoc's non-local self-attention block.
Heads: four fully connected layers each, for the mean translation, the mean
rotation (rotation vector), and the log-variances of translation and rotation
(one per block). The APR head reads one frame's feature, the RPR head the
concatenated features of two frames.
"""

import torch
from torch import nn
from torch.nn import functional as F

BACKBONES = ("tiny", "resnet18", "resnet34")


class BasicBlock(nn.Module):
    """torchvision's ResNet BasicBlock, with the same attribute names."""

    expansion = 1

    def __init__(self, inplanes, planes, stride=1, downsample=None):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = downsample

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet(nn.Module):
    """ResNet up to global average pooling (no fc), torchvision's module names.

    Parameters
    ----------
    layers : sequence of 4 ints
        Blocks per stage: (2, 2, 2, 2) is ResNet18, (3, 4, 6, 3) ResNet34.
    widths : sequence of 4 ints
        Channels per stage; (64, 128, 256, 512) as torchvision.
    stem : int
        Channels of the first convolution (64 as torchvision).
    """

    def __init__(self, layers, widths=(64, 128, 256, 512), stem=64):
        super().__init__()
        self.inplanes = stem
        self.conv1 = nn.Conv2d(3, stem, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(stem)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.layer1 = self._make_layer(widths[0], layers[0], 1)
        self.layer2 = self._make_layer(widths[1], layers[1], 2)
        self.layer3 = self._make_layer(widths[2], layers[2], 2)
        self.layer4 = self._make_layer(widths[3], layers[3], 2)
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.out_channels = widths[3]
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def _make_layer(self, planes, blocks, stride):
        downsample = None
        if stride != 1 or self.inplanes != planes:
            downsample = nn.Sequential(
                nn.Conv2d(self.inplanes, planes, 1, stride, bias=False),
                nn.BatchNorm2d(planes),
            )
        layers = [BasicBlock(self.inplanes, planes, stride, downsample)]
        self.inplanes = planes
        layers += [BasicBlock(planes, planes) for _ in range(1, blocks)]
        return nn.Sequential(*layers)

    def forward(self, x):
        """Feature map (N, C, h, w) before pooling."""
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


def make_backbone(name):
    """A backbone by name: "resnet34", "resnet18" (torchvision layouts) or "tiny" (for CPUs)."""
    if name == "resnet34":
        return ResNet((3, 4, 6, 3))
    if name == "resnet18":
        return ResNet((2, 2, 2, 2))
    if name == "tiny":
        return ResNet((1, 1, 1, 1), widths=(24, 48, 96, 192), stem=24)
    raise ValueError(f"unknown backbone {name!r}; choose one of {', '.join(BACKBONES)}")


def load_pretrained(backbone, path):
    """Load a torchvision ImageNet checkpoint into a ResNet backbone by key name (fc is ignored).

    The file is read with ``torch.load(weights_only=True)``: it cannot run code.
    Returns the list of backbone keys the checkpoint did not provide.
    """
    state = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(state, dict) and "state_dict" in state:
        state = state["state_dict"]
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    own = backbone.state_dict()
    unexpected = sorted(set(state) - set(own))
    if unexpected:
        raise ValueError(f"{path}: keys that this backbone does not have, e.g. {unexpected[:3]}")
    mismatched = [k for k, v in state.items() if own[k].shape != v.shape]
    if mismatched:
        raise ValueError(f"{path}: shape mismatch for {mismatched[:3]} (is it the same ResNet depth?)")
    result = backbone.load_state_dict(state, strict=False)
    return list(result.missing_keys)


class AttentionBlock(nn.Module):
    """AtLoc's non-local self-attention on a feature vector (Wang et al. 2020, Eq. (2)-(4)).

    The C-dim feature is embedded by three linear maps into C/8 values each,
    attention weights softmax(theta phi^T) mix the g values, and a last linear
    map adds the result back to the input (residual).
    """

    def __init__(self, channels):
        super().__init__()
        inner = max(1, channels // 8)
        self.g = nn.Linear(channels, inner)
        self.theta = nn.Linear(channels, inner)
        self.phi = nn.Linear(channels, inner)
        self.W = nn.Linear(inner, channels)

    def forward(self, x):
        g = self.g(x).unsqueeze(2)  # (N, C/8, 1)
        theta = self.theta(x).unsqueeze(2)  # (N, C/8, 1)
        phi = self.phi(x).unsqueeze(1)  # (N, 1, C/8)
        attention = F.softmax(theta @ phi, dim=-1)  # (N, C/8, C/8)
        y = (attention @ g).squeeze(2)  # (N, C/8)
        return x + self.W(y)


POOLINGS = ("average", "moments")


class MomentPooling(nn.Module):
    """Global average pooling of the activations and of the activations weighted by the pixel coordinates.

    Returns (N, 3C): the mean of x, of x u and of x v over the map, with u, v in
    [-1, 1] across its width and height. Plain average pooling is nearly blind to
    small image shifts; the first moments move with them, which is what a
    relative pose head needs to see small motions.
    """

    def forward(self, x):
        h, w = x.shape[-2:]
        u = torch.linspace(-1.0, 1.0, w, dtype=x.dtype, device=x.device).view(1, 1, 1, w)
        v = torch.linspace(-1.0, 1.0, h, dtype=x.dtype, device=x.device).view(1, 1, h, 1)
        return torch.cat((x.mean(dim=(2, 3)), (x * u).mean(dim=(2, 3)), (x * v).mean(dim=(2, 3))), dim=1)


THUMBNAIL = (24, 32)
"""Size (h, w) of the grey thumbnails the motion features compare."""


class GreyThumbnail(nn.Module):
    """image (N, 3, H, W) -> (N, h w): the grey image averaged down to ``shape`` = (h, w), zero mean and unit RMS.

    Normalizing each thumbnail makes it blind to the brightness of the light;
    H and W must be multiples of h and w (exact average pooling, as exported).
    """

    def __init__(self, shape=THUMBNAIL):
        super().__init__()
        self.shape = tuple(shape)

    def forward(self, image):
        grey = F.adaptive_avg_pool2d(image.mean(dim=1, keepdim=True), self.shape)
        grey = grey - grey.mean(dim=(2, 3), keepdim=True)
        return torch.flatten(grey / torch.sqrt((grey**2).mean(dim=(2, 3), keepdim=True) + 1e-6), 1)


class LucasKanadeFlow(nn.Module):
    """Two thumbnails (N, h w) -> the image motion between them, region by region (N, 3 R).

    Over each region of the ``grids`` it solves the Lucas-Kanade normal equations
    [[Ixx, Ixy], [Ixy, Iyy]] (u, v) = -(Ixt, Iyt), with spatial gradients of the
    mean of both images and It their difference, and returns u, v (thumbnail
    pixels) and log det of the structure tensor (how well the region constrains
    them). No parameters: it hands the RPR head the sub-pixel motion that
    globally pooled features cannot show.
    """

    def __init__(self, shape=THUMBNAIL, grids=((3, 4), (6, 8)), eps=1e-3):
        super().__init__()
        h, w = shape
        for gh, gw in grids:
            if h % gh or w % gw:
                raise ValueError(f"grid {gh}x{gw} does not divide the thumbnail {h}x{w}")
        self.shape, self.grids, self.eps = (h, w), tuple(grids), eps
        self.out_features = 3 * sum(gh * gw for gh, gw in grids)

    def forward(self, a, b):
        h, w = self.shape
        a, b = a.view(-1, 1, h, w), b.view(-1, 1, h, w)
        mean = F.pad(0.5 * (a + b), (1, 1, 1, 1), mode="replicate")
        gx = 0.5 * (mean[:, :, 1:-1, 2:] - mean[:, :, 1:-1, :-2])
        gy = 0.5 * (mean[:, :, 2:, 1:-1] - mean[:, :, :-2, 1:-1])
        gt = b - a
        products = torch.cat((gx * gx, gy * gy, gx * gy, gx * gt, gy * gt), dim=1)
        out = []
        for gh, gw in self.grids:
            xx, yy, xy, xt, yt = F.avg_pool2d(products, (h // gh, w // gw)).flatten(2).unbind(1)
            det = xx * yy - xy * xy + self.eps
            out += [-(yy * xt - xy * yt) / det, -(xx * yt - xy * xt) / det, torch.log(det)]
        return torch.cat(out, dim=1)


class Encoder(nn.Module):
    """image (N, 3, H, W) -> feature (N, D): backbone, global pooling, projection, attention.

    ``pooling="average"`` is the paper's global average pooling; ``"moments"``
    adds the coordinate-weighted averages of :class:`MomentPooling`. With
    ``motion=True`` the feature also carries the frame's :class:`GreyThumbnail`
    (D = feature_dim + h w), which the RPR head compares between frames.
    """

    def __init__(self, backbone="tiny", feature_dim=256, pooling="average", motion=False):
        super().__init__()
        if pooling not in POOLINGS:
            raise ValueError(f"unknown pooling {pooling!r}; choose one of {', '.join(POOLINGS)}")
        self.backbone = make_backbone(backbone)
        self.pool = MomentPooling() if pooling == "moments" else nn.AdaptiveAvgPool2d(1)
        pooled = self.backbone.out_channels * (3 if pooling == "moments" else 1)
        self.project = nn.Linear(pooled, feature_dim)
        self.attention = AttentionBlock(feature_dim)
        self.thumbnail = GreyThumbnail() if motion else None
        self.feature_dim = feature_dim

    def forward(self, image):
        pooled = torch.flatten(self.pool(self.backbone(image)), 1)
        feature = self.attention(F.relu(self.project(pooled)))
        if self.thumbnail is None:
            return feature
        return torch.cat((feature, self.thumbnail(image)), dim=1)


class PoseHead(nn.Module):
    """Four fully connected heads: translation (3), rotation (3), log-variances (1 + 1).

    ``rotation_scale`` (a buffer, rad) is the unit of the rotation layer's
    output: the head returns ``scale * rotation(x)`` and adds ``2 log scale`` to
    the rotation log-variance, so the outputs are in radians while the layer
    works at unit scale (the per-frame rotations of an RPR are a few
    milliradians, too small to learn unscaled next to normalized translations).
    """

    def __init__(self, in_features, dropout=0.5, rotation_scale=1.0):
        super().__init__()
        self.dropout = nn.Dropout(dropout)
        self.translation = nn.Linear(in_features, 3)
        self.rotation = nn.Linear(in_features, 3)
        self.log_var_translation = nn.Linear(in_features, 1)
        self.log_var_rotation = nn.Linear(in_features, 1)
        self.register_buffer("rotation_scale", torch.tensor(float(rotation_scale)))

    def forward(self, x):
        x = self.dropout(x)
        pose = torch.cat((self.translation(x), self.rotation_scale * self.rotation(x)), dim=1)
        log_rotation = self.log_var_rotation(x) + 2.0 * torch.log(self.rotation_scale)
        log_var = torch.cat((self.log_var_translation(x), log_rotation), dim=1)
        return pose, log_var


class APRHead(nn.Module):
    """feature (N, D) -> pose (N, 6), log_var (N, 2) of T_wc (translation normalized); reads the first feature_dim."""

    def __init__(self, feature_dim, dropout=0.5):
        super().__init__()
        self.feature_dim = feature_dim
        self.head = PoseHead(feature_dim, dropout)

    def forward(self, feature):
        return self.head(feature[:, : self.feature_dim])


class RPRHead(nn.Module):
    """(feature_prev, feature_curr) -> relative pose of the current frame in the previous one.

    The concatenated global features go through one fully connected layer; with
    ``motion=True`` the :class:`LucasKanadeFlow` of the two frames' thumbnails
    goes through another, and a third mixes both before the head: image motion
    means a translation only together with the depth of the scene, which the
    global features know.
    """

    def __init__(self, feature_dim, dropout=0.5, motion=False):
        super().__init__()
        self.feature_dim = feature_dim
        self.fuse = nn.Linear(2 * feature_dim, feature_dim)
        self.flow = LucasKanadeFlow() if motion else None
        if motion:
            self.motion = nn.Linear(self.flow.out_features, feature_dim)
            self.mix = nn.Linear(2 * feature_dim, feature_dim)
        self.head = PoseHead(feature_dim, dropout)

    def forward(self, feature_prev, feature_curr):
        d = self.feature_dim
        x = F.relu(self.fuse(torch.cat((feature_prev[:, :d], feature_curr[:, :d]), dim=1)))
        if self.flow is not None:
            motion = F.relu(self.motion(self.flow(feature_prev[:, d:], feature_curr[:, d:])))
            x = F.relu(self.mix(torch.cat((x, motion), dim=1)))
        return self.head(x)


class VKFPosNet(nn.Module):
    """The shared encoder with both heads."""

    def __init__(self, backbone="tiny", feature_dim=256, dropout=0.5, pooling="average", motion=False):
        super().__init__()
        self.encoder = Encoder(backbone, feature_dim, pooling, motion)
        self.apr_head = APRHead(feature_dim, dropout)
        self.rpr_head = RPRHead(feature_dim, dropout, motion)
        self.config = {
            "backbone": backbone,
            "feature_dim": feature_dim,
            "dropout": dropout,
            "pooling": pooling,
            "motion": motion,
        }

    def forward(self, image_prev, image_curr):
        """APR outputs of both frames and the RPR output of the pair."""
        f_prev, f_curr = self.encoder(image_prev), self.encoder(image_curr)
        return self.apr_head(f_prev), self.apr_head(f_curr), self.rpr_head(f_prev, f_curr)
