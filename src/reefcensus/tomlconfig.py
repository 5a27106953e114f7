"""TOML settings files (``survey.toml``, ``pipeline.toml``) read into pydantic models, with one
kind of error: the file, the key, what was wrong, and for a misspelt key the one meant."""

from __future__ import annotations

import difflib
import tomllib
import typing
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from reefcensus.errors import InputError

M = TypeVar("M", bound=BaseModel)


def load_toml(path: str | Path, model: type[M], what: str) -> M:
    """``model`` validated from the TOML file at ``path`` (``what`` names the file's kind)."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file not found", expected=what)
    if path.is_dir():
        raise InputError(path, "is a folder", expected=what)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise InputError(path, "not a text file", expected=what) from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(path, f"not valid TOML: {exc}", expected=what) from None
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise validation_error(path, exc, model) from None


def validation_error(path: Path, exc: ValidationError, model: type[BaseModel]) -> InputError:
    """The first problem pydantic found, as an :class:`InputError` naming the key."""
    errors = sorted(exc.errors(), key=lambda e: e["type"] != "extra_forbidden")  # typos first
    err = errors[0]
    loc = [str(p) for p in err["loc"]]
    given = err.get("input")
    message = err["msg"]
    if err["type"] == "extra_forbidden":
        message = "unknown key"
        known = _keys_at(model, err["loc"][:-1])
        close = difflib.get_close_matches(loc[-1], known, n=1, cutoff=0.6)
        if close:
            message += f" (did you mean '{close[0]}'?)"
        elif known:
            message += f" (expected one of {', '.join(sorted(known))})"
    elif given is not None and not isinstance(given, dict):
        message += f", got {given!r}"
    if len(errors) > 1:
        message += f" (and {len(errors) - 1} more problem(s))"
    return InputError(path, message, field=".".join(loc))


def _keys_at(model: type[BaseModel], loc: tuple[Any, ...]) -> list[str]:
    """The keys the section at ``loc`` (a pydantic error location) accepts."""
    current: Any = model
    for part in loc:
        if isinstance(part, int):  # a list item: the list's element type
            continue
        sub = _model_of(current)
        if sub is None or str(part) not in sub.model_fields:
            return []
        current = sub.model_fields[str(part)].annotation
    sub = _model_of(current)
    if sub is None:
        return []
    return [f.alias or name for name, f in sub.model_fields.items()]


def _model_of(annotation: Any) -> type[BaseModel] | None:
    """The pydantic model inside an annotation (``X``, ``X | None``, ``list[X]``)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        found = _model_of(arg)
        if found is not None:
            return found
    return None
