"""Training segmentation networks: Dice loss (thesis) with optional BCE, AdamW,
augmentation by flips and 90-degree turns, validation IoU per epoch, the best epoch kept,
seeded, device chosen at run time.  Checkpoints store the weights, the model name, its
widths and the DEM normalisation."""

from __future__ import annotations

import copy
import time
from dataclasses import asdict, dataclass
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from reefcensus.errors import InputError
from reefcensus.progress import progress_bar
from reefcensus.segment.data import Tile
from reefcensus.segment.models import THESIS_FEATURES, build_model, uses_dem
from reefcensus.torch_utils import (
    bundled_files,
    choose_device,
    load_payload,
    require_torch,
    resolve_bundled,
    seed_everything,
)

CHECKPOINT_FORMAT = "reefcensus-segmenter"


def bundled_segmenters() -> dict[str, Path]:
    """Segmentation checkpoints that ship with the package, by name."""
    return bundled_files("reefcensus.segment")


def resolve_segmenter(name_or_path: str | PathLike[str]) -> Path:
    return resolve_bundled(name_or_path, "reefcensus.segment", "segmentation checkpoint")


@dataclass(frozen=True, kw_only=True)
class SegmentConfig:
    model: str = "unet"
    features: tuple[int, ...] = THESIS_FEATURES
    epochs: int = 30
    batch_size: int = 4
    lr: float = 1e-3
    weight_decay: float = 1e-4
    #: weight of binary cross-entropy added to the Dice loss (0: Dice only, as the thesis)
    bce_weight: float = 0.0
    augment: bool = True
    dem_normalisation: str = "local-min"
    seed: int = 0
    device: str | None = None


def dice_loss(logits, target, valid, eps: float = 1.0):
    """Soft Dice loss of sigmoid(logits) against a binary target over valid pixels:
    1 - (2 sum(p t) + eps) / (sum(p) + sum(t) + eps), per image, averaged."""
    torch, _ = require_torch("Segmentation")
    p = torch.sigmoid(logits[:, 0]) * valid
    t = target * valid
    inter = (p * t).flatten(1).sum(1)
    denom = p.flatten(1).sum(1) + t.flatten(1).sum(1)
    return (1 - (2 * inter + eps) / (denom + eps)).mean()


def tile_inputs(tiles: list[Tile], model: str):
    """(N, C, H, W) float tensor: RGB, plus the DEM for models that use it."""
    torch, _ = require_torch("Segmentation")
    arrays = [np.concatenate([t.image, t.dem]) if uses_dem(model) else t.image for t in tiles]
    return torch.from_numpy(np.stack(arrays).astype(np.float32))


def _augment(x: np.ndarray, y: np.ndarray, v: np.ndarray, rng: np.random.Generator):
    k = int(rng.integers(0, 4))
    flip = rng.uniform() < 0.5
    out = []
    for a in (x, y, v):
        a = np.rot90(a, k, axes=(-2, -1))
        out.append(np.ascontiguousarray(a[..., ::-1] if flip else a))
    return out


def iou(pred: np.ndarray, truth: np.ndarray, valid: np.ndarray) -> float:
    """Intersection over union of class 1 over valid pixels (1.0 when both are empty)."""
    p, t = pred[valid].astype(bool), truth[valid] == 1
    union = (p | t).sum()
    return float((p & t).sum() / union) if union else 1.0


@dataclass(kw_only=True, eq=False)
class Segmenter:
    model: Any
    config: SegmentConfig
    history: list[dict]

    @property
    def device(self):
        return next(self.model.parameters()).device

    def predict_tiles(self, tiles: list[Tile], batch_size: int = 4) -> np.ndarray:
        """(N, H, W) probabilities of class 1."""
        torch, _ = require_torch("Segmentation")
        self.model.eval()
        out = []
        with torch.inference_mode():
            for i in range(0, len(tiles), batch_size):
                x = tile_inputs(tiles[i : i + batch_size], self.config.model).to(self.device)
                out.append(torch.sigmoid(self.model(x)[:, 0]).cpu().numpy())
        return np.concatenate(out) if out else np.zeros((0, 1, 1))

    def save(self, path: str | PathLike[str]) -> Path:
        torch, _ = require_torch("Segmentation")
        from reefcensus.report.writers import atomic_path

        cfg = asdict(self.config)
        cfg["features"] = list(cfg["features"])
        state = {k: v.detach().cpu() for k, v in self.model.state_dict().items()}
        with atomic_path(path) as tmp:
            torch.save(
                {
                    "format": CHECKPOINT_FORMAT,
                    "config": cfg,
                    "history": self.history,
                    "state_dict": state,
                },
                tmp,
            )
        return Path(path)

    @classmethod
    def load(cls, path: str | PathLike[str], *, device=None) -> Segmenter:
        torch, _ = require_torch("Segmentation")
        path = resolve_segmenter(path)
        payload = load_payload(path, torch)
        if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
            raise InputError(
                path,
                "not a reefcensus segmentation checkpoint",
                field="format",
                expected=CHECKPOINT_FORMAT,
            )
        cfg = dict(payload["config"])
        cfg["features"] = tuple(cfg["features"])
        config = SegmentConfig(**cfg)
        model = build_model(config.model, features=config.features)
        model.load_state_dict(payload["state_dict"])
        model.to(choose_device(device)).eval()
        return cls(model=model, config=config, history=payload.get("history", []))


def train_segmenter(
    train: list[Tile],
    val: list[Tile] | None = None,
    config: SegmentConfig | None = None,
    *,
    show_progress: bool = True,
) -> Segmenter:
    """Train ``config.model`` on tiles with masks; keeps the epoch of best validation IoU
    (mean over validation tiles) when ``val`` is given, else the last."""
    torch, _ = require_torch("Segmentation")
    cfg = config or SegmentConfig()
    if not train:
        raise ValueError("no training tiles")
    if any(t.mask is None for t in train + (val or [])):
        raise ValueError("every training and validation tile needs a mask")
    seed_everything(cfg.seed)
    device = choose_device(cfg.device)
    model = build_model(cfg.model, features=cfg.features).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    rng = np.random.default_rng(cfg.seed)
    x_all = tile_inputs(train, cfg.model).numpy()
    y_all = np.stack([(t.truth == 1).astype(np.float32) for t in train])
    v_all = np.stack([(t.truth != 255).astype(np.float32) for t in train])
    seg = Segmenter(model=model, config=cfg, history=[])
    best, best_state = -1.0, None
    steps = cfg.epochs * int(np.ceil(len(train) / cfg.batch_size))
    t0 = time.perf_counter()
    with progress_bar(steps, description=f"training {cfg.model}", enabled=show_progress) as bar:
        for epoch in range(cfg.epochs):
            model.train()
            order = rng.permutation(len(train))
            losses = []
            for i in range(0, len(order), cfg.batch_size):
                idx = order[i : i + cfg.batch_size]
                xs, ys, vs = [], [], []
                for j in idx:
                    x, y, v = x_all[j], y_all[j], v_all[j]
                    if cfg.augment:
                        x, y, v = _augment(x, y, v, rng)
                    xs.append(x)
                    ys.append(y)
                    vs.append(v)
                x = torch.from_numpy(np.stack(xs)).to(device)
                y = torch.from_numpy(np.stack(ys)).to(device)
                v = torch.from_numpy(np.stack(vs)).to(device)
                logits = model(x)
                loss = dice_loss(logits, y, v)
                if cfg.bce_weight > 0:
                    bce = torch.nn.functional.binary_cross_entropy_with_logits(
                        logits[:, 0], y, weight=v
                    )
                    loss = loss + cfg.bce_weight * bce
                opt.zero_grad()
                loss.backward()
                opt.step()
                losses.append(float(loss.detach()))
                bar.advance(1, description=f"training {cfg.model}  loss {losses[-1]:.3f}")
            record = {
                "epoch": epoch + 1,
                "loss": float(np.mean(losses)),
                "seconds": time.perf_counter() - t0,
            }
            if val:
                probs = seg.predict_tiles(val)
                record["val_iou"] = float(
                    np.mean(
                        [
                            iou(p > 0.5, t.truth, t.truth != 255)
                            for p, t in zip(probs, val, strict=True)
                        ]
                    )
                )
                if record["val_iou"] > best:
                    best, best_state = record["val_iou"], copy.deepcopy(model.state_dict())
            seg.history.append(record)
    if best_state is not None:
        model.load_state_dict(best_state)
    model.eval()
    return seg
