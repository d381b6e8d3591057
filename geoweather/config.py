"""Config plumbing shared by every frozen config dataclass: validation, parsing, TOML.

Configs are frozen dataclasses with physical names and units, validated in `__post_init__`
through the `check_*` helpers below, so that bad input fails with one line naming the field.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import os
import sys
import types
import typing
from pathlib import Path
from typing import Any, Mapping

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on 3.10 only
    import tomli as tomllib


class ConfigError(ValueError):
    """Bad input: the message is one line naming the file or field."""


# --- field validation ------------------------------------------------------------------------
def check_finite(where: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ConfigError(f"{where}: must be finite, got {value!r}")
    return v


def check_positive(where: str, value: float, *, allow_zero: bool = False) -> float:
    v = check_finite(where, value)
    if v < 0 or (v == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ConfigError(f"{where}: must be {bound}, got {value!r}")
    return v


def check_range(where: str, value: float, lo: float, hi: float) -> float:
    v = check_finite(where, value)
    if not lo <= v <= hi:
        raise ConfigError(f"{where}: must be in [{lo}, {hi}], got {value!r}")
    return v


def check_color(where: str, value: Any) -> tuple[float, float, float]:
    try:
        c = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: expected 3 numbers in [0, 1], got {value!r}") from None
    if len(c) != 3:
        raise ConfigError(f"{where}: expected 3 numbers in [0, 1], got {value!r}")
    for i, x in enumerate(c):
        check_range(f"{where}[{i}]", x, 0.0, 1.0)
    return c  # type: ignore[return-value]


def check_vector(where: str, value: Any, n: int) -> tuple[float, ...]:
    try:
        v = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: expected {n} numbers, got {value!r}") from None
    if len(v) != n:
        raise ConfigError(f"{where}: expected {n} numbers, got {value!r}")
    for i, x in enumerate(v):
        check_finite(f"{where}[{i}]", x)
    return v


def set_frozen(obj: Any, name: str, value: Any) -> None:
    """Normalise a field of a frozen dataclass inside its `__post_init__`."""
    object.__setattr__(obj, name, value)


# --- the one typed check: every field of a config dataclass against its annotation -----------
_NUMBER_TYPES = (int, float)


def _strip_optional(tp: Any) -> tuple[Any, bool]:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        optional = len(args) < len(typing.get_args(tp))
        if len(args) == 1:
            return args[0], optional
        return typing.Union[tuple(args)], optional  # type: ignore[return-value]
    return tp, False


def describe_type(tp: Any) -> str:
    """What a value of annotation `tp` looks like, for an error message: "an integer", "2 numbers"."""
    tp, optional = _strip_optional(tp)
    tail = " or none" if optional else ""
    origin = typing.get_origin(tp)
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_plural(args[0])}{tail}"
        if args and all(a == args[0] for a in args):
            return f"{len(args)} {_plural(args[0])}{tail}"
        return f"a list of {len(args)} values{tail}"
    if origin in (typing.Union, types.UnionType):
        return " or ".join(describe_type(a) for a in typing.get_args(tp)) + tail
    names = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}
    if tp in names:
        return names[tp] + tail
    return f"a {getattr(tp, '__name__', str(tp))}{tail}"


def _plural(tp: Any) -> str:
    return {int: "integers", float: "numbers", str: "strings", bool: "booleans"}.get(tp, f"{getattr(tp, '__name__', tp)}s")


class _Mismatch(Exception):
    """A value does not have its field's type; the caller words the message."""


def check_type(where: str, tp: Any, value: Any, *, allow_inf: bool = False) -> Any:
    """`value` checked against the annotation `tp` and normalised (lists -> tuples, numpy
    scalars -> Python ones, integral floats -> int). Raises ConfigError naming `where` and the
    expected type. A bool is never a number; NaN is never a value; inf only with allow_inf."""
    try:
        return _check(where, tp, value, allow_inf)
    except _Mismatch:
        raise ConfigError(f"{where}: expected {describe_type(tp)}, got {_show(value)}") from None


def _show(value: Any) -> str:
    r = repr(value)
    return r if len(r) <= 60 else r[:57] + "..."


def _check(where: str, tp: Any, value: Any, allow_inf: bool) -> Any:
    import numpy as np

    tp, optional = _strip_optional(tp)
    if value is None:
        if optional:
            return None
        raise _Mismatch
    origin = typing.get_origin(tp)
    if origin is tuple:
        if isinstance(value, np.ndarray):
            value = value.tolist()
        if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, (list, tuple)):
            raise _Mismatch
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            args = (args[0],) * len(value)
        elif len(value) != len(args):
            raise ConfigError(f"{where}: expected {describe_type(tp)}, got {len(value)} ({_show(value)})")
        return tuple(check_type(f"{where}[{i}]", a, v, allow_inf=allow_inf) for i, (a, v) in enumerate(zip(args, value)))
    if origin in (typing.Union, types.UnionType):
        for a in typing.get_args(tp):
            try:
                return _check(where, a, value, allow_inf)
            except (_Mismatch, ConfigError):
                continue
        raise _Mismatch
    if tp is bool:
        if isinstance(value, (bool, np.bool_)):
            return bool(value)
        raise _Mismatch
    if tp is int:
        if isinstance(value, (bool, np.bool_)):
            raise _Mismatch
        if isinstance(value, (int, np.integer)):
            return int(value)
        if isinstance(value, (float, np.floating)) and math.isfinite(value) and float(value).is_integer():
            return int(value)
        raise _Mismatch
    if tp is float:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise _Mismatch
        v = float(value)
        if math.isnan(v) or (math.isinf(v) and not allow_inf):
            raise ConfigError(f"{where}: must be finite (a number), got {value!r}")
        return v
    if tp is str:
        if isinstance(value, str):
            return value
        if isinstance(value, os.PathLike):
            return os.fspath(value)
        raise _Mismatch
    if isinstance(tp, type) and tp is not typing.Any:
        if isinstance(value, tp):
            return value
        raise _Mismatch
    return value


def check_fields(obj: Any, *, prefix: str = "") -> None:
    """The one typed check of a config dataclass: every init field against its annotation,
    normalised in place (the object may be frozen). Fields named in the class's `infinite_ok`
    may be +-inf (a mirror's lobe sharpness). Raises ConfigError "prefix.field: expected ..."."""
    cls = type(obj)
    hints = _hints(cls)
    allow = getattr(cls, "infinite_ok", frozenset())
    for f in dataclasses.fields(obj):
        if not f.init:
            continue
        where = f"{prefix}.{f.name}" if prefix else f.name
        set_frozen(obj, f.name, check_type(where, hints[f.name], getattr(obj, f.name), allow_inf=f.name in allow))


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def typed(cls: type) -> type:
    """Class decorator for a config dataclass: `check_fields` runs before its own
    `__post_init__`, so that every field has its annotated type there (named by `cls.name`)."""
    own = cls.__dict__.get("__post_init__")
    if getattr(own, "_typed", False):
        return cls

    def __post_init__(self) -> None:
        check_fields(self, prefix=getattr(type(self), "name", "") or "")
        if own is not None:
            own(self)
        elif hasattr(super(cls, self), "__post_init__"):
            super(cls, self).__post_init__()

    __post_init__._typed = True  # type: ignore[attr-defined]
    cls.__post_init__ = __post_init__  # type: ignore[attr-defined]
    return cls


# --- building configs from mappings (TOML, JSON, CLI) ---------------------------------------
def parse_text(where: str, tp: Any, raw: str) -> Any:
    """A command-line string -> a value of the annotated type `tp` (then checked by check_type)."""
    tp0, optional = _strip_optional(tp)
    text = raw.strip()
    if optional and text.lower() in ("none", "null", ""):
        return None
    origin = typing.get_origin(tp0)
    if origin is tuple:
        args = typing.get_args(tp0)
        elem = args[0] if args else float
        parts = [p for p in text.replace("x", ",").split(",")] if elem is int else text.split(",")
        if text == "":
            parts = []
        return tuple(parse_text(f"{where}[{i}]", elem, p) for i, p in enumerate(parts))
    if origin in (typing.Union, types.UnionType):
        for a in typing.get_args(tp0):
            try:
                return check_type(where, a, parse_text(where, a, raw))
            except ConfigError:
                continue
        raise ConfigError(f"{where}: expected {describe_type(tp)}, got {raw!r}")
    if tp0 is bool:
        if text.lower() in ("1", "true", "yes", "on"):
            return True
        if text.lower() in ("0", "false", "no", "off"):
            return False
        raise ConfigError(f"{where}: expected true or false, got {raw!r}")
    if tp0 is int:
        try:
            return int(text)
        except ValueError:
            try:
                v = float(text)
            except ValueError:
                v = math.nan
            if math.isfinite(v) and v.is_integer():
                return int(v)
            raise ConfigError(f"{where}: expected an integer, got {raw!r}") from None
    if tp0 is float:
        try:
            return float(text)
        except ValueError:
            raise ConfigError(f"{where}: expected a number, got {raw!r}") from None
    return raw


def parse_value(where: str, tp: Any, raw: Any, *, allow_inf: bool = False) -> Any:
    """A value from the command line (a string, parsed as text) or from TOML/JSON/Python (typed,
    checked as it is), checked against the annotation `tp`."""
    if isinstance(raw, str) and _strip_optional(tp)[0] is not str:
        raw = parse_text(where, tp, raw)
    return check_type(where, tp, raw, allow_inf=allow_inf)


def config_from_mapping(cls: type, data: Mapping[str, Any], *, where: str, strict: bool = False) -> Any:
    """Build the frozen dataclass `cls` from `data`; unknown keys are an error.

    strict=False (command line, manifests): strings are parsed as the field's type. strict=True
    (TOML, JSON): values must already have the field's type; "false" is not a bool."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: expected a table of keys, got {_show(data)}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    hints = _hints(cls)
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{where}: unknown key {unknown[0]!r} (known: {', '.join(sorted(fields))})"
        )
    allow = getattr(cls, "infinite_ok", frozenset())
    kwargs = {}
    for k, v in data.items():
        w = f"{where}.{k}" if where else k
        kwargs[k] = check_type(w, hints[k], v, allow_inf=k in allow) if strict else \
            parse_value(w, hints[k], v, allow_inf=k in allow)
    return cls(**kwargs)


MAX_CONFIG_BYTES = 1 << 20
"""A config file larger than 1 MiB is not a config file (TOML of a run is a few hundred bytes)."""
MAX_CONFIG_DEPTH = 8
"""Tables and arrays nested deeper than this are no geoweather config (the deepest is 2)."""


def load_config_file(path: str | Path) -> dict[str, Any]:
    """A run config from a TOML file (or JSON, by its .json suffix): a table of keys.

    Whatever the file holds (binary, Latin-1, a folder, nesting deep enough to exhaust the
    parser's stack), the error is one ConfigError naming the file."""
    import json

    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{path}: is a folder, not a config file (give a .toml file, or --scene {path})")
    _check_regular_file(path)
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_CONFIG_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read config file ({e.strerror or e})") from None
    if len(raw) > MAX_CONFIG_BYTES:
        raise ConfigError(f"{path}: over {MAX_CONFIG_BYTES >> 20} MiB; not a config file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not UTF-8 text (byte {e.start}); a config file is UTF-8 TOML") from None
    if "\x00" in text:
        raise ConfigError(f"{path}: binary data (NUL bytes); a config file is UTF-8 TOML")
    _check_nesting(path, text)
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: malformed TOML ({e})") from None
    except json.JSONDecodeError as e:
        raise ConfigError(f"{path}: malformed JSON ({e})") from None
    except (RecursionError, ValueError) as e:
        raise ConfigError(f"{path}: unreadable config ({type(e).__name__})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a table of keys at the top, got {type(data).__name__}")
    return data


def _check_regular_file(path: Path) -> None:
    """A config file is a regular file: a named FIFO with no writer would block the read forever,
    a device (/dev/zero) never ends. A pipe from the shell (`<(cat run.toml)`, /dev/fd/N) is read."""
    import stat

    try:
        mode = os.stat(path).st_mode
    except OSError:
        return  # missing or unreadable: the open below says which
    if stat.S_ISREG(mode) or (stat.S_ISFIFO(mode) and str(path).startswith(("/dev/fd/", "/proc/self/fd/"))):
        return
    kind = "a named pipe (FIFO)" if stat.S_ISFIFO(mode) else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "not a regular file"
    raise ConfigError(f"{path}: is {kind}, not a config file (give a .toml file)")


def _check_nesting(path: Path, text: str) -> None:
    """Refuse bracket nesting deeper than MAX_CONFIG_DEPTH before a recursive parser sees it
    (a crude count over [ { outside strings is enough: it only has to bound the depth)."""
    depth = 0
    quote = ""
    for ch in text:
        if quote:
            if ch == quote or ch == "\n":  # single-line strings (and a quote in a comment) end at the line
                quote = ""
            continue
        if ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
            if depth > MAX_CONFIG_DEPTH:
                raise ConfigError(f"{path}: nested deeper than {MAX_CONFIG_DEPTH} levels; not a geoweather config")
        elif ch in "]}":
            depth = max(depth - 1, 0)


def load_toml(path: str | Path) -> dict[str, Any]:
    return load_config_file(path)


def field_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings (the string literal under each field) of a dataclass, for --help
    (parsed once per class: the parser is built for every command, and parsing source is slow)."""
    return dict(_field_docs(cls))


@functools.lru_cache(maxsize=None)
def _field_docs(cls: type) -> dict[str, str]:
    import ast
    import inspect

    try:
        tree = ast.parse(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    docs: dict[str, str] = {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    for a, b in zip(body, body[1:]):
        if (
            isinstance(a, ast.AnnAssign)
            and isinstance(a.target, ast.Name)
            and isinstance(b, ast.Expr)
            and isinstance(b.value, ast.Constant)
            and isinstance(b.value.value, str)
        ):
            docs[a.target.id] = " ".join(b.value.value.split())
    return docs


# --- sizes that must fit ---------------------------------------------------------------------
MEMORY_ENV = "GEOWEATHER_MEMORY_GB"
"""Environment variable: the memory (GB) one geoweather allocation may plan for; default half
of this machine's physical memory."""


def memory_budget_bytes() -> int:
    """What a single planned allocation may take: $GEOWEATHER_MEMORY_GB, else half of physical memory."""
    env = os.environ.get(MEMORY_ENV)
    if env:
        try:
            gb = float(env)
        except ValueError:
            gb = math.nan
        if not (math.isfinite(gb) and gb > 0):
            raise ConfigError(f"{MEMORY_ENV}: expected a number of GB > 0, got {env!r}")
        return int(gb * 2**30)
    try:
        total = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        total = 8 * 2**30
    return int(total // 2)


def format_bytes(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB", "PB", "EB"):
        if abs(n) < 1024 or unit == "EB":
            return f"{n:.3g} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.3g} EB"  # pragma: no cover


def check_export_path(where: str, path: str, suffixes: tuple[str, ...]) -> None:
    """A file an option asks to be written: checked when the option is given, not after the work
    that makes it (the suffix, the folder exists and is writable, the path is not a folder)."""
    import os
    from pathlib import Path

    target = Path(path)
    if target.suffix.lower() not in suffixes:
        raise ConfigError(f"{where}: must end in {' or '.join(suffixes)}, got {path!r}")
    parent = target.parent if str(target.parent) else Path(".")
    real = Path(os.path.realpath(parent))
    for root in ("/proc", "/sys", "/dev"):  # writable to os.access (as root), yet no file can be made there
        if real == Path(root) or Path(root) in real.parents:
            raise ConfigError(f"{where}: {path!r} is under {root}, a virtual file system; give a path on a disk")
    if not parent.is_dir():
        raise ConfigError(f"{where}: the folder {str(parent)!r} does not exist")
    if target.is_dir():
        raise ConfigError(f"{where}: {path!r} is a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"{where}: the folder {str(parent)!r} is not writable")


def check_fits(where: str, n_bytes: float, what: str, *, hint: str = "") -> None:
    """Refuse, before allocating, work whose estimated memory `n_bytes` exceeds the budget:
    "where: <what> needs ~X, over the limit of Y (...)". Estimates may be inf (they overflow)."""
    limit = memory_budget_bytes()
    if not n_bytes <= limit:
        tail = f"; {hint}" if hint else ""
        raise ConfigError(f"{where}: {what} needs ~{format_bytes(n_bytes)}, over the limit of {format_bytes(limit)} "
                          f"(half of physical memory, or ${MEMORY_ENV}){tail}")
