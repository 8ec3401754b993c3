"""Schema helpers every config section is parsed with: where we are (:class:`Ctx`), key checks,
numbers, vectors, agent ids, and reading the YAML file.

Every rejection is a :class:`~swarm.errors.ConfigError` with one line naming the file and the
field (``formation.edges[3]``) and what is wrong.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml

from swarm.errors import ConfigError


class Ctx:
    """Where we are in the file, for error messages."""

    def __init__(self, path: Path | str):
        self.path = str(path)

    def fail(self, where: str, what: str) -> ConfigError:
        return ConfigError(f"{self.path}: {where}: {what}")


def check_keys(ctx: Ctx, where: str, obj: Any, required: set[str], optional: set[str] = frozenset()) -> dict:
    if not isinstance(obj, dict):
        raise ctx.fail(where, f"expected a mapping, got {type(obj).__name__}")
    keys = {str(k) for k in obj}
    unknown = sorted(keys - required - set(optional))
    if unknown:
        allowed = ", ".join(sorted(required | set(optional)))
        raise ctx.fail(where, f"unknown key(s) {', '.join(unknown)} (allowed: {allowed})")
    missing = sorted(required - keys)
    if missing:
        raise ctx.fail(where, f"missing key(s) {', '.join(missing)}")
    return {str(k): v for k, v in obj.items()}


def as_float(ctx: Ctx, where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ctx.fail(where, f"expected a number, got {v!r}")
    x = float(v)
    if not np.isfinite(x):
        raise ctx.fail(where, f"expected a finite number, got {v!r}")
    return x


def positive(ctx: Ctx, where: str, v: Any) -> float:
    x = as_float(ctx, where, v)
    if x <= 0:
        raise ctx.fail(where, f"must be > 0, got {v!r}")
    return x


def as_vector(ctx: Ctx, where: str, v: Any, sizes: tuple[int, ...] = (3,)) -> np.ndarray:
    if not isinstance(v, (list, tuple)) or len(v) not in sizes:
        raise ctx.fail(where, f"expected a list of {' or '.join(map(str, sizes))} numbers, got {v!r}")
    return np.array([as_float(ctx, f"{where}[{k}]", x) for k, x in enumerate(v)])


def agent_id(ctx: Ctx, where: str, v: Any) -> str:
    if isinstance(v, bool) or not isinstance(v, (int, str)) or (isinstance(v, str) and not v.strip()):
        raise ctx.fail(where, f"agent ids are integers or names, got {v!r}")
    return str(v).strip()




def int_in(ctx: Ctx, where: str, v: Any, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise ctx.fail(where, f"expected an integer in {lo}..{hi}, got {v!r}")
    return int(v)


def load_yaml(path: Path) -> Any:
    """The file's YAML document (ConfigError naming the line of a syntax error)."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        if mark is not None:
            raise ConfigError(f"{path}:{mark.line + 1}:{mark.column + 1}: YAML syntax error: {problem}") from None
        raise ConfigError(f"{path}: YAML syntax error: {problem}") from None
