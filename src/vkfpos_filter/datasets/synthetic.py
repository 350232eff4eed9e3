"""The synthetic scene: a procedurally textured room rendered by vectorized ray casting.

The room is the box [0, W] x [0, D] x [0, H] (metres, world z up) with a floor,
a ceiling, four walls and a few boxes standing on the floor, each surface with
its own texture (value noise, stripes, checkers, dots and "posters" in varied
colours, so that a CNN can tell where it looks). A pinhole camera (OpenCV axes:
x right, y down, z forward) casts one ray per pixel; the nearest surface gives
the texel, shaded by a lamp under the ceiling. Everything is deterministic:
the scene from its seed, each trajectory from its own.

:func:`write_dataset` renders sequences of handheld-like motion (0.2-0.5 m/s,
30 fps, turning gaze) into the 7-Scenes layout that
:func:`vkfpos_filter.datasets.open_dataset` reads. The poses it writes are in
the *dataset frame* (``DATASET_FROM_SCENE``): the axes of a camera looking along
the room's x axis, y pointing down as in 7-Scenes, so that the camera
orientations stay far from the rotation-vector wrap at pi.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from ..errors import InputError
from ..lie import se3
from .simulation import R_LOOK_ALONG_X, handheld_trajectory
from .textures import TEXTURE_FILTERS, make_texture, sample_texels
from .written import check_size, depth_millimetres, prepare_folder, split_numbers, write_image

if TYPE_CHECKING:
    from collections.abc import Iterator

    from .._typing import ArrayLike, FloatArray, PathLike

__all__ = [
    "Scene",
    "Augmentation",
    "DEMO_SCENE_SEED",
    "DATASET_FROM_SCENE",
    "render_sequence",
    "to_uint8",
    "scene_trajectory",
    "path_in_scene",
    "write_dataset",
]

#: Seed of the scene the shipped demo models were trained in.
DEMO_SCENE_SEED = 2025
TEXELS_PER_METRE = 64.0
#: Maps room (scene) coordinates, z up, to the dataset frame, y down: T_dataset = DATASET_FROM_SCENE @ T_scene.
DATASET_FROM_SCENE = se3.from_rotation_translation(R_LOOK_ALONG_X.T, np.zeros(3))
#: Wall faces: (axis, side) for x=0, x=W, y=0, y=D, floor z=0, ceiling z=H.
ROOM_FACES = ((0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1))


#: The Kinect-like depth of :meth:`Scene.sensor_depth`: sigma_z = KINECT_NOISE z^2 (m; Khoshelham &
#: Elberink 2012 measured 1.4e-3), holes below this cosine of the viewing angle and at this rate.
KINECT_NOISE, GRAZING_COSINE, HOLE_RATE = 1.5e-3, 0.2, 0.01
#: Limits of the synthetic data: sub-frames of motion blur, and image side (pixels).
MAX_BLUR = 64
MIN_SIDE, MAX_SIDE = 8, 4096


@dataclass(frozen=True)
class Augmentation:
    """Rendering effects for training data; all off by default.

    Attributes
    ----------
    lighting : float
        Amplitude of slow changes of brightness and colour of the light (0: none).
    motion_blur : int
        Sub-frames averaged between the previous and the current pose (0 or 1: none).
    noise : float
        Standard deviation of Gaussian pixel noise, in [0, 1] intensity units.
    """

    lighting: float = 0.0
    motion_blur: int = 0
    noise: float = 0.0

    def __post_init__(self):
        if not 0.0 <= self.lighting < 1.0:  # the light's factor 1 + lighting * sin(.) stays positive
            raise InputError(f"lighting must be in [0, 1), got {self.lighting!r}")
        if not (float(self.motion_blur).is_integer() and 0 <= self.motion_blur <= MAX_BLUR):
            raise InputError(f"motion_blur must be an integer in [0, {MAX_BLUR}] sub-frames, got {self.motion_blur!r}")
        if not 0.0 <= self.noise <= 1.0:
            raise InputError(f"noise must be a standard deviation in [0, 1], got {self.noise!r}")


class Scene:
    """A textured room with boxes, deterministic from ``seed``.

    Parameters
    ----------
    seed : int
    size : (float, float, float)
        Room width, depth and height (m).
    boxes : int
        Number of boxes on the floor (0.3-0.9 m tall, below the camera path).
    textures : {"nearest", "bilinear"}
        How a pixel samples its surface's texture (:data:`TEXTURE_FILTERS`): the nearest texel (point
        sampling, whose texel edges alias), or the four around, weighted bilinearly (the filtering a GPU
        does; the demo models' renders).
    """

    def __init__(
        self, seed: int = 0, size: tuple[float, float, float] = (4.0, 4.0, 2.6), boxes: int = 4,
        textures: str = "nearest",
    ) -> None:  # fmt: skip
        if textures not in TEXTURE_FILTERS:
            raise InputError(f"unknown texture filter {textures!r}; choose one of {', '.join(TEXTURE_FILTERS)}")
        self.seed, self.texture_filter = int(seed), textures
        self.size = np.asarray(size, dtype=np.float64)
        rng = np.random.default_rng(self.seed)
        W, D, _ = self.size
        lows: list[np.ndarray] = []
        highs: list[np.ndarray] = []
        while len(lows) < boxes:
            extent = rng.uniform([0.3, 0.3, 0.3], [0.9, 0.9, 0.9])
            corner = rng.uniform([0.05, 0.05], [W - extent[0] - 0.05, D - extent[1] - 0.05])
            lo, hi = np.array([corner[0], corner[1], 0.0]), np.array([corner[0], corner[1], 0.0]) + extent
            centre = 0.5 * (lo + hi)
            if np.hypot(centre[0] - W / 2, centre[1] - D / 2) < 0.6:  # keep the middle of the room free
                continue
            lows.append(lo)
            highs.append(hi)
        self.box_lo = np.array(lows).reshape(-1, 3)
        self.box_hi = np.array(highs).reshape(-1, 3)
        self.textures = np.stack([make_texture(rng) for _ in range(len(ROOM_FACES) + boxes)])
        self.lamp = np.array([W / 2, D / 2, self.size[2] - 0.2])
        self._rays: dict[tuple[int, int], np.ndarray] = {}

    @classmethod
    def demo(cls, textures: str = "nearest") -> Scene:
        """The scene of the shipped demo models (``textures``: the texture filter, as :class:`Scene`'s)."""
        return cls(DEMO_SCENE_SEED, textures=textures)

    @staticmethod
    def intrinsics(width: int, height: int) -> FloatArray:
        """Pinhole matrix K (3, 3): focal 0.9 width (a 58 degree horizontal field), centred."""
        f = 0.9 * width
        return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])

    @classmethod
    def opencv_intrinsics(cls, width: int, height: int) -> FloatArray:
        """:meth:`intrinsics` in OpenCV's convention, whose pixel centres lie at whole coordinates (the
        rays here pass through them at half ones): the principal point half a pixel up and left."""
        K = cls.intrinsics(width, height)
        K[:2, 2] -= 0.5
        return K

    def depth(self, T_wc: ArrayLike, width: int, height: int) -> FloatArray:
        """The exact z-depth (H, W) float32 (m) of the camera at T_wc, as :meth:`render` sees the scene."""
        return self.trace(T_wc, width, height)[0].reshape(height, width).astype(np.float32)

    def sensor_depth(
        self, T_wc: ArrayLike, width: int, height: int, rng: np.random.Generator, noise: float = KINECT_NOISE
    ) -> FloatArray:  # fmt: skip
        """A Kinect-like depth image (H, W) float32 (m; 0 where unknown) of the camera at T_wc: the exact depth
        with Gaussian noise of sigma ``noise`` z^2, held to whole millimetres, and holes where the surface is
        seen at a grazing angle (under GRAZING_COSINE), at depth edges (a neighbour more than 5 % nearer or
        farther) and at HOLE_RATE of the pixels at random."""
        z, _, axis, _ = self.trace(T_wc, width, height)
        rays = np.asarray(T_wc, dtype=np.float64)[:3, :3] @ self._camera_rays(width, height)
        cosine = np.abs(np.choose(axis, rays)) / np.linalg.norm(rays, axis=0)
        z = z.reshape(height, width)
        noisy = np.round((z + rng.normal(0.0, 1.0, z.shape) * noise * z**2) * 1000.0) / 1000.0
        edge = np.zeros_like(z, bool)
        for shifted in (np.roll(z, 1, 0), np.roll(z, -1, 0), np.roll(z, 1, 1), np.roll(z, -1, 1)):
            edge |= np.abs(shifted - z) > 0.05 * z
        holes = edge | (cosine.reshape(height, width) < GRAZING_COSINE) | (rng.random(z.shape) < HOLE_RATE)
        return np.where(holes, 0.0, noisy).astype(np.float32)

    def _camera_rays(self, width, height):
        """Ray directions in the camera frame, (3, H*W), z = 1 (so ray length is z-depth)."""
        key = (width, height)
        if key not in self._rays:
            K = self.intrinsics(width, height)
            v, u = np.mgrid[0:height, 0:width].astype(np.float64) + 0.5
            rays = np.stack(((u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)))
            self._rays[key] = rays.reshape(3, -1)
        return self._rays[key]

    def trace(self, T_wc: ArrayLike, width: int, height: int) -> tuple[FloatArray, np.ndarray, np.ndarray, FloatArray]:
        """Cast the rays of one camera: depth, surface id, normal axis and hit points.

        Returns
        -------
        depth : ndarray of shape (H*W,)
            z-depth in the camera frame (m).
        surface : ndarray of int, shape (H*W,)
            0-5 the room faces (x=0, x=W, y=0, y=D, floor, ceiling), 6+ the boxes.
        axis : ndarray of int, shape (H*W,)
            Axis of the surface normal (0, 1, 2 for x, y, z).
        points : ndarray of shape (3, H*W)
            World hit points, one row per coordinate.
        """
        T_wc = np.asarray(T_wc, dtype=np.float64)
        c = T_wc[:3, 3]
        if np.any(c <= 0.0) or np.any(c >= self.size):
            raise InputError(f"camera centre {c} is outside the room [0, {self.size}]")
        d = T_wc[:3, :3] @ self._camera_rays(width, height)  # world directions, one row per axis
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            # the room: each axis leaves through the wall the ray points to
            t_axis = [np.where(d[a] > 0, self.size[a] - c[a], -c[a]) * inv[a] for a in range(3)]
            t_axis = [np.where(np.isfinite(x), x, np.inf) for x in t_axis]
            axis = np.where(t_axis[0] <= t_axis[1], 0, 1)
            t = np.minimum(t_axis[0], t_axis[1])
            axis = np.where(t_axis[2] < t, 2, axis)
            t = np.minimum(t, t_axis[2])
            surface = 2 * axis + (np.choose(axis, d) > 0)
            # boxes: slab test, nearest entry in front of the camera
            for k, (lo, hi) in enumerate(zip(self.box_lo, self.box_hi, strict=True)):
                near, far = [], []
                for a in range(3):
                    t1, t2 = (lo[a] - c[a]) * inv[a], (hi[a] - c[a]) * inv[a]
                    near.append(np.fmin(t1, t2))
                    far.append(np.fmax(t1, t2))
                t_near = np.maximum(np.maximum(near[0], near[1]), near[2])
                t_far = np.minimum(np.minimum(far[0], far[1]), far[2])
                hit = (t_near <= t_far) & (t_near > 1e-9) & (t_near < t)
                if hit.any():
                    entry = np.where(near[0] >= near[1], 0, 1)
                    entry = np.where(near[2] > np.maximum(near[0], near[1]), 2, entry)
                    t = np.where(hit, t_near, t)
                    axis = np.where(hit, entry, axis)
                    surface = np.where(hit, len(ROOM_FACES) + k, surface)
        points = c[:, None] + t * d
        return t, surface, axis, points

    def render(self, T_wc: ArrayLike, width: int, height: int, *, light: ArrayLike = (1.0, 1.0, 1.0)) -> np.ndarray:
        """Render one RGB float32 image (H, W, 3) in [0, 1] from the camera pose T_wc.

        Parameters
        ----------
        T_wc : array_like of shape (4, 4)
            Camera pose inside the room.
        width, height : int
            Image size in pixels.
        light : (float, float, float)
            RGB gain of the lamp.
        """
        return self.render_with_depth(T_wc, width, height, light=light)[0]

    def render_with_depth(
        self, T_wc: ArrayLike, width: int, height: int, *, light: ArrayLike = (1.0, 1.0, 1.0)
    ) -> tuple[np.ndarray, FloatArray]:  # fmt: skip
        """:meth:`render`'s image and :meth:`depth`'s z-depth (H, W) float32 (m), from one cast of the rays."""
        colour, shade, depth = self.shading(T_wc, width, height)
        image = colour * (shade[:, None] * np.asarray(light, dtype=np.float32))
        return np.clip(image, 0.0, 1.0).reshape(height, width, 3), depth.reshape(height, width).astype(np.float32)

    def shading(self, T_wc: ArrayLike, width: int, height: int) -> tuple[FloatArray, FloatArray, FloatArray]:
        """What :meth:`render` draws before the light: each pixel's texel colour (H*W, 3) float32, the
        lamp's shading (H*W,) float32 and the z-depth (H*W,) (m), from one cast of the rays."""
        depth, surface, axis, points = self.trace(T_wc, width, height)
        x, y, z = points
        # texture coordinates: the two world coordinates across the surface normal
        u = np.where(axis == 0, y, x) * TEXELS_PER_METRE
        v = np.where(axis == 2, y, z) * TEXELS_PER_METRE
        colour = sample_texels(self.textures, surface, u, v, self.texture_filter)
        # Lambert shading from the lamp, with the normal on the side the camera sees
        to_lamp = self.lamp[:, None] - points
        distance2 = np.einsum("ij,ij->j", to_lamp, to_lamp)
        c = np.asarray(T_wc, dtype=np.float64)[:3, 3]
        normal_sign = np.sign(c[axis] - np.choose(axis, points))
        cosine = np.maximum(normal_sign * np.choose(axis, to_lamp), 0.0) / np.sqrt(distance2)
        shade = (0.35 + 0.9 * cosine / (1.0 + 0.15 * distance2)).astype(np.float32)
        return colour, shade, depth


#: The handheld trajectories keep the camera this far (m) from the walls, floor and ceiling.
WALL_MARGIN = 0.2


def scene_trajectory(scene: Scene, frames: int, seed: int, fps: float = 30.0) -> tuple[FloatArray, FloatArray]:
    """A handheld-like trajectory inside the scene, for every seed and length: (timestamps (N,), poses
    (N, 4, 4))."""
    rng = np.random.default_rng(seed)
    W, D, H = scene.size
    return handheld_trajectory(
        frames,
        fps=fps,
        speed=float(rng.uniform(0.2, 0.5)),
        extent=(W / 2 - 0.8, D / 2 - 0.8, 0.25),
        centre=(W / 2, D / 2, 1.4),
        tilt=-0.3,
        bounds=(W / 2 - WALL_MARGIN, D / 2 - WALL_MARGIN, min(1.4, H - 1.4) - WALL_MARGIN),
        seed=int(rng.integers(2**31)),
    )


def path_in_scene(scene: Scene, poses: np.ndarray, name: str = "the path") -> FloatArray:
    """A real camera path (T_wc (N, 4, 4), OpenCV's camera axes) placed in the scene: its first pose at the
    room's centre at 1.4 m, looking along +x, and every later one moved with it (``T_start T_0^-1 T_k``), so
    that its motion is the path's own. An InputError naming ``name`` where it leaves the room (closer than
    :data:`WALL_MARGIN` to a wall, the floor or the ceiling)."""
    W, D, H = scene.size
    start = se3.from_rotation_translation(R_LOOK_ALONG_X, np.array([W / 2, D / 2, 1.4]))
    placed = start @ se3.inverse(poses[0]) @ poses
    c = placed[:, :3, 3]
    outside = np.any((c < WALL_MARGIN) | (c > np.array(scene.size) - WALL_MARGIN), axis=1)
    if outside.any():
        raise InputError(f"{name} leaves the {W:g} x {D:g} x {H:g} m room at pose {int(np.argmax(outside))} "
                         "when its first pose is at the centre: it does not fit")  # fmt: skip
    return placed


def render_sequence(
    scene: Scene,
    poses: np.ndarray,
    width: int,
    height: int,
    *,
    augmentation: Augmentation = Augmentation(),
    seed: int = 0,
) -> Iterator[np.ndarray]:
    """Render frames along scene-frame poses (N, 4, 4); yields RGB uint8 images (H, W, 3)."""
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi, size=4)
    for k, T in enumerate(poses):
        light = np.ones(3)
        if augmentation.lighting:
            s = augmentation.lighting
            light = (1.0 + s * np.sin(0.05 * k + phase[0])) * (1.0 + 0.5 * s * np.sin(0.03 * k + phase[1:]))
        if augmentation.motion_blur > 1 and k > 0:
            previous = poses[k - 1]
            subframes = [se3.interpolate(previous, T, s) for s in np.linspace(0.0, 1.0, augmentation.motion_blur)]
            image = np.mean([scene.render(S, width, height, light=light) for S in subframes], axis=0)
        else:
            image = scene.render(T, width, height, light=light)
        if augmentation.noise:
            image = image + rng.normal(0.0, augmentation.noise, size=image.shape).astype(np.float32)
        yield to_uint8(image)


def to_uint8(image: np.ndarray) -> np.ndarray:
    """A rendered image (H, W, 3) in [0, 1] (clipped) as RGB uint8, rounded."""
    return (np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def write_dataset(
    out_dir: PathLike,
    *,
    frames: int = 300,
    sequences: int = 4,
    seed: int = 0,
    size: tuple[int, int] = (160, 120),
    scene: Scene | None = None,
    augmentation: Augmentation = Augmentation(),
    progress: bool = True,
    overwrite: bool = False,
    depth_noise: float = 0.0,
) -> Path:
    """Render sequences into the 7-Scenes layout (``seq-XX/frame-XXXXXX.color.png``, ``.pose.txt`` and the
    exact depth as ``.depth.png``: uint16 millimetres, 65535 where unknown).

    Parameters
    ----------
    out_dir : str or Path
    frames : int
        Frames per sequence (30 fps).
    sequences : int
        Number of sequences; the last quarter (at least one) goes to TestSplit.txt, the
        others to TrainSplit.txt (empty for a single sequence).
    seed : int
        Picks the trajectories (and the scene when ``scene`` is None).
    size : (int, int)
        Image width and height.
    scene : Scene, optional
        The scene to render (``Scene.demo()`` for the demo models' scene).
    augmentation : Augmentation
    depth_noise : float
        0 for the exact depth; else the Kinect-like depth of :meth:`Scene.sensor_depth` with this c
        (sigma_z = c z^2).

    Returns
    -------
    Path
        ``out_dir``.
    """
    from tqdm import tqdm

    if not (np.isfinite(depth_noise) and 0.0 <= depth_noise <= 0.1):
        raise InputError(
            f"depth_noise must be in [0, 0.1] (sigma_z = c z^2, a Kinect's c is 1.4e-3), got {depth_noise}"
        )
    if frames < 1 or sequences < 1:
        raise InputError(f"need at least one frame and one sequence, got frames={frames}, sequences={sequences}")
    width, height = (int(s) for s in size)
    if not (MIN_SIDE <= width <= MAX_SIDE and MIN_SIDE <= height <= MAX_SIDE):
        raise InputError(f"image size must be {MIN_SIDE} to {MAX_SIDE} pixels a side, got {width}x{height}")
    scene = Scene(seed) if scene is None else scene
    out = Path(out_dir)
    check_size(out, frames, sequences, width, height)
    prepare_folder(out, overwrite)
    info = {"scene_seed": scene.seed, "trajectory_seed": seed, "size": [width, height], "fps": 30.0,
            "textures": scene.texture_filter}  # fmt: skip
    info["dataset_from_scene"] = DATASET_FROM_SCENE.tolist()
    info["intrinsics"] = Scene.intrinsics(width, height).tolist()
    info["intrinsics_opencv"] = Scene.opencv_intrinsics(width, height).tolist()
    finished = 0
    try:
        (out / "scene.json").write_text(json.dumps(info, indent=2) + "\n")
        with tqdm(total=frames * sequences, desc="rendering", unit="frame", disable=not progress) as bar:
            for n in range(1, sequences + 1):
                partial = out / f".seq-{n:02d}.partial"  # renamed when complete: no seq-XX is ever half-written
                _write_sequence(partial, scene, seed, n, frames, (width, height), augmentation, depth_noise, bar)
                partial.rename(out / f"seq-{n:02d}")
                finished = n
        train, test = split_numbers(sequences)  # the split files last: they mark the dataset complete
        (out / "pose_stats.txt").write_text("0.0 0.0 0.0\n1.0 1.0 1.0\n")
        (out / "TrainSplit.txt").write_text("".join(f"sequence{n}\n" for n in train))
        (out / "TestSplit.txt").write_text("".join(f"sequence{n}\n" for n in test))
    except BaseException:  # a full disk, an interrupt: the finished sequences stay, readable; nothing partial
        shutil.rmtree(out / f".seq-{finished + 1:02d}.partial", ignore_errors=True)
        if finished == 0:
            (out / "scene.json").unlink(missing_ok=True)
        raise
    return out


def _write_sequence(folder, scene, seed, n, frames, size, augmentation, depth_noise, bar):
    """Render sequence ``n`` of the dataset into ``folder`` (made new): its images, poses and depth."""
    width, height = size
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir()
    trajectory_seed = int(np.random.default_rng([seed, n]).integers(2**31))
    _, poses = scene_trajectory(scene, frames, trajectory_seed)
    images = render_sequence(scene, poses, width, height, augmentation=augmentation, seed=trajectory_seed)
    rng = np.random.default_rng([trajectory_seed, 1])  # the depth's noise
    for k, (T, image) in enumerate(zip(poses, images, strict=True)):
        write_image(folder / f"frame-{k:06d}.color.png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        np.savetxt(folder / f"frame-{k:06d}.pose.txt", DATASET_FROM_SCENE @ T, fmt="%.10f")
        depth = scene.sensor_depth(T, width, height, rng, depth_noise) if depth_noise else scene.depth(T, width, height)
        write_image(folder / f"frame-{k:06d}.depth.png", depth_millimetres(depth))
        bar.update()
