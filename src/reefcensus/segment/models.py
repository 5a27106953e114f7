"""The three segmentation networks of thesis 6.3, in plain PyTorch.

- ``unet``: the Ronneberger U-Net (filters 32, 64, 128, 256, 512; two 3x3 conv + BatchNorm +
  ReLU per block; max pooling down; 2x2 transposed convolution up; skip concatenation);
- ``unet-rgbd``: the same with 4 input channels (RGB + DEM stacked);
- ``wnet``: a second encoder arm of the same structure for the DEM, whose feature maps are
  concatenated with the image encoder's at every down-sampling block and with the final
  up-sampling block (thesis Fig. 6.5).

Models are picked by name from :data:`MODELS`; ``features`` is configurable so that CPU
tests use tiny widths.  Outputs are logits, (N, n_classes, H, W).
"""

from __future__ import annotations

from collections.abc import Sequence

from reefcensus.errors import MissingDependencyError

try:
    import torch
    from torch import nn
except ImportError:  # pragma: no cover - the ml extra is missing
    raise MissingDependencyError("torch", "ml", "Segmentation") from None

THESIS_FEATURES = (32, 64, 128, 256, 512)


class ConvBlock(nn.Module):
    """Two 3x3 convolutions, each with BatchNorm and ReLU."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(c_in, c_out, 3, padding=1, bias=False),
            nn.BatchNorm2d(c_out),
            nn.ReLU(inplace=True),
            nn.Conv2d(c_out, c_out, 3, padding=1, bias=False),
            nn.BatchNorm2d(c_out),
            nn.ReLU(inplace=True),
        )

    def forward(self, x):
        return self.body(x)


class Encoder(nn.Module):
    """Conv blocks at each level, max pooling between them; ``extra[i]`` channels are
    concatenated to the input of block ``i + 1`` (the W-Net's DEM features)."""

    def __init__(self, c_in: int, features: Sequence[int], extra: Sequence[int] = ()) -> None:
        super().__init__()
        extra = list(extra) + [0] * (len(features) - len(extra))
        blocks, c = [], c_in
        for i, f in enumerate(features):
            blocks.append(ConvBlock(c + (extra[i - 1] if i else 0), f))
            c = f
        self.blocks = nn.ModuleList(blocks)
        self.pool = nn.MaxPool2d(2)

    def forward(self, x, side: Sequence | None = None) -> list:
        skips: list = []
        for i, block in enumerate(self.blocks):
            if i:
                prev = skips[-1] if side is None else torch.cat([skips[-1], side[i - 1]], 1)
                x = self.pool(prev)
            x = block(x)
            skips.append(x)
        return skips


class Decoder(nn.Module):
    """2x2 transposed convolutions up, concatenating the encoder's skips; ``final_extra``
    channels are concatenated at the last up-sampling block."""

    def __init__(self, features: Sequence[int], n_classes: int, final_extra: int = 0) -> None:
        super().__init__()
        rev = list(features)[::-1]
        self.ups = nn.ModuleList(
            nn.ConvTranspose2d(rev[i], rev[i + 1], 2, stride=2) for i in range(len(rev) - 1)
        )
        self.blocks = nn.ModuleList(
            ConvBlock(2 * rev[i + 1] + (final_extra if i == len(rev) - 2 else 0), rev[i + 1])
            for i in range(len(rev) - 1)
        )
        self.head = nn.Conv2d(rev[-1], n_classes, 1)

    def forward(self, skips: list, final_side=None):
        x = skips[-1]
        for i, (up, block) in enumerate(zip(self.ups, self.blocks, strict=True)):
            skip = skips[-2 - i]
            parts = [up(x), skip]
            if final_side is not None and i == len(self.blocks) - 1:
                parts.append(final_side)
            x = block(torch.cat(parts, 1))
        return self.head(x)


class UNet(nn.Module):
    def __init__(
        self, in_channels: int = 3, n_classes: int = 1, features: Sequence[int] = THESIS_FEATURES
    ) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.encoder = Encoder(in_channels, features)
        self.decoder = Decoder(features, n_classes)

    def forward(self, x):
        return self.decoder(self.encoder(x))


class WNet(nn.Module):
    """U-Net on RGB with a DEM encoder arm fused at every down-sampling and the last up."""

    def __init__(
        self,
        in_channels: int = 3,
        dem_channels: int = 1,
        n_classes: int = 1,
        features: Sequence[int] = THESIS_FEATURES,
    ) -> None:
        super().__init__()
        self.in_channels = in_channels + dem_channels
        self.n_image = in_channels
        # the DEM arm needs only the levels that feed a down-sampling (not the bottleneck)
        self.dem_encoder = Encoder(dem_channels, features[:-1])
        self.encoder = Encoder(in_channels, features, extra=features[:-1])
        self.decoder = Decoder(features, n_classes, final_extra=features[0])

    def forward(self, x):
        image, dem = x[:, : self.n_image], x[:, self.n_image :]
        d = self.dem_encoder(dem)
        return self.decoder(self.encoder(image, side=d), final_side=d[0])


def _unet(n_classes: int, features) -> nn.Module:
    return UNet(3, n_classes, features)


def _unet_rgbd(n_classes: int, features) -> nn.Module:
    return UNet(4, n_classes, features)


def _wnet(n_classes: int, features) -> nn.Module:
    return WNet(3, 1, n_classes, features)


#: name -> (factory, uses the DEM)
MODELS = {"unet": (_unet, False), "unet-rgbd": (_unet_rgbd, True), "wnet": (_wnet, True)}


def build_model(
    name: str, *, n_classes: int = 1, features: Sequence[int] = THESIS_FEATURES
) -> nn.Module:
    """A segmentation network by name (``unet``, ``unet-rgbd``, ``wnet``)."""
    if name not in MODELS:
        raise ValueError(f"unknown model '{name}' (one of {sorted(MODELS)})")
    return MODELS[name][0](n_classes, tuple(features))


def uses_dem(name: str) -> bool:
    return MODELS[name][1]
