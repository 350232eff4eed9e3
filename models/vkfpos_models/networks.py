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
        return self.stages(x)[-1]

    def stages(self, x):
        """The maps of the last three stages: strides 8, 16 and 32."""
        x = self.layer1(self.maxpool(self.relu(self.bn1(self.conv1(x)))))
        eighth = self.layer2(x)
        sixteenth = self.layer3(eighth)
        return eighth, sixteenth, self.layer4(sixteenth)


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


MOTION_LAYERS = ("none", "thumbnail", "direct")
"""What the RPR head compares between the frames: nothing but the global features, Lucas-Kanade on grey
thumbnails (:class:`LucasKanadeFlow`), or direct photometric alignment with a predicted inverse depth
(:class:`vkfpos_models.direct_motion.PhotometricMotion`)."""

DEPTH_STRIDE = 8
"""The inverse-depth map of the direct motion layer is predicted at 1/8 of the image size."""


def motion_layer(motion):
    """The motion layer's name from ``motion`` (a name, or a bool as older configurations store it)."""
    if motion is True or motion is False:
        return "thumbnail" if motion else "none"
    if motion not in MOTION_LAYERS:
        raise ValueError(f"unknown motion layer {motion!r}; choose one of {', '.join(MOTION_LAYERS)}")
    return motion


def grey_image(image):
    """image (N, 3, H, W) -> (N, 1, H, W): the channels' mean, zero mean and unit RMS per image (blind to the
    light's brightness)."""
    grey = image.mean(dim=1, keepdim=True)
    grey = grey - grey.mean(dim=(2, 3), keepdim=True)
    return grey / torch.sqrt((grey**2).mean(dim=(2, 3), keepdim=True) + 1e-6)


class InverseDepth(nn.Module):
    """The backbone's stride-8 and stride-16 maps -> inverse depth (N, 1, H/8, W/8), 1/m.

    The stride-16 map is upsampled and joined with the stride-8 one, two 3x3 convolutions give the log
    inverse depth, centred on ``1 / typical_depth``.
    """

    def __init__(self, channels_8, channels_16, hidden=48, typical_depth=2.0):
        super().__init__()
        self.conv1 = nn.Conv2d(channels_8 + channels_16, hidden, 3, 1, 1)
        self.conv2 = nn.Conv2d(hidden, 1, 3, 1, 1)
        nn.init.zeros_(self.conv2.weight)
        nn.init.constant_(self.conv2.bias, -float(torch.log(torch.tensor(typical_depth))))

    def forward(self, eighth, sixteenth):
        up = F.interpolate(sixteenth, size=eighth.shape[-2:], mode="bilinear", align_corners=False)
        log_inverse = self.conv2(F.relu(self.conv1(torch.cat((eighth, up), dim=1))))
        return torch.exp(torch.clamp(log_inverse, -4.0, 2.0))


class Encoder(nn.Module):
    """image (N, 3, H, W) -> feature (N, D): backbone, global pooling, projection, attention.

    ``pooling="average"`` is the paper's global average pooling; ``"moments"``
    adds the coordinate-weighted averages of :class:`MomentPooling`. The motion layer
    (:data:`MOTION_LAYERS`) decides what else the feature carries for the RPR head: with
    ``"thumbnail"`` the frame's :class:`GreyThumbnail` (D = feature_dim + h w), with ``"direct"`` the
    :class:`InverseDepth` map and the full-size :func:`grey_image`, flattened
    (D = feature_dim + H W / 64 + H W).
    """

    def __init__(self, backbone="tiny", feature_dim=256, pooling="average", motion=False):
        super().__init__()
        if pooling not in POOLINGS:
            raise ValueError(f"unknown pooling {pooling!r}; choose one of {', '.join(POOLINGS)}")
        self.motion = motion_layer(motion)
        self.backbone = make_backbone(backbone)
        self.pool = MomentPooling() if pooling == "moments" else nn.AdaptiveAvgPool2d(1)
        pooled = self.backbone.out_channels * (3 if pooling == "moments" else 1)
        self.project = nn.Linear(pooled, feature_dim)
        self.attention = AttentionBlock(feature_dim)
        self.thumbnail = GreyThumbnail() if self.motion == "thumbnail" else None
        if self.motion == "direct":
            widths = [layer[-1].conv2.out_channels for layer in (self.backbone.layer2, self.backbone.layer3)]
            self.inverse_depth = InverseDepth(*widths)
        self.feature_dim = feature_dim

    def forward(self, image):
        return self.features(image)[0]

    def features(self, image):
        """The feature (N, D) and, with the direct motion layer, the inverse-depth map (N, 1, H/8, W/8)."""
        eighth, sixteenth, last = self.backbone.stages(image)
        pooled = torch.flatten(self.pool(last), 1)
        feature = self.attention(F.relu(self.project(pooled)))
        if self.motion == "thumbnail":
            return torch.cat((feature, self.thumbnail(image)), dim=1), None
        if self.motion == "direct":
            inverse_depth = self.inverse_depth(eighth, sixteenth)
            parts = (feature, torch.flatten(inverse_depth, 1), torch.flatten(grey_image(image), 1))
            return torch.cat(parts, dim=1), inverse_depth
        return feature, None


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


class VarianceHead(nn.Module):
    """x (N, F) -> log-variances (N, 2) of the translation and rotation blocks (the layer names of
    :class:`PoseHead`, so that calibration and rescaling fold their factors in the same way)."""

    def __init__(self, in_features, dropout=0.5, log_var=(0.0, 0.0)):
        super().__init__()
        self.dropout = nn.Dropout(dropout)
        self.log_var_translation = nn.Linear(in_features, 1)
        self.log_var_rotation = nn.Linear(in_features, 1)
        for layer, value in zip((self.log_var_translation, self.log_var_rotation), log_var, strict=True):
            nn.init.zeros_(layer.weight)
            nn.init.constant_(layer.bias, float(value))

    def forward(self, x):
        x = self.dropout(x)
        return torch.cat((self.log_var_translation(x), self.log_var_rotation(x)), dim=1)


class DirectRPRHead(nn.Module):
    """(feature_prev, feature_curr) -> relative pose of the current frame in the previous one, by
    :class:`~vkfpos_models.direct_motion.PhotometricMotion` on the features' grey images with the previous
    frame's inverse depth.

    The pose is the alignment's own (translation normalized by the buffers ``translation_mean`` and
    ``translation_std``, as the ONNX contract's metadata says); the log-variances come from the fused
    global features and the alignment's statistics.

    Parameters
    ----------
    feature_dim : int
    image_size : (int, int)
        (H, W) of the encoder's input, multiples of 8.
    focal_ratio : float
        The camera's focal length over the image width (the demo room's 0.9).
    """

    def __init__(self, feature_dim, image_size, dropout=0.5, focal_ratio=0.9, log_var=(0.0, 0.0)):
        super().__init__()
        from .direct_motion import PhotometricMotion

        H, W = (int(x) for x in image_size)
        if H % DEPTH_STRIDE or W % DEPTH_STRIDE:
            raise ValueError(f"the direct motion layer needs an image size that 8 divides, got {H}x{W}")
        self.feature_dim, self.image_size = feature_dim, (H, W)
        self.depth_size = (H // DEPTH_STRIDE, W // DEPTH_STRIDE)
        self.align = PhotometricMotion((2.0 * focal_ratio, 2.0 * focal_ratio * W / H), levels=3, iterations=(2, 2, 1))
        self.fuse = nn.Linear(2 * feature_dim, feature_dim)
        self.statistics = nn.Linear(8, 32)
        self.head = VarianceHead(feature_dim + 32, dropout, log_var)
        self.register_buffer("translation_mean", torch.zeros(3))
        self.register_buffer("translation_std", torch.ones(3))

    def forward(self, feature_prev, feature_curr):
        d, (h, w), (H, W) = self.feature_dim, self.depth_size, self.image_size
        # the depth learns from its own loss alone: the pose's NLL, through the alignment, would trade
        # the scene's depth for a better fit of each pair's translation
        inverse_depth = feature_prev[:, d : d + h * w].reshape(-1, 1, h, w).detach()
        grey_prev = feature_prev[:, d + h * w :].reshape(-1, 1, H, W)
        grey_curr = feature_curr[:, d + h * w :].reshape(-1, 1, H, W)
        t, theta, stats = self.align(grey_prev, grey_curr, inverse_depth)
        x = F.relu(self.fuse(torch.cat((feature_prev[:, :d], feature_curr[:, :d]), dim=1)))
        x = torch.cat((x, F.relu(self.statistics(stats))), dim=1)
        pose = torch.cat(((t - self.translation_mean) / self.translation_std, theta), dim=1)
        return pose, self.head(x)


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
    """The shared encoder with both heads; the direct motion layer needs the ``image_size`` (H, W)."""

    def __init__(
        self, backbone="tiny", feature_dim=256, dropout=0.5, pooling="average", motion=False, image_size=None
    ):  # fmt: skip
        super().__init__()
        motion = motion_layer(motion)
        self.encoder = Encoder(backbone, feature_dim, pooling, motion)
        self.apr_head = APRHead(feature_dim, dropout)
        if motion == "direct":
            if image_size is None:
                raise ValueError("the direct motion layer needs the image size")
            self.rpr_head = DirectRPRHead(feature_dim, image_size, dropout)
        else:
            self.rpr_head = RPRHead(feature_dim, dropout, motion == "thumbnail")
        self.config = {
            "backbone": backbone,
            "feature_dim": feature_dim,
            "dropout": dropout,
            "pooling": pooling,
            "motion": motion,
        }
        if image_size is not None:
            self.config["image_size"] = [int(x) for x in image_size]

    def forward(self, image_prev, image_curr):
        """APR outputs of both frames and the RPR output of the pair."""
        return self.outputs(image_prev, image_curr)[:3]

    def outputs(self, image_prev, image_curr):
        """:meth:`forward`'s outputs and the frames' inverse-depth maps (None without the direct motion
        layer)."""
        (f_prev, depth_prev), (f_curr, depth_curr) = (self.encoder.features(x) for x in (image_prev, image_curr))
        apr = self.apr_head(f_prev), self.apr_head(f_curr)
        return *apr, self.rpr_head(f_prev, f_curr), (depth_prev, depth_curr)

    def set_statistics(self, stats):
        """Take the training statistics the RPR head works in: the RPR's translation normalization and
        rotation scale (rad)."""
        head = self.rpr_head
        if isinstance(head, DirectRPRHead):
            head.translation_mean.copy_(torch.tensor(stats["rpr_translation_mean"]))
            head.translation_std.copy_(torch.tensor(stats["rpr_translation_std"]))
            with torch.no_grad():  # a start near the errors the alignment leaves: a fifth of the motion
                head.head.log_var_translation.bias.fill_(2.0 * float(torch.log(torch.tensor(0.2))))
                rotation = 0.2 * float(stats["rpr_rotation_scale"])
                head.head.log_var_rotation.bias.fill_(2.0 * float(torch.log(torch.tensor(rotation))))
        else:
            head.head.rotation_scale.fill_(stats["rpr_rotation_scale"])
