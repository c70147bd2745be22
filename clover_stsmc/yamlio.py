"""YAML loading that remembers where each key was, so errors can name the line."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError

MAX_FILE_BYTES = 8 * 1024 * 1024


class LineDict(dict):
    """A mapping that knows the 1-based line of each of its keys."""

    lines: dict

    def line_of(self, key) -> int | None:
        return getattr(self, "lines", {}).get(key)


class _Loader(yaml.SafeLoader):
    pass


def _construct_mapping(loader: _Loader, node: yaml.MappingNode) -> LineDict:
    loader.flatten_mapping(node)
    out = LineDict()
    out.lines = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=True)
        try:
            hash(key)
        except TypeError:
            raise yaml.constructor.ConstructorError(None, None, "unhashable key", key_node.start_mark)
        if key in out:
            raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
        out[key] = loader.construct_object(value_node, deep=True)
        out.lines[key] = key_node.start_mark.line + 1
    return out


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def load_yaml(path: str | Path, what: str = "file") -> Any:
    """Parse a YAML file; any problem becomes a one-line ConfigError naming the file."""
    p = Path(path)
    src = str(path)
    if not p.exists():
        raise ConfigError(src, what, "no such file; check the path")
    if not p.is_file():
        raise ConfigError(src, what, "is not a regular file")
    if p.stat().st_size > MAX_FILE_BYTES:
        raise ConfigError(src, what, f"larger than {MAX_FILE_BYTES // (1024 * 1024)} MiB; is this the right file?")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ConfigError(src, what, "is not UTF-8 text")
    except OSError as exc:
        raise ConfigError(src, what, f"cannot be read ({exc.strerror})")
    return parse_yaml(text, src, what)


def parse_yaml(text: str, source: str, what: str = "file") -> Any:
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 - SafeLoader subclass
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        raise ConfigError(source, what, f"not valid YAML ({exc.problem or exc.context})", line)
    except (yaml.YAMLError, RecursionError, ValueError) as exc:
        raise ConfigError(source, what, f"not valid YAML ({type(exc).__name__})")


class Fields:
    """Typed, bounded reads from one YAML mapping; every failure names source, field and line."""

    def __init__(self, data: Any, source: str, prefix: str, line: int | None = None):
        if data is None:
            data = LineDict()
        if not isinstance(data, dict):
            raise ConfigError(source, prefix or "document", f"must be a mapping, got {type(data).__name__}", line)
        self.data, self.source, self.prefix = data, source, prefix
        self.line = line
        self._used: set = set()

    def name(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def line_of(self, key) -> int | None:
        if isinstance(self.data, LineDict):
            return self.data.line_of(key) or self.line
        return self.line

    def fail(self, key: str, problem: str):
        raise ConfigError(self.source, self.name(key), problem, self.line_of(key))

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default=None):
        self._used.add(key)
        return self.data.get(key, default)

    def number(self, key: str, default: float, lo: float = -math.inf, hi: float = math.inf,
               lo_open: bool = False, integer: bool = False) -> float:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(key, f"must be a number, got {v!r}")
        if integer and not float(v).is_integer():
            self.fail(key, f"must be a whole number, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            self.fail(key, f"must be finite, got {v!r}")
        if v < lo or v > hi or (lo_open and v == lo):
            lo_s = "(" if lo_open else "["
            self.fail(key, f"must lie in {lo_s}{lo:g}, {hi:g}], got {v:g}")
        return int(v) if integer else v

    def vector3(self, key: str, default, lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False):
        """A scalar (same on all axes) or a list of three numbers [x, y, z]."""
        v = self.raw(key, default)
        items = v if isinstance(v, (list, tuple)) else [v] * 3
        if len(items) != 3:
            self.fail(key, f"must be a number or a list of 3 numbers [x, y, z], got {len(items)} items")
        out = []
        for it in items:
            if isinstance(it, bool) or not isinstance(it, (int, float)) or not math.isfinite(float(it)):
                self.fail(key, f"must hold finite numbers, got {it!r}")
            if it < lo or it > hi or (lo_open and it == lo):
                self.fail(key, f"values must lie in {'(' if lo_open else '['}{lo:g}, {hi:g}], got {it!r}")
            out.append(float(it))
        return tuple(out)

    def choice(self, key: str, default: str, options) -> str:
        v = self.raw(key, default)
        if not isinstance(v, str) or v not in options:
            self.fail(key, f"must be one of {', '.join(options)}; got {v!r}")
        return v

    def boolean(self, key: str, default: bool) -> bool:
        v = self.raw(key, default)
        if not isinstance(v, bool):
            self.fail(key, f"must be true or false, got {v!r}")
        return v

    def text(self, key: str, default: str | None) -> str | None:
        v = self.raw(key, default)
        if v is not None and not isinstance(v, str):
            self.fail(key, f"must be text, got {v!r}")
        return v

    def sub(self, key: str) -> "Fields":
        self._used.add(key)
        return Fields(self.data.get(key), self.source, self.name(key), self.line_of(key))

    def done(self):
        """Reject unknown keys: a typo must not silently fall back to a default."""
        for key in self.data:
            if key not in self._used:
                self.fail(str(key), f"unknown setting; known here: {', '.join(sorted(map(str, self._used)))}")
