"""Procedural textures of the synthetic room: value noise under stripes, checks and dots, with posters and
grain; deterministic from the random generator given."""

import cv2
import numpy as np

__all__ = ["make_texture", "sample_texels", "TEXTURE_SIZE", "TEXTURE_FILTERS"]

#: Texture side (texels).
TEXTURE_SIZE = 256
#: How a pixel samples a texture: the nearest texel, or the four around it weighted bilinearly.
TEXTURE_FILTERS = ("nearest", "bilinear")


def sample_texels(
    textures: np.ndarray, surface: np.ndarray, u: np.ndarray, v: np.ndarray, texture_filter: str = "nearest"
) -> np.ndarray:  # fmt: skip
    """The colours (P, 3) of textures (S, T, T, 3) at texel coordinates (u, v) (P,) on each pixel's
    ``surface`` (P,), wrapped around: the nearest texel, or with ``"bilinear"`` the four around (texel
    centres at half coordinates), weighted by their distances."""
    if texture_filter == "nearest":
        return textures[surface, np.floor(v).astype(np.intp) % TEXTURE_SIZE, np.floor(u).astype(np.intp) % TEXTURE_SIZE]
    u, v = u - 0.5, v - 0.5
    u0, v0 = np.floor(u), np.floor(v)
    a, b = (u - u0).astype(np.float32)[:, None], (v - v0).astype(np.float32)[:, None]
    iu, iv = u0.astype(np.intp) % TEXTURE_SIZE, v0.astype(np.intp) % TEXTURE_SIZE
    ju, jv = (iu + 1) % TEXTURE_SIZE, (iv + 1) % TEXTURE_SIZE
    top = (1 - a) * textures[surface, iv, iu] + a * textures[surface, iv, ju]
    bottom = (1 - a) * textures[surface, jv, iu] + a * textures[surface, jv, ju]
    return (1 - b) * top + b * bottom


def _value_noise(rng, size, cells):
    """Smooth random field in [0, 1] of shape (size, size): bicubic upsampling of random cells."""
    grid = rng.random((cells, cells)).astype(np.float32)
    tiled = np.tile(grid, (3, 3))  # wrap so the texture tiles seamlessly
    big = cv2.resize(tiled, (3 * size, 3 * size), interpolation=cv2.INTER_CUBIC)
    field = big[size : 2 * size, size : 2 * size]
    return (field - field.min()) / max(float(np.ptp(field)), 1e-6)


def _random_colour(rng):
    hsv = np.uint8([[[rng.integers(0, 180), rng.integers(90, 255), rng.integers(90, 255)]]])
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0].astype(np.float32) / 255.0


def _stripes(rng, image, x, y):
    angle, period = rng.uniform(0, np.pi), int(rng.integers(2, 9))
    wave = np.sin(2 * np.pi * period * (np.cos(angle) * x + np.sin(angle) * y))
    return np.where((wave > 0)[..., None], image, 0.6 * image + 0.4 * _random_colour(rng))


def _checkers(rng, image, x, y):
    period = int(rng.integers(2, 8))
    checks = ((np.floor(x * period) + np.floor(y * period)) % 2).astype(bool)
    return np.where(checks[..., None], image, 0.5 * image + 0.5 * _random_colour(rng))


def _dots(rng, image, x, y):
    period = int(rng.integers(3, 8))
    fx, fy = (x * period) % 1 - 0.5, (y * period) % 1 - 0.5
    return np.where((fx * fx + fy * fy < 0.08)[..., None], _random_colour(rng), image)


_PATTERNS = (_stripes, _checkers, _dots)


def make_texture(rng: np.random.Generator, size: int = TEXTURE_SIZE) -> np.ndarray:
    """One procedural texture (size, size, 3) float32 in [0, 1]."""
    a, b = _random_colour(rng), _random_colour(rng)
    noise = _value_noise(rng, size, int(rng.integers(4, 12)))
    image = a * noise[..., None] + b * (1.0 - noise[..., None])
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
    for pattern in rng.choice(3, size=int(rng.integers(1, 3)), replace=False):
        image = _PATTERNS[pattern](rng, image, x, y)
    for _ in range(int(rng.integers(2, 6))):  # posters
        w, h = rng.integers(size // 10, size // 3, size=2)
        x0, y0 = rng.integers(0, size - w), rng.integers(0, size - h)
        poster = _random_colour(rng) * (0.6 + 0.4 * _value_noise(rng, size, 16)[y0 : y0 + h, x0 : x0 + w, None])
        image[y0 : y0 + h, x0 : x0 + w] = poster
    grain = rng.normal(0.0, 0.03, size=(size, size, 1)).astype(np.float32)
    return np.clip(image + grain, 0.0, 1.0).astype(np.float32)
