"""Typed settings: every configuration key's type and range, and the one strict validator.

A setting is a dataclass field made with :func:`setting`: its type is the field's annotation
(``bool``, ``int``, ``float``, ``str`` or ``list[T]``) and its range a :class:`Rule` in the
field's metadata. Values (from YAML or from Python) are checked, never coerced:

* ``bool`` only from a boolean (YAML ``true``/``false``; not ``"no"``, not 1);
* ``int`` from an integer or an integral float (``2.0``), never from a bool or ``2.7``;
* ``float`` from an integer or a float, finite (no ``.nan``, ``.inf``);
* ``str`` from a string, one of the rule's choices where it has them;
* ``list[T]`` from a list (or tuple) whose items are each checked as ``T``.

A value that breaks its type or range is an :class:`~mpgpose.errors.InputError` naming the key,
the value and what was expected (one line); a key that is not a setting is one naming the
nearest valid key (:func:`check_keys`, :func:`nearest_key`). ``EstimateConfig`` and its
sections (:mod:`mpgpose.pipeline.config`) and the frame loader
(:class:`mpgpose.pipeline.frames.FrameConfig`) all validate with this module, so one file's
keys are judged by one set of rules.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import typing
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError

_RULE = "mpgpose.rule"


@dataclass(frozen=True)
class Rule:
    """Range of one setting (all optional; bounds apply to numbers and to list items).

    Attributes
    ----------
    ge, gt, le, lt
        Inclusive / exclusive lower and upper bounds.
    choices
        Allowed strings (for ``str`` and ``list[str]``).
    length
        Exact length of a list.
    nonempty
        A list needs at least one item.
    unique
        A list's items must differ.
    """

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    choices: tuple[str, ...] | None = None
    length: int | None = None
    nonempty: bool = False
    unique: bool = False

    def bounds(self) -> str:
        """The range in words: ``"in [0, 1]"``, ``"> 0"``, ``""`` when unbounded."""
        lo = (f"[{_num(self.ge)}" if self.ge is not None
              else f"({_num(self.gt)}" if self.gt is not None else None)  # fmt: skip
        hi = (f"{_num(self.le)}]" if self.le is not None
              else f"{_num(self.lt)})" if self.lt is not None else None)  # fmt: skip
        if lo and hi:
            return f"in {lo}, {hi}"
        if lo:
            return (">= " if lo[0] == "[" else "> ") + lo[1:]
        if hi:
            return ("<= " if hi[-1] == "]" else "< ") + hi[:-1]
        return ""

    def holds(self, x: float) -> bool:
        """Whether the number ``x`` is inside the bounds."""
        return not (
            (self.ge is not None and not x >= self.ge)
            or (self.gt is not None and not x > self.gt)
            or (self.le is not None and not x <= self.le)
            or (self.lt is not None and not x < self.lt)
        )


def setting(default, **rule) -> dataclasses.Field:
    """A dataclass field with a default and a :class:`Rule` (``ge=0``, ``choices=(...)``, ...)."""
    meta = {_RULE: Rule(**rule)}
    if isinstance(default, list):
        items = list(default)
        return dataclasses.field(default_factory=lambda: list(items), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _num(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def show(value) -> str:
    """A value as the user wrote it in YAML (``true``, ``'no'``, ``2.7``, ``.nan``)."""
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, float) and not math.isfinite(value):
        return ".nan" if math.isnan(value) else (".inf" if value > 0 else "-.inf")
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."  # the message stays one short line


def brief(typ, rule: Rule) -> str:
    """A setting's type and range in short, as ``configs/estimate.yaml`` writes it in brackets:
    ``number > 0``, ``integer >= 0``, ``true/false``, ``exact | flann``, ``list of 3 numbers``."""
    if typing.get_origin(typ) is list:
        (item,) = typing.get_args(typ) or (float,)
        n = f"{rule.length} " if rule.length is not None else ""
        what = {bool: "booleans", int: "integers", float: "numbers"}.get(item, "strings")
        if rule.choices is not None:
            what = f"{what} from {' | '.join(rule.choices)}"
        text = ("non-empty " if rule.nonempty else "") + f"list of {n}{what}"
        b = rule.bounds()
        return text + (f" {b}" if b else "") + (", each once" if rule.unique else "")
    if typ is bool:
        return "true/false"
    if typ is str:
        return " | ".join(rule.choices) if rule.choices is not None else "string"
    b = rule.bounds()
    return ("integer" if typ is int else "number") + (f" {b}" if b else "")


def describe(typ, rule: Rule) -> str:
    """What a setting of type ``typ`` with ``rule`` expects, in words (for error messages)."""
    if typ is bool:
        return "true or false"
    if typ is str and rule.choices is not None:
        return f"one of {list(rule.choices)}"
    text = brief(typ, rule)
    if typ is float:
        text = "finite " + text
    return ("an " if text[0] in "aeiou" else "a ") + text


def _scalar(value, typ, rule: Rule):
    """``value`` as ``typ`` (normalized: int, float, bool, str), or raise ValueError."""
    if typ is bool:
        if isinstance(value, (bool, np.bool_)):
            return bool(value)
        raise ValueError
    if typ is str:
        if isinstance(value, str) and (rule.choices is None or value in rule.choices):
            return value
        raise ValueError
    if isinstance(value, (bool, np.bool_)) or not isinstance(
        value, (int, float, np.integer, np.floating)
    ):
        raise ValueError
    x = float(value)
    if not math.isfinite(x) or not rule.holds(x):
        raise ValueError
    if typ is int:
        if not x.is_integer():
            raise ValueError
        return int(value)
    return x


def check_value(value, typ, rule: Rule, key: str):
    """``value`` checked against ``typ`` and ``rule``; returns it normalized (``1`` -> ``1.0``
    for a float setting, a tuple -> a list).

    Raises
    ------
    InputError
        ``field=key``: the value and what was expected, one line.
    """
    try:
        if typing.get_origin(typ) is list:
            (item,) = typing.get_args(typ) or (float,)
            if not isinstance(value, (list, tuple)):
                raise ValueError
            out = [_scalar(v, item, rule) for v in value]
            if ((rule.length is not None and len(out) != rule.length)
                    or (rule.nonempty and not out)
                    or (rule.unique and len(set(out)) != len(out))):  # fmt: skip
                raise ValueError
            return out
        return _scalar(value, typ, rule)
    except (ValueError, TypeError, OverflowError):  # OverflowError: float(10**400)
        raise InputError(f"expected {describe(typ, rule)}, got {show(value)}", field=key) from None


@dataclass(frozen=True)
class Spec:
    """One setting of a dataclass: its name, type (resolved annotation) and rule."""

    name: str
    typ: object
    rule: Rule


_SPECS: dict[type, dict[str, Spec]] = {}


def specs(cls) -> dict[str, Spec]:
    """``name -> Spec`` of every field of the dataclass ``cls`` (fields without a rule get an
    empty one: their type is still checked)."""
    if cls not in _SPECS:
        hints = typing.get_type_hints(cls)
        _SPECS[cls] = {
            f.name: Spec(f.name, hints[f.name], f.metadata.get(_RULE, Rule()))
            for f in dataclasses.fields(cls)
        }
    return _SPECS[cls]


def check_fields(obj, prefix: str = "") -> None:
    """Check every field of the dataclass instance ``obj`` and store its normalized value
    (call from ``__post_init__``); errors name ``prefix + name``."""
    for s in specs(type(obj)).values():
        if dataclasses.is_dataclass(s.typ):
            continue  # a nested section (e.g. FrameConfig.stereo) checks itself
        value = check_value(getattr(obj, s.name), s.typ, s.rule, prefix + s.name)
        object.__setattr__(obj, s.name, value)


def check_keys(keys, allowed, prefix: str = "") -> None:
    """Raise an :class:`InputError` for the first of ``keys`` not in ``allowed``, naming the
    nearest valid key (``prefix``: the section, e.g. ``"stereo."``)."""
    allowed = sorted(allowed)
    for key in keys:
        if key in allowed:
            continue
        if not isinstance(key, str):
            raise InputError(f"a setting name must be a string, got {show(key)}",
                             field=f"{prefix}{key}")  # fmt: skip
        near = nearest_key(key, {k: k for k in allowed})
        hint = f"; did you mean {near!r}?" if near else f"; valid keys: see {_docs(prefix)}"
        raise InputError(f"unknown setting{hint}", field=f"{prefix}{key}")


def nearest_key(key: str, candidates: dict[str, str]) -> str | None:
    """The suggestion for the unknown ``key``: ``candidates[c]`` of the candidate name ``c``
    closest to it (difflib ratio >= 0.6), or None."""
    near = difflib.get_close_matches(key, sorted(candidates), n=1, cutoff=0.6)
    return candidates[near[0]] if near else None


def _docs(prefix: str) -> str:
    return "configs/stereo.yaml" if prefix.startswith("stereo") else "configs/estimate.yaml"


def check_mapping(value, key: str) -> dict:
    """``value`` (a section such as ``stereo:``) as a dict; None (an empty section) is ``{}``."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise InputError(f"expected a mapping of settings, got {show(value)}", field=key)
    return value


def read_mapping(path: str | Path) -> dict:
    """The top-level mapping of the YAML file ``path`` (empty file: ``{}``).

    Raises
    ------
    InputError
        Missing file, invalid YAML or not a mapping (naming the file).
    """
    import yaml

    path = Path(path)
    if not path.is_file():
        what = "expected a file, found a folder" if path.is_dir() else "config file not found"
        raise InputError(what, file=str(path))
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", file=str(path)) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        what = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise InputError(f"invalid YAML{where}: {what}", file=str(path)) from None
    except UnicodeDecodeError:
        raise InputError("not a text (UTF-8) file", file=str(path)) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise InputError("expected a mapping of settings at the top level", file=str(path))
    return data
