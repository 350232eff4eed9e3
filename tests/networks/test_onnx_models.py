"""The ONNX contract, checked with small models built by onnx.helper (no torch)."""

import dataclasses

import _onnx_models as build
import cv2
import numpy as np
import pytest

from vkfpos_filter import InputError, ModelError
from vkfpos_filter.datasets import ImageReadError, open_dataset
from vkfpos_filter.datasets.synthetic import write_dataset
from vkfpos_filter.fusion.options import FilterOptions
from vkfpos_filter.lie import se3
from vkfpos_filter.localization.pipeline import localize, predict
from vkfpos_filter.networks.contract import ModelSpec
from vkfpos_filter.networks.onnx_models import load_model, load_models
from vkfpos_filter.networks.preprocessing import decode_outputs, preprocess


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    write_dataset(root, frames=12, sequences=1, seed=3, size=(32, 24), progress=False)
    return open_dataset(root)[0]


def _spec(**kwargs):
    base = dict(role="encoder", resize=("exact", (2, 4)), crop=None, pixel_mean=np.zeros(3), pixel_std=np.ones(3))
    base.update(kwargs)
    return ModelSpec(**base)


def test_preprocess_against_hand_computation():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, size=(4, 8, 3), dtype=np.uint8)
    mean, std = np.array([0.5, 0.4, 0.3]), np.array([0.25, 0.2, 0.5])
    x = preprocess(image, _spec(pixel_mean=mean, pixel_std=std))
    blocks = image.reshape(2, 2, 4, 2, 3).astype(np.float64).mean(axis=(1, 3))  # INTER_AREA by 2: block means
    expected = ((blocks / 255.0 - mean) / std).transpose(2, 0, 1)
    assert x.shape == (3, 2, 4) and x.dtype == np.float32
    # OpenCV resizes the uint8 image, so the block means are rounded to whole grey levels
    assert np.allclose(x, expected, atol=0.5 / 255 / std.min()[None] + 1e-6)
    assert np.allclose(x, ((np.round(blocks) / 255.0 - mean) / std).transpose(2, 0, 1), atol=1.01 / 255 / std.min())
    # shorter side and centre crop
    y = preprocess(np.zeros((100, 200, 3), np.uint8), _spec(resize=("shorter_side", 50), crop=(40, 60)))
    assert y.shape == (3, 40, 60)
    # enlarging uses linear interpolation
    small = np.array([[[0, 0, 0], [255, 255, 255]]], np.uint8)
    z = preprocess(small, _spec(resize=("exact", (1, 4))))
    expected_linear = cv2.resize(small, (4, 1), interpolation=cv2.INTER_LINEAR)[..., 0] / 255.0
    assert np.allclose(z[0], expected_linear, atol=1e-6)


def test_decoding_translation_normalization_and_logq():
    spec = ModelSpec(
        role="apr_head",
        rotation="logq",
        log_var="block",
        translation_mean=np.array([1.0, 2.0, 3.0]),
        translation_std=np.array([2.0, 2.0, 2.0]),
    )
    pose, log_var = decode_outputs(np.array([[0.5, 0.0, -1.0, 0.1, 0.2, 0.3]]), np.array([[-1.0, -4.0]]), spec)
    assert np.allclose(pose, [[2.0, 2.0, 1.0, 0.2, 0.4, 0.6]])  # phi = 2 u
    assert np.allclose(log_var, [[-1.0 + np.log(4.0), -4.0 + np.log(4.0)]])  # variances x std^2 and x 4
    # logq is the half-angle log quaternion: q = (cos|u|, sin|u| u/|u|) has rotation vector 2 u
    u = np.array([0.1, 0.2, 0.3])
    q = np.concatenate(([np.cos(np.linalg.norm(u))], np.sin(np.linalg.norm(u)) * u / np.linalg.norm(u)))
    assert np.allclose(
        se3.from_quaternion(np.zeros(3), q, order="wxyz"), se3.from_pose_vector(pose[0] * [0, 0, 0, 1, 1, 1])
    )
    anisotropic = ModelSpec(
        role="apr_head",
        rotation="rotvec",
        log_var="block",
        translation_mean=np.zeros(3),
        translation_std=np.array([1.0, 2.0, 4.0]),
    )
    _, lv = decode_outputs(np.zeros((1, 6)), np.array([[0.0, -3.0]]), anisotropic)
    assert np.allclose(lv, [[0.0, np.log(4.0), np.log(16.0), -3.0, -3.0, -3.0]])  # per axis now


def _expected_apr(image, spec_meta=build.PREPROCESSING):
    mean = np.array([float(v) for v in spec_meta["vkfpos.pixel_mean"].split()])
    std = np.array([float(v) for v in spec_meta["vkfpos.pixel_std"].split()])
    resized = cv2.resize(image, (16, 12), interpolation=cv2.INTER_AREA if image.shape[0] > 12 else cv2.INTER_LINEAR)
    feature = ((resized / 255.0 - mean) / std).mean(axis=(0, 1))
    return feature @ build.A_APR + build.B_APR


@pytest.mark.parametrize("log_var", ["block", "axis"])
def test_shared_models_give_known_outputs(tmp_path, dataset, log_var):
    models = load_models(build.shared_set(tmp_path / "m", log_var=log_var, t_mean="1 0 0", t_std="2 2 2"))
    assert models.shared and models.has_rpr
    p = predict(dataset, models, progress=False)
    expected = _expected_apr(dataset.read_image(5))
    expected[:3] = np.array([1.0, 0.0, 0.0]) + 2.0 * expected[:3]
    assert np.allclose(p.apr_pose[5], expected, atol=1e-4)
    assert p.apr_log_var.shape == (12, 2 if log_var == "block" else 6)
    assert np.allclose(p.apr_log_var[0, 0], build.LOG_VAR[log_var][0] + np.log(4.0), atol=1e-5)
    assert p.gt_pose is not None and p.apr_valid.all()


def test_shared_and_full_forms_give_the_same_trajectory(tmp_path, dataset):
    shared = load_models(build.shared_set(tmp_path / "s", rotation="logq"))
    full = load_models(build.full_set(tmp_path / "f", rotation="logq"))
    assert not full.shared
    for mode in ("single", "filter", "smooth"):
        a, pa = localize(dataset, shared, mode, progress=False, batch=5, workers=2)  # decoding thread pool
        b, pb = localize(dataset, full, mode, progress=False, batch=3)
        assert np.allclose(pa.apr_pose, pb.apr_pose, atol=1e-5) and np.allclose(pa.rpr_pose, pb.rpr_pose, atol=1e-5)
        assert np.allclose(a.poses, b.poses, atol=1e-4)


def test_encoder_runs_once_per_frame(tmp_path, dataset):
    models = load_models(build.shared_set(tmp_path / "s"))
    calls = []
    encoder = models.encoder

    class Counting:
        spec = encoder.spec

        def __call__(self, **inputs):
            calls.append(len(inputs["image"]))
            return encoder(**inputs)

    models.encoder = Counting()
    predict(dataset, models, batch=4, progress=False)
    assert sum(calls) == len(dataset)


def test_unreadable_image_fails_or_is_skipped(tmp_path):
    root = tmp_path / "d"
    write_dataset(root, frames=8, sequences=1, seed=1, size=(32, 24), progress=False)
    (root / "seq-01" / "frame-000003.color.png").write_bytes(b"broken")
    sequence = open_dataset(root)[0]
    models = load_models(build.shared_set(tmp_path / "m"))
    with pytest.raises(ImageReadError, match="frame-000003.color.png"):
        predict(sequence, models, progress=False)
    p = predict(sequence, models, progress=False, skip_unreadable=True)
    assert len(p) == 8 and not p.apr_valid[3] and p.apr_valid.sum() == 7
    # the pair (2, 4) bridges the missing frame: two equal steps, each with half the variance
    full = predict(open_dataset(root)[0], models, progress=False, skip_unreadable=True)
    assert np.allclose(full.rpr_pose[2], full.rpr_pose[3])
    assert np.allclose(full.rpr_log_var[2], build.LOG_VAR["block"] - np.log(2.0), atol=1e-5)
    trajectory, _ = localize(sequence, models, "filter", progress=False, skip_unreadable=True)
    assert len(trajectory) == 8 and not trajectory.accepted[3]


def test_a_step_no_readable_pair_covers_is_missing_and_bridged_as_any_missing_step(tmp_path):
    root = tmp_path / "d"
    write_dataset(root, frames=8, sequences=1, seed=1, size=(32, 24), progress=False)
    for k in (0, 7):  # the first and the last frames: no pair of readable frames spans steps 0 and 6
        (root / "seq-01" / f"frame-00000{k}.color.png").write_bytes(b"broken")
    models = load_models(build.shared_set(tmp_path / "m"))
    p = predict(open_dataset(root)[0], models, progress=False, skip_unreadable=True)
    assert p.rpr_valid is not None and list(np.flatnonzero(~p.rpr_valid)) == [0, 6]
    trajectory, _ = localize(open_dataset(root)[0], models, "smooth", progress=False, skip_unreadable=True)
    assert len(trajectory) == 8 and np.isfinite(trajectory.poses).all() and np.isfinite(trajectory.covs).all()


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda p: build.encoder(p, {"vkfpos.pixel_std": "1 1"}), "pixel_std.*three"),
        (lambda p: build.encoder(p, {"vkfpos.role": "decoder"}), "role must be one of"),
        (lambda p: build.encoder(p, {"vkfpos.resize": "half"}), "resize"),
        (lambda p: build.apr_head(p, rotation="quat"), "rotation must be rotvec or logq"),
    ],
)
def test_bad_metadata_is_named(tmp_path, make, message):
    path = make(tmp_path / "m.onnx")
    with pytest.raises(ModelError, match=message) as error:
        load_model(path)
    assert "m.onnx" in str(error.value)


def test_missing_metadata_output_and_rank(tmp_path):
    from onnx import TensorProto, helper

    path = tmp_path / "plain.onnx"
    build._save(
        path,
        [helper.make_node("ReduceMean", ["image"], ["feature"], axes=[2, 3], keepdims=0)],
        [build._image_input("image")],
        [build._feature("feature")],
        [],
        {},
    )
    with pytest.raises(ModelError, match="plain.onnx: metadata vkfpos.role .* found none"):
        load_model(path)
    # an apr model without log_var
    path = tmp_path / "no_log_var.onnx"
    meta = {"vkfpos.role": "apr", **build.PREPROCESSING, **build.output_meta()}
    nodes = [
        helper.make_node("ReduceMean", ["image"], ["f"], axes=[2, 3], keepdims=0),
        helper.make_node("Gemm", ["f", "A", "b"], ["pose"]),
    ]
    build._save(
        path,
        nodes,
        [build._image_input("image")],
        build._pose_outputs("none"),
        [build._const("A", build.A_APR), build._const("b", build.B_APR)],
        meta,
    )
    with pytest.raises(ModelError, match="an apr model needs output 'log_var'; it has pose .*log_var=none"):
        load_model(path)
    # an encoder whose image input has rank 3
    path = tmp_path / "rank.onnx"
    image3 = helper.make_tensor_value_info("image", TensorProto.FLOAT, [3, "H", "W"])
    build._save(
        path,
        [helper.make_node("ReduceMean", ["image"], ["feature"], axes=[1, 2], keepdims=0)],
        [image3],
        [helper.make_tensor_value_info("feature", TensorProto.FLOAT, [3])],
        [],
        {"vkfpos.role": "encoder", **build.PREPROCESSING},
    )
    with pytest.raises(ModelError, match="input 'image' has rank 3"):
        load_model(path)


def test_model_sets(tmp_path):
    folder = tmp_path / "half"
    folder.mkdir()
    build.encoder(folder / "encoder.onnx")
    with pytest.raises(ModelError, match="needs an encoder and an apr_head"):
        load_models(folder)
    build.apr_full(folder / "apr.onnx")
    build.apr_head(folder / "apr_head.onnx")
    with pytest.raises(ModelError, match="mixes shared-encoder and full"):
        load_models(folder)
    with pytest.raises(ModelError, match="no .onnx files"):
        load_models(tmp_path / "empty" if (tmp_path / "empty").mkdir() is None else None)
    (tmp_path / "junk.onnx").write_bytes(b"junk")
    with pytest.raises(ModelError, match="junk.onnx: not a loadable ONNX model"):
        load_model(tmp_path / "junk.onnx")


@pytest.mark.parametrize("role", ["apr", "rpr", "encoder", "apr_head", "rpr_head"])
@pytest.mark.parametrize(
    "values",
    [
        dict(resize="shorter_side=256", crop="center=224x224", rotation="logq", log_var="axis"),
        dict(resize="exact=96x128", crop="none", rotation="rotvec", log_var="block"),
    ],
)
def test_spec_metadata_round_trip(role, values):
    spec = ModelSpec.build(
        role,
        pixel_mean=(0.485, 0.456, 0.406),
        pixel_std=(0.229, 0.224, 0.225),
        translation_mean=(1.5, -2.0, 0.25),
        translation_std=(0.5, 0.75, 1.0),
        **values,
    )
    metadata = spec.to_metadata()
    again = ModelSpec.from_metadata(metadata, "round trip")
    assert again.to_metadata() == metadata
    for field in dataclasses.fields(ModelSpec):
        a, b = getattr(spec, field.name), getattr(again, field.name)
        assert np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b
    assert metadata["vkfpos.version"] == "1"
    assert ("vkfpos.resize" in metadata) == (role in ("apr", "rpr", "encoder"))
    assert ("vkfpos.rotation" in metadata) == (role != "encoder")


def test_spec_build_checks_its_values():
    with pytest.raises(ModelError, match="unknown metadata key"):
        ModelSpec.build("apr_head", rotation="rotvec", log_var="block", rotations="logq")
    with pytest.raises(ModelError, match="rotation must be rotvec or logq"):
        ModelSpec.build("apr_head", rotation="euler", log_var="block")
    with pytest.raises(ModelError, match="version"):
        ModelSpec.from_metadata({"vkfpos.role": "encoder", "vkfpos.version": "2"}, "m.onnx")


@pytest.mark.parametrize("form", ["shared", "full"])
def test_pose_only_networks_plug_in(tmp_path, dataset, form):
    """A network without a log-variance output (vkfpos.log_var = none), as PoseNet, MapNet and AtLoc are
    exported: its predictions carry no log-variances, the fixed filter says to learn them, the default
    (adaptive) filter runs."""
    folder = (build.shared_set if form == "shared" else build.full_set)(tmp_path / "m", log_var="none")
    models = load_models(folder)
    assert models.apr_spec.log_var == "none" and models.apr_spec.outputs == ("pose",)
    reference = load_models((build.shared_set if form == "shared" else build.full_set)(tmp_path / "r"))
    p, q = predict(dataset, models, progress=False), predict(dataset, reference, progress=False)
    assert p.apr_log_var is None and p.rpr_log_var is None
    assert np.allclose(p.apr_pose, q.apr_pose) and np.allclose(p.rpr_pose, q.rpr_pose)
    with pytest.raises(InputError, match="no `apr_log_var`.*noise='adaptive'"):
        localize(dataset, models, "filter", FilterOptions(noise="fixed"), progress=False)
    trajectory, _ = localize(dataset, models, "smooth", progress=False)
    assert np.isfinite(trajectory.poses).all() and np.isfinite(trajectory.covs).all()
