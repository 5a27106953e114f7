"""A second "site" from a simulated mosaic: darker, bluer and blurred (domain shift).

Real surveys differ in water colour, light and camera focus; a detector trained on one
survey loses accuracy on another (thesis Table 4.1).  This turns a simulated mosaic into
such a survey, keeping its georeferencing and its truth.
"""

from __future__ import annotations

from os import PathLike
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter

#: per-band gain (R, G, B): red is absorbed first in deeper or murkier water
DARK_BLUE = (0.3, 0.55, 0.95)


def shift_domain(
    src: str | PathLike[str],
    dst: str | PathLike[str],
    *,
    gain: tuple[float, float, float] = DARK_BLUE,
    blur_sigma_px: float = 1.5,
    haze: float = 0.3,
) -> Path:
    """Write ``dst``: ``src`` with per-band ``gain``, a blue-green ``haze`` (share of the
    water colour mixed in) and a Gaussian blur; nodata stays nodata."""
    import rasterio

    with rasterio.open(src) as ds:
        profile = ds.profile
        data = ds.read().astype(np.float32)
        valid = ds.dataset_mask() > 0
    water = np.array([15.0, 70.0, 95.0], np.float32)[:, None, None]
    out = data[:3] * np.array(gain, np.float32)[:, None, None]
    out = (1 - haze) * out + haze * water
    if blur_sigma_px > 0:
        out = np.stack([gaussian_filter(b, blur_sigma_px) for b in out])
    out = np.clip(out, 1, 255)
    out[:, ~valid] = 0
    dst = Path(dst)
    with rasterio.open(dst, "w", **profile) as ds:
        ds.write(out.astype(profile["dtype"]))
    return dst
