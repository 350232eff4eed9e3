"""Training data: frame pairs from any dataset `vkfpos_filter.datasets.open_dataset` reads.

Images go through the same preprocessing as at inference
(:func:`vkfpos_filter.networks.preprocessing.preprocess`), so the exported models see
exactly what they were trained on. Targets are pose vectors (t, phi): of T_wc
for the APR (translation normalized with the training statistics) and of
T_i^-1 T_j for the RPR, with j - i drawn from 1..max_skip.
"""

import functools

import cv2
import numpy as np
import torch
from tqdm import tqdm

from vkfpos_filter.lie import se3
from vkfpos_filter.networks.contract import ModelSpec
from vkfpos_filter.networks.preprocessing import preprocess

MOTION_TRAJECTORIES = 60
"""Handheld trajectories (300 frames each) whose frame-to-frame motions the synthetic RPR pairs draw from."""

LIGHT_DRIFT_PER_FRAME = 0.05
"""Largest relative change of the light from one frame to the next, per unit of lighting amplitude
(the slow drift of :func:`vkfpos_filter.datasets.synthetic.render_sequence`)."""


def image_spec(resize, pixel_mean, pixel_std, crop=None):
    return ModelSpec(
        role="encoder",
        resize=resize,
        crop=crop,
        pixel_mean=np.asarray(pixel_mean, float),
        pixel_std=np.asarray(pixel_std, float),
    )


def color_jitter(image, rng, brightness=0.7, contrast=0.7, saturation=0.7, hue=0.5):
    """torchvision-style ColorJitter on an RGB uint8 image: random factors in [1 - x, 1 + x], hue shift in [-x, x]/2."""
    x = image.astype(np.float32) / 255.0
    x = x * rng.uniform(max(0.0, 1 - brightness), 1 + brightness)
    grey = x.mean()
    x = (x - grey) * rng.uniform(max(0.0, 1 - contrast), 1 + contrast) + grey
    luminance = x @ np.array([0.299, 0.587, 0.114], np.float32)
    x = (x - luminance[..., None]) * rng.uniform(max(0.0, 1 - saturation), 1 + saturation) + luminance[..., None]
    x = np.clip(x, 0.0, 1.0)
    hsv = cv2.cvtColor(x, cv2.COLOR_RGB2HSV)
    hsv[..., 0] = (hsv[..., 0] + 360.0 * rng.uniform(-hue, hue) / 2) % 360.0
    return (cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB) * 255.0 + 0.5).clip(0, 255).astype(np.uint8)


class PairDataset(torch.utils.data.Dataset):
    """Pairs (i, i + s) within sequences, s uniform in 1..max_skip; images cached after preprocessing.

    With ``time_reversal`` half the pairs are played backwards, (i + s, i) with the inverse motion:
    the RPR then learns no preferred direction of motion.
    """

    def __init__(self, sequences, spec, *, max_skip=1, jitter=False, time_reversal=False, seed=0, progress=True):
        if not sequences or any(s.poses is None for s in sequences):
            raise ValueError("training needs sequences with ground-truth poses")
        self.spec, self.max_skip, self.jitter, self.time_reversal = spec, max_skip, jitter, time_reversal
        self.rng = np.random.default_rng(seed)
        self.sequences = sequences
        self.frames = [(k, i) for k, s in enumerate(sequences) for i in range(len(s) - 1)]
        self.poses = [se3.to_pose_vector(s.poses) for s in sequences]
        self.cache = {}
        if not jitter:  # preprocessed images are reused every epoch
            total = sum(len(s) for s in sequences)
            with tqdm(total=total, desc="loading images", unit="frame", disable=not progress) as bar:
                for k, s in enumerate(sequences):
                    for i in range(len(s)):
                        self.cache[k, i] = preprocess(s.read_image(i), spec)
                        bar.update()

    def __len__(self):
        return len(self.frames)

    def image(self, k, i):
        if (k, i) in self.cache:
            return self.cache[k, i]
        image = self.sequences[k].read_image(i)
        if self.jitter:
            image = color_jitter(image, self.rng)
        return preprocess(image, self.spec)

    def __getitem__(self, index):
        k, i = self.frames[index]
        j = min(len(self.sequences[k]) - 1, i + int(self.rng.integers(1, self.max_skip + 1)))
        if self.time_reversal and self.rng.random() < 0.5:
            i, j = j, i
        T = self.sequences[k].poses
        relative = se3.to_pose_vector(se3.inverse(T[i]) @ T[j])
        return (
            torch.from_numpy(self.image(k, i)),
            torch.from_numpy(self.image(k, j)),
            torch.from_numpy(self.poses[k][i].astype(np.float32)),
            torch.from_numpy(self.poses[k][j].astype(np.float32)),
            torch.from_numpy(relative.astype(np.float32)),
        )


def translation_stats(sequences, max_skip, time_reversal=False):
    """Mean and std (m) of the absolute translations and of the relative ones at skips 1..max_skip
    (also played backwards with ``time_reversal``), and the RMS (rad) of the relative rotation-vector
    components."""
    absolute = np.concatenate([s.poses[:, :3, 3] for s in sequences])
    relative = []
    for s in sequences:
        for skip in range(1, max_skip + 1):
            motions = se3.inverse(s.poses[:-skip]) @ s.poses[skip:]
            both_ways = (motions, se3.inverse(motions)) if time_reversal else (motions,)
            relative += [se3.to_pose_vector(m) for m in both_ways]
    relative = np.concatenate(relative)
    floor = 1e-3
    absolute_stats = (absolute.mean(0), np.maximum(absolute.std(0), floor))
    relative_stats = (relative[:, :3].mean(0), np.maximum(relative[:, :3].std(0), floor))
    return absolute_stats, relative_stats, max(float(np.sqrt(np.mean(relative[:, 3:] ** 2))), 1e-4)


class SyntheticPairs(torch.utils.data.Dataset):
    """Frame pairs rendered on the fly in a synthetic scene: a new set of views every epoch.

    Each item is a random camera pose in the room (the height, gaze and tilt
    ranges of the handheld trajectories) and a second pose moved by the motion
    over 1..max_skip frames of a handheld trajectory of the scene (drawn from
    :attr:`motions`): an RPR trained on motions of another distribution, say
    isotropic ones, splits ambiguous image motion (a turn or a sideways step)
    by that distribution's prior and is biased on real paths. Both views share the light
    up to the drift of a few frames: light that jumps between the two frames of a
    pair would drown the sub-pixel image motion the RPR has to see. Rendering fresh views keeps
    the networks from memorizing a few trajectories. With ``time_reversal`` the motions are also
    played backwards (each one's inverse joins the bank), so that their mean, the RPR's prior, is
    no motion at all. Poses are in the dataset frame of
    :func:`vkfpos_filter.datasets.synthetic.write_dataset`.
    """

    def __init__(
        self, scene, spec, *, pairs=4000, size=(128, 96), max_skip=3, time_reversal=False, seed=0, lighting=0.15,
        noise=0.01,
    ):  # fmt: skip
        self.scene, self.spec, self.pairs, self.size = scene, spec, pairs, size
        self.max_skip, self.time_reversal, self.seed = max_skip, time_reversal, seed
        self.lighting, self.noise = lighting, noise
        self.epoch = 0

    def __len__(self):
        return self.pairs

    def sample_pose(self, rng):
        from vkfpos_filter.datasets.simulation import R_LOOK_ALONG_X
        from vkfpos_filter.lie import so3

        W, D, _ = self.scene.size
        position = rng.uniform([0.9, 0.9, 1.1], [W - 0.9, D - 0.9, 1.7])
        yaw = rng.uniform(-2.1, 2.1)
        R = so3.exp([0.0, 0.0, yaw]) @ R_LOOK_ALONG_X @ so3.exp([rng.normal(-0.3, 0.15), 0.0, rng.normal(0.0, 0.07)])
        return se3.from_rotation_translation(R, position)

    @functools.cached_property
    def motions(self):
        """Relative poses (M, 4, 4) over 1..max_skip frames along handheld trajectories of the scene (and
        their inverses with ``time_reversal``)."""
        from vkfpos_filter.datasets.synthetic import scene_trajectory

        rng = np.random.default_rng([self.seed, 1])
        bank = []
        for _ in range(MOTION_TRAJECTORIES):
            _, poses = scene_trajectory(self.scene, 300, int(rng.integers(2**31)))
            bank += [se3.inverse(poses[:-skip]) @ poses[skip:] for skip in range(1, self.max_skip + 1)]
        bank = np.concatenate(bank)
        return np.concatenate((bank, se3.inverse(bank))) if self.time_reversal else bank

    def motion(self, rng):
        return self.motions[rng.integers(len(self.motions))]

    def render(self, T, light, rng):
        image = self.scene.render(T, *self.size, light=light)
        image = image + rng.normal(0.0, self.noise, size=image.shape).astype(np.float32)
        return preprocess((np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8), self.spec)

    def pair_poses(self, rng):
        """The two scene-frame camera poses (4, 4) of a pair: a random view and the view a handheld motion
        away (the first one again where that motion would leave the room)."""
        T_i = self.sample_pose(rng)
        T_j = T_i @ self.motion(rng)
        if not (np.all(T_j[:3, 3] > 0.3) and np.all(T_j[:3, 3] < self.scene.size - 0.3)):
            T_j = T_i
        return T_i, T_j

    def lights(self, rng):
        """The RGB gains (3,) of the pair's two frames: a random light, and the same up to a few frames' drift."""
        light_i = rng.uniform(1.0 - self.lighting, 1.0 + self.lighting, size=3)
        light_j = light_i * (1.0 + rng.normal(0.0, self.lighting * LIGHT_DRIFT_PER_FRAME * self.max_skip, size=3))
        return light_i, light_j

    def targets(self, T_i, T_j):
        """The APR targets of both frames (dataset frame) and the RPR target of the pair, pose vectors (6,)."""
        from vkfpos_filter.datasets.synthetic import DATASET_FROM_SCENE

        pose_i = se3.to_pose_vector(DATASET_FROM_SCENE @ T_i)
        pose_j = se3.to_pose_vector(DATASET_FROM_SCENE @ T_j)
        relative = se3.to_pose_vector(se3.inverse(T_i) @ T_j)  # the same in either world frame
        return tuple(torch.from_numpy(x.astype(np.float32)) for x in (pose_i, pose_j, relative))

    def __getitem__(self, index):
        rng = np.random.default_rng([self.seed, self.epoch, index])
        T_i, T_j = self.pair_poses(rng)
        light_i, light_j = self.lights(rng)
        image_i, image_j = self.render(T_i, light_i, rng), self.render(T_j, light_j, rng)
        return (torch.from_numpy(image_i), torch.from_numpy(image_j), *self.targets(T_i, T_j))

    def statistics(self, samples=4000):
        """Translation statistics of the views and motions (as translation_stats) and the RPR rotation RMS."""
        from vkfpos_filter.datasets.synthetic import DATASET_FROM_SCENE

        rng = np.random.default_rng([self.seed, 999])
        positions = np.array([(DATASET_FROM_SCENE @ self.sample_pose(rng))[:3, 3] for _ in range(samples)])
        motions = se3.to_pose_vector(np.stack([self.motion(rng) for _ in range(samples)]))
        floor = 1e-3
        absolute = (positions.mean(0), np.maximum(positions.std(0), floor))
        relative = (motions[:, :3].mean(0), np.maximum(motions[:, :3].std(0), floor))
        return absolute, relative, float(np.sqrt(np.mean(motions[:, 3:] ** 2)))


_BANK = {}
"""The :class:`RenderedPairs` whose bank the forked workers render (inherited, never pickled)."""


def _render_bank_pair(index):
    """Worker of :class:`RenderedPairs`: the pair ``index``'s poses, radiance (2, H, W, 3) float16 and
    inverse depth on the cell grid (2, h, w) float32."""
    pairs = _BANK["pairs"]
    rng = np.random.default_rng([pairs.seed, 2**20, index])
    T_i, T_j = pairs.pair_poses(rng)
    width, height = pairs.size
    radiance, inverse_depth = [], []
    for T in (T_i, T_j):
        colour, shade, depth = pairs.scene.shading(T, width, height)
        radiance.append((colour * shade[:, None]).reshape(height, width, 3).astype(np.float16))
        cells = (1.0 / depth).reshape(height // pairs.cell, pairs.cell, width // pairs.cell, pairs.cell)
        inverse_depth.append(cells.mean(axis=(1, 3)).astype(np.float32))
    return T_i, T_j, np.stack(radiance), np.stack(inverse_depth)


class RenderedPairs(SyntheticPairs):
    """:class:`SyntheticPairs` from a bank of ``bank`` pairs rendered once (in ``workers`` processes); each
    epoch takes the next ``pairs`` of them, under a new light and new pixel noise. Each item also carries
    both frames' inverse depth (1/m) over ``cell`` x ``cell`` pixel cells, the targets of the direct motion
    layer's depth.

    Rendering at 256x192 costs about 4.5 times 128x96; the bank keeps an epoch to the network's cost
    (295 kB a frame at 256x192).
    """

    def __init__(self, scene, spec, *, bank=None, cell=8, workers=2, progress=True, **kwargs):
        super().__init__(scene, spec, **kwargs)
        width, height = self.size
        if width % cell or height % cell:
            raise ValueError(f"the image size {width}x{height} is not a multiple of the depth cell {cell}")
        self.cell, self.bank, self.workers, self.progress = cell, int(bank or self.pairs), workers, progress
        self.bank_poses: list = []  # rendered at the first item (a resumed run that is done renders nothing)

    def render_bank(self):
        """Render the bank's pairs, in ``workers`` forked processes."""
        import multiprocessing

        width, height = self.size
        _ = self.motions  # drawn once, before the workers fork
        self.radiance = np.empty((self.bank, 2, height, width, 3), np.float16)
        self.inverse_depth = torch.empty((self.bank, 2, height // self.cell, width // self.cell))
        _BANK["pairs"] = self
        with tqdm(total=self.bank, desc="rendering pairs", unit="pair", disable=not self.progress) as bar:
            with multiprocessing.get_context("fork").Pool(self.workers) as pool:
                for k, (T_i, T_j, radiance, depth) in enumerate(
                    pool.imap(_render_bank_pair, range(self.bank), chunksize=16)
                ):
                    self.bank_poses.append((T_i, T_j))
                    self.radiance[k] = radiance
                    self.inverse_depth[k] = torch.from_numpy(depth)
                    bar.update()
        _BANK.clear()

    def __getitem__(self, index):
        if not self.bank_poses:
            self.render_bank()
        rng = np.random.default_rng([self.seed, self.epoch, index])
        index = (self.epoch * self.pairs + index) % self.bank
        T_i, T_j = self.bank_poses[index]
        images = []
        for radiance, light in zip(self.radiance[index], self.lights(rng), strict=True):
            image = radiance.astype(np.float32) * light.astype(np.float32)
            image = image + rng.normal(0.0, self.noise, size=image.shape).astype(np.float32)
            images.append(preprocess((np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8), self.spec))
        depth_i, depth_j = self.inverse_depth[index]
        return (
            torch.from_numpy(images[0]),
            torch.from_numpy(images[1]),
            *self.targets(T_i, T_j),
            depth_i[None],
            depth_j[None],
        )
