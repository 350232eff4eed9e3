"""Export the networks to the vkfpos ONNX contract, with metadata, and check parity.

Shared-encoder form (the default): ``encoder.onnx``, ``apr_head.onnx`` and
``rpr_head.onnx``; full form (``full=True``): ``apr.onnx`` and ``rpr.onnx``.
Dropout is off (eval mode). Every file carries the ``vkfpos.*`` metadata, and
the ONNX outputs are compared with torch's on random images before the export is
accepted: max abs difference <= 1e-4, relative to the largest output when that
exceeds 1 (untrained deep networks have large activations).
"""

import tempfile
import warnings
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch
from torch import nn

from vkfpos_filter.networks.contract import IMAGE_ROLES, POSE_ROLES, ModelSpec
from vkfpos_filter.networks.onnx_models import write_metadata

PARITY_TOL = 1e-4


class _FullAPR(nn.Module):
    def __init__(self, net):
        super().__init__()
        self.encoder, self.apr_head = net.encoder, net.apr_head

    def forward(self, image):
        return self.apr_head(self.encoder(image))


class _FullRPR(nn.Module):
    def __init__(self, net):
        super().__init__()
        self.encoder, self.rpr_head = net.encoder, net.rpr_head

    def forward(self, image_prev, image_curr):
        return self.rpr_head(self.encoder(image_prev), self.encoder(image_curr))


def metadata_for(role, stats):
    """The vkfpos.* metadata of one exported model; ``stats`` holds the training statistics."""
    values = {}
    if role in IMAGE_ROLES:
        values.update(resize=stats["resize"], crop=stats.get("crop", "none"))
        values.update(pixel_mean=stats["pixel_mean"], pixel_std=stats["pixel_std"])
    if role in POSE_ROLES:
        which = "apr" if role.startswith("apr") else "rpr"
        values.update(rotation="rotvec", log_var="block")
        values["translation_mean"] = stats[f"{which}_translation_mean"]
        values["translation_std"] = stats[f"{which}_translation_std"]
    return ModelSpec.build(role, source="the training statistics", **values).to_metadata()


def _export(module, args, input_names, output_names, path):
    """torch.onnx.export with the TorchScript exporter (``dynamo=False``): it handles every layer here, its
    graphs are the ones the parity tests check, and it needs no onnxscript (the `[train]` extra installs
    onnxscript anyway, for the default exporter of a user's own plain export)."""
    dynamic = {name: {0: "N"} for name in input_names + output_names}
    with warnings.catch_warnings():  # the exporter's note on the thumbnails' strided slices, harmless
        warnings.filterwarnings("ignore", message="Constant folding - Only steps=1", category=UserWarning)
        torch.onnx.export(
            module,
            args,
            str(path),
            input_names=input_names,
            output_names=output_names,
            dynamic_axes=dynamic,
            opset_version=17,
            dynamo=False,
        )


def _parity(path, module, inputs):
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feed = {name: value.numpy() for name, value in inputs.items()}
    onnx_outputs = session.run(None, feed)
    with torch.no_grad():
        torch_outputs = module(*inputs.values())
    torch_outputs = torch_outputs if isinstance(torch_outputs, tuple) else (torch_outputs,)
    return max(
        float(np.abs(o - t.numpy()).max() / max(1.0, float(np.abs(t.numpy()).max())))
        for o, t in zip(onnx_outputs, torch_outputs, strict=True)
    )


def example_pair(input_size, seed=0):
    """Two smooth random images (2, 3, H, W), the second the first moved by one pixel along each axis: a
    pair the RPR head can align, so that the parity checks its arithmetic, not how it amplifies noise."""
    generator = torch.Generator().manual_seed(seed)
    H, W = input_size
    coarse = torch.randn(2, 3, max(2, H // 4), max(2, W // 4), generator=generator)
    field = torch.nn.functional.interpolate(coarse, size=(H + 1, W + 1), mode="bilinear", align_corners=False)
    return 2.0 * field[:, :, :H, :W], 2.0 * field[:, :, 1:, 1:]


def export_models(net, out_dir, stats, *, input_size, full=False, seed=0):
    """Write the ONNX models of ``net`` into ``out_dir``; returns {file name: parity max abs diff}.

    Parameters
    ----------
    net : VKFPosNet
    stats : dict
        ``resize``, ``pixel_mean``, ``pixel_std``, ``apr_translation_mean/std`` and
        ``rpr_translation_mean/std`` (what training normalized with).
    input_size : (int, int)
        (H, W) of the network input, for the example tensors.

    Raises
    ------
    RuntimeError
        If an exported model differs from torch by more than 1e-4.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    net = net.eval()
    image, image2 = example_pair(input_size, seed)
    with torch.no_grad():
        feature, feature2 = net.encoder(image), net.encoder(image2)
    if full:
        jobs = [
            ("apr", _FullAPR(net), {"image": image}, ["pose", "log_var"]),
            ("rpr", _FullRPR(net), {"image_prev": image, "image_curr": image2}, ["pose", "log_var"]),
        ]
    else:
        jobs = [
            ("encoder", net.encoder, {"image": image}, ["feature"]),
            ("apr_head", net.apr_head, {"feature": feature}, ["pose", "log_var"]),
            ("rpr_head", net.rpr_head, {"feature_prev": feature, "feature_curr": feature2}, ["pose", "log_var"]),
        ]
    parity = {}
    with tempfile.TemporaryDirectory() as scratch:
        for role, module, inputs, outputs in jobs:
            raw = Path(scratch) / f"{role}.onnx"
            _export(module.eval(), tuple(inputs.values()), list(inputs), outputs, raw)
            write_metadata(raw, out / f"{role}.onnx", metadata_for(role, stats))
            parity[f"{role}.onnx"] = _parity(out / f"{role}.onnx", module, inputs)
            if parity[f"{role}.onnx"] > PARITY_TOL:
                raise RuntimeError(f"{role}.onnx differs from torch by {parity[f'{role}.onnx']:.2e} > {PARITY_TOL}")
    return parity
