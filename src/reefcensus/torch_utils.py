"""Shared helpers for the torch-based stages (detection, segmentation): the lazy import with
a message naming the extra, the device chosen at run time, and seeding."""

from __future__ import annotations

import random
from importlib import resources
from os import PathLike
from pathlib import Path
from types import ModuleType

import numpy as np

from reefcensus.errors import InputError, MissingDependencyError


def require_torch(feature: str) -> tuple[ModuleType, ModuleType]:
    """``(torch, torchvision)``, or a :class:`MissingDependencyError` naming the ``ml`` extra."""
    try:
        import torch
        import torchvision
    except ImportError as e:
        raise MissingDependencyError(e.name or "torch", "ml", feature) from None
    return torch, torchvision


def choose_device(device: str | None = None):
    """``device`` if given ('cpu', 'cuda', 'cuda:1'); else CUDA when available, else CPU."""
    torch, _ = require_torch("Choosing a device")
    if device in (None, "", "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device '{device}' was asked for but CUDA is not available here")
    return dev


def seed_everything(seed: int) -> None:
    """Seed Python, numpy and torch (CPU and CUDA) for a reproducible run."""
    torch, _ = require_torch("Seeding")
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 (third-party code that uses the global RNG)
    torch.manual_seed(seed)


def bundled_files(package: str) -> dict[str, Path]:
    """Checkpoints shipped in ``package``'s ``checkpoints`` folder, by name (file stem)."""
    root = Path(str(resources.files(package) / "checkpoints"))
    return {p.stem: p for p in sorted(root.glob("*.pt"))} if root.is_dir() else {}


def resolve_bundled(name_or_path: str | PathLike[str], package: str, what: str) -> Path:
    """A checkpoint file, or the bundled one of that name; an :class:`InputError` naming
    the bundled ones otherwise."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    bundled = bundled_files(package)
    if str(name_or_path) in bundled:
        return bundled[str(name_or_path)]
    raise InputError(
        p,
        f"no such {what} file or bundled name",
        expected=f"a .pt file or one of {sorted(bundled)}",
    )


def load_payload(path: Path, torch: ModuleType):
    """A checkpoint file's contents (tensors and plain types only: ``weights_only``); a file
    that is not one is an error naming it, with the first line of torch's reason."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        first = next((ln for ln in str(e).splitlines() if ln.strip()), type(e).__name__)
        raise InputError(
            path, f"not a PyTorch checkpoint ({first[:160]})", expected="a .pt file"
        ) from e
