"""Declarative config schemas: frozen dataclasses whose fields carry their constraints.

A schema is a frozen dataclass. Each field declares, beside its type and default, what a valid
value is: ``ts_s: Annotated[float, Spec(gt=0.0, unit="s")]`` (:class:`Spec`: finite, range,
choices, length, unit, doc); the type checkers see a ``float``. One mechanism reads every
config (task, RSI, real time, robot, target):

- :func:`from_mapping` converts a YAML mapping to the dataclass: unknown keys refused (with
  the nearest valid name), required keys present, each value of its declared type and finite,
  then each field's :class:`Spec` checked and the class's own cross-field rules
  (a ``relations(self, key)`` method) run;
- :func:`validate` checks the same on an instance built in code (``dataclasses.replace``).

Every message is ``file: key: problem, got value`` (the value cut to about 200 characters), as
:class:`ConfigError`, an :class:`~smvs_cli.errors.InputError`.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import types
import typing
from collections.abc import Callable, Mapping
from typing import Annotated, Any, TypeVar, get_args, get_origin, get_type_hints

from ..errors import InputError

__all__ = [
    "ConfigError",
    "Key",
    "Spec",
    "cut",
    "from_mapping",
    "nonempty",
    "schema_fields",
    "show",
    "validate",
]

T = TypeVar("T")


class ConfigError(InputError):
    """A configuration file or value is wrong; the message names file, key and value."""


def cut(text: str, limit: int = 200) -> str:
    """``text`` cut to about ``limit`` characters, for error messages."""
    return text if len(text) <= limit else text[:limit] + "..."


def show(value: Any, limit: int = 200) -> str:
    """``repr(value)`` cut to about ``limit`` characters, for error messages."""
    return cut(repr(value), limit)


@dataclasses.dataclass(frozen=True)
class Key:
    """Where a value sits: ``root`` (``file.yaml:``, ``option``, ``--error``) and the dotted
    ``path`` inside it (``gains.ka``, ``q0_rad[2]``)."""

    root: str = ""
    path: str = ""

    def __truediv__(self, name: str) -> Key:
        return Key(self.root, f"{self.path}.{name}" if self.path else name)

    def at(self, index: int) -> Key:
        return Key(self.root, f"{self.path}[{index}]")

    def __str__(self) -> str:
        return f"{self.root} {self.path}".strip()

    def msg(self, problem: str) -> str:
        """``root path: problem`` (``root: problem`` without a path)."""
        if self.path:
            return f"{self}: {problem}"
        if not self.root:
            return problem
        return f"{self.root} {problem}" if self.root.endswith(":") else f"{self.root}: {problem}"

    def error(self, problem: str) -> ConfigError:
        return ConfigError(self.msg(problem))


def _as_key(where: str | Key) -> Key:
    return where if isinstance(where, Key) else Key(where.strip())


def _bound(x: float) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def nonempty(x: Any) -> str | None:
    """A :class:`Spec` ``check``: the string is not empty."""
    return "must not be empty" if x == "" else None


@dataclasses.dataclass(frozen=True)
class Spec:
    """What a valid value of one field is.

    Scalars (a number, a string, each element of a tuple, each value of a mapping): ``gt``,
    ``ge``, ``lt``, ``le`` (bounds), ``within`` (``|x| <= within``), ``choices``, ``check``
    (a function returning the problem or None). Every float must be finite. Sequences:
    ``length`` or ``min_len``..``max_len``, ``unique``, ``whole`` (a function of the whole
    value returning the problem or None), ``item`` (the Spec of each element, when the elements
    are sequences themselves). Mappings: ``keys`` (the allowed keys). ``unit`` goes into the
    messages; ``doc`` says what the field is.
    """

    unit: str = ""
    doc: str = ""
    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    within: float | None = None
    choices: tuple[Any, ...] | None = None
    check: Callable[[Any], str | None] | None = None
    length: int | None = None
    min_len: int | None = None
    max_len: int | None = None
    unique: bool = False
    whole: Callable[[Any], str | None] | None = None
    item: Spec | None = None
    keys: tuple[str, ...] | None = None

    def but(self, **changes: Any) -> Spec:
        """This Spec with ``changes`` (a shared Spec with another doc or unit)."""
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------------ messages

    @property
    def _u(self) -> str:
        return f" {self.unit}" if self.unit else ""

    def range_text(self) -> str | None:
        """The allowed range in words (``expected 0 < value <= 1 s``), None if unbounded."""
        if self.within is not None:
            return f"must be within +-{self.within:.4g}{self._u}"
        lo = (">", self.gt) if self.gt is not None else (">=", self.ge)
        hi = ("<", self.lt) if self.lt is not None else ("<=", self.le)
        if lo[1] is not None and hi[1] is not None:
            low_op = "<" if lo[0] == ">" else "<="
            return f"expected {_bound(lo[1])} {low_op} value {hi[0]} {_bound(hi[1])}{self._u}"
        if lo[1] is not None:
            return f"must be {lo[0]} {_bound(lo[1])}{self._u}"
        if hi[1] is not None:
            return f"must be {hi[0]} {_bound(hi[1])}{self._u}"
        return None

    # ------------------------------------------------------------------ checks

    def _in_range(self, x: float) -> bool:
        # written so that NaN fails every bound
        return (
            (self.within is None or abs(x) <= self.within)
            and (self.gt is None or x > self.gt)
            and (self.ge is None or x >= self.ge)
            and (self.lt is None or x < self.lt)
            and (self.le is None or x <= self.le)
        )

    def scalar_problem(self, x: Any) -> str | None:
        """What is wrong with the scalar ``x``, or None."""
        if isinstance(x, float) and not math.isfinite(x):
            return f"must be finite, got {show(x)}"
        if self.choices is not None and x not in self.choices:
            opts = ", ".join(str(c) for c in self.choices)
            return f"must be one of {opts}, got {show(x)}"
        if isinstance(x, int | float) and not isinstance(x, bool) and not self._in_range(x):
            return f"{self.range_text()}, got {show(x)}"
        return self.check(x) if self.check is not None else None

    def _length_problem(self, n: int) -> str | None:
        if self.length is not None and n != self.length:
            return f"expected {self.length} values, got {n}"
        lo = 0 if self.min_len is None else self.min_len
        hi = self.max_len
        if n < lo or (hi is not None and n > hi):
            return f"expected {lo}..{hi if hi is not None else ''} values, got {n}"
        return None

    def _sequence(self, value: tuple[Any, ...] | list[Any], key: Key) -> None:
        problem = self._length_problem(len(value))
        if problem is None and self.unique:
            twice = sorted({str(v) for v in value if value.count(v) > 1})
            problem = f"listed more than once: {', '.join(twice)}" if twice else None
        if problem is not None:
            raise key.error(problem)
        many = len(value) > 1 or self.length is not None
        for i, v in enumerate(value):
            self._element(v, key.at(i) if many else key)
        if self.whole is not None and (problem := self.whole(value)) is not None:
            raise key.error(problem)

    def _element(self, v: Any, key: Key) -> None:
        if self.item is not None:
            self.item.apply(v, key)
        elif (problem := self.scalar_problem(v)) is not None:
            raise key.error(problem)

    def _mapping(self, value: Mapping[str, Any], key: Key) -> None:
        for k, v in value.items():
            if self.keys is not None and k not in self.keys:
                raise key.error(f"unknown key {show(k)} (one of {', '.join(self.keys)})")
            self._element(v, key / k)

    def apply(self, value: Any, key: Key) -> None:
        """Raise :class:`ConfigError` naming ``key`` if ``value`` is not valid."""
        if isinstance(value, tuple | list):  # a list: set in code, not read from YAML
            self._sequence(value, key)
        elif isinstance(value, Mapping):
            self._mapping(value, key)
        elif (problem := self.scalar_problem(value)) is not None:
            raise key.error(problem)


def _spec_in(hint: Any) -> Spec | None:
    """The Spec of ``Annotated[T, Spec(...)]``, also inside ``... | None``."""
    if get_origin(hint) is Annotated:
        return next((m for m in hint.__metadata__ if isinstance(m, Spec)), None)
    if get_origin(hint) in (typing.Union, types.UnionType):
        return next((sp for a in get_args(hint) if (sp := _spec_in(a)) is not None), None)
    return None


# ----------------------------------------------------------------------------- conversion


def _to_float(value: Any, key: Key) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise key.error(f"expected a number, got {show(value)}")
    try:
        number = float(value)
    except OverflowError:  # an integer beyond the float range
        number = math.inf
    if not math.isfinite(number):
        raise key.error(f"must be finite, got {show(value)}")
    return number


def _to_int(value: Any, key: Key) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise key.error(f"expected an integer, got {show(value)}")
    return value


def _to_bool(value: Any, key: Key) -> bool:
    if not isinstance(value, bool):
        raise key.error(f"expected true or false, got {show(value)}")
    return value


def _to_str(value: Any, key: Key) -> str:
    if not isinstance(value, str):
        raise key.error(f"expected a string, got {show(value)}")
    return value


_SCALARS: dict[Any, Callable[[Any, Key], Any]] = {
    float: _to_float,
    int: _to_int,
    bool: _to_bool,
    str: _to_str,
}


def _to_optional(tp: Any, value: Any, key: Key) -> Any:
    args = get_args(tp)
    if value is None:
        if type(None) in args:
            return None
        raise key.error("must not be null")
    return convert(next(a for a in args if a is not type(None)), value, key)


def _to_tuple(tp: Any, value: Any, key: Key) -> tuple[Any, ...]:
    if not isinstance(value, list | tuple):
        raise key.error(f"expected a list, got {show(value)}")
    inner = get_args(tp)[0]
    return tuple(convert(inner, v, key.at(i)) for i, v in enumerate(value))


def _to_dict(tp: Any, value: Any, key: Key) -> dict[Any, Any]:
    if not isinstance(value, dict):
        raise key.error(f"expected a mapping, got {show(value)}")
    kt, vt = get_args(tp)
    return {convert(kt, k, key): convert(vt, v, key / str(k)) for k, v in value.items()}


def _to_dataclass(tp: Any, value: Any, key: Key) -> Any:
    if not isinstance(value, dict):
        raise key.error(f"expected a mapping, got {show(value)}")
    return from_mapping(tp, value, key)


_ORIGINS: dict[Any, Callable[[Any, Any, Key], Any]] = {
    typing.Union: _to_optional,
    types.UnionType: _to_optional,
    tuple: _to_tuple,
    dict: _to_dict,
}


def convert(tp: Any, value: Any, key: Key) -> Any:
    """``value`` (from YAML) as the type ``tp``; ConfigError names ``key`` and the value."""
    scalar = _SCALARS.get(tp)
    if scalar is not None:
        return scalar(value, key)
    if dataclasses.is_dataclass(tp):
        return _to_dataclass(tp, value, key)
    compound = _ORIGINS.get(get_origin(tp))
    if compound is None:  # pragma: no cover - a schema declared with an unsupported type
        raise TypeError(f"{key}: unsupported type {tp!r}")
    return compound(tp, value, key)


# ----------------------------------------------------------------------------- schemas


@dataclasses.dataclass(frozen=True)
class _Field:
    name: str
    type: Any  # without Annotated
    spec: Spec | None
    required: bool


@functools.cache
def schema_fields(cls: type) -> tuple[_Field, ...]:
    """The fields of the schema ``cls``: name, type, Spec (None: nested schema or no rule),
    and whether the key is required."""
    plain, annotated = get_type_hints(cls), get_type_hints(cls, include_extras=True)
    return tuple(
        _Field(
            f.name,
            plain[f.name],
            _spec_in(annotated[f.name]),
            f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING,
        )
        for f in dataclasses.fields(cls)
    )


def check_keys(data: Mapping[Any, Any], where: str | Key) -> None:
    """Every key of ``data`` is a string."""
    for k in data:
        if not isinstance(k, str):
            raise _as_key(where).error(f"key {show(k)}: keys must be strings")


def _refuse_unknown(data: Mapping[str, Any], names: list[str], key: Key) -> None:
    unknown = sorted(set(data) - set(names))
    if not unknown:
        return
    near = difflib.get_close_matches(unknown[0], names, n=1)
    hint = f"did you mean {near[0]!r}? " if near else ""
    raise key.error(f"unknown key {show(unknown[0])} ({hint}expected one of: {', '.join(names)})")


def _relations(obj: Any, key: Key) -> None:
    rules = getattr(obj, "relations", None)
    if rules is not None:
        rules(key)


def from_mapping(cls: type[T], data: Mapping[str, Any], where: str | Key) -> T:
    """Build the schema ``cls`` from ``data``, checking keys, types and constraints; ``where``
    (the file, ``path:``) prefixes the messages."""
    key = _as_key(where)
    fields = schema_fields(typing.cast(type, cls))
    check_keys(data, key)
    _refuse_unknown(data, [f.name for f in fields], key)
    kwargs = {}
    for f in fields:
        k = key / f.name
        if f.name in data:
            value = convert(f.type, data[f.name], k)
            if f.spec is not None and value is not None:
                f.spec.apply(value, k)
            kwargs[f.name] = value
        elif f.required:
            raise k.error("missing required key")
    obj = cls(**kwargs)
    _relations(obj, key)
    return obj


def validate(obj: T, where: str | Key) -> T:
    """Check every field of the schema instance ``obj`` (nested ones too) against its Spec,
    and the cross-field rules; return ``obj``."""
    key = _as_key(where)
    for f in schema_fields(typing.cast(type, type(obj))):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            validate(value, key / f.name)
        elif f.spec is not None and value is not None:
            f.spec.apply(value, key / f.name)
    _relations(obj, key)
    return obj
