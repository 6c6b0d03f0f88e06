"""Fields of a dataclass replaced from the command line: ``--set a.b=VALUE`` and
``--physics KEY=VALUE``.

A value is read by the type the dataclass declares for the field (``true``/``false`` for a
flag, a number, a name, a comma-separated or JSON list for a tuple, ``none`` where None is
allowed) and the dataclass's own checks run on the result; a key or a value that is refused
raises ``UsageError`` naming the flag and the key, so the CLI prints one line and exits 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import types
import typing
from typing import Any

from tactinsert.commands._args import UsageError

# The coarsest physics step: the wrist F/T is sampled at 240 Hz, once per step at least.
MAX_TIMESTEP = 1.0 / 240.0


def add_physics_flag(p: argparse.ArgumentParser) -> None:
    """``--physics KEY=VALUE`` (repeatable) on a command that builds scenes; ``physics()``
    reads what it collected."""
    p.add_argument(
        "--physics",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="replace a field of the simulation's GraspPhysics (timestep=1/480, cone=pyramidal, "
        "k_shear=2500, grip_friction=0.4, ...); repeatable",
    )


def _split(item: str, flag: str) -> tuple[str, str]:
    key, sep, text = item.partition("=")
    if not sep or not key.strip():
        raise UsageError(f"{flag}: expected KEY=VALUE, got {item!r}")
    return key.strip(), text.strip()


def _number(text: str) -> float:
    """A finite float, also written as a fraction (``1/960``)."""
    num, sep, den = text.partition("/")
    v = float(num) / float(den) if sep else float(text)
    if not math.isfinite(v):
        raise ValueError(text)
    return v


def convert(text: str, tp: Any, where: str) -> Any:
    """``text`` read as a value of the type ``tp``; ``where`` (the flag and key) prefixes the
    message of the UsageError that refuses it."""
    origin = typing.get_origin(tp)
    if origin in (types.UnionType, typing.Union):
        args = typing.get_args(tp)
        if type(None) in args and text.lower() in ("none", "null"):
            return None
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1:
            return convert(text, inner[0], where)
        return _json(text, where)
    if origin is tuple:
        try:
            items = json.loads(text) if text.startswith("[") else text.split(",")
        except json.JSONDecodeError:
            raise UsageError(f"{where}: expected a comma-separated list, got {text!r}") from None
        args = typing.get_args(tp)
        item_tp = args[0] if args else Any
        if not isinstance(items, list):
            raise UsageError(f"{where}: expected a comma-separated list, got {text!r}")
        return tuple(convert(str(i).strip(), item_tp, where) for i in items if str(i).strip())
    if dataclasses.is_dataclass(tp):
        sub = ", ".join(f.name for f in dataclasses.fields(tp))
        raise UsageError(f"{where}: is a group of fields, set one of them ({sub})")
    if tp is bool:
        low = text.lower()
        if low in ("true", "1", "yes", "on"):
            return True
        if low in ("false", "0", "no", "off"):
            return False
        raise UsageError(f"{where}: expected true or false, got {text!r}")
    if tp is int:
        try:
            return int(text)
        except ValueError:
            raise UsageError(f"{where}: expected an integer, got {text!r}") from None
    if tp is float:
        try:
            return _number(text)
        except (ValueError, ZeroDivisionError):
            raise UsageError(f"{where}: expected a finite number, got {text!r}") from None
    if tp is str:
        if len(text) >= 2 and text[0] == text[-1] == '"':
            return json.loads(text)
        return text
    return _json(text, where)


def _json(text: str, where: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        raise UsageError(f"{where}: expected a JSON value, got {text!r}") from None


def replaced(obj: Any, dotted: str, text: str, flag: str, key: str = "") -> Any:
    """``obj`` (a dataclass) with the field at ``dotted`` (``a.b.c``) set to ``text`` read by
    the field's declared type; its dataclass's checks run on the new value. ``key``: the
    whole key when ``obj`` is a part of the dataclass it names, for the messages."""
    dotted_key = key or dotted
    head, _, rest = dotted.partition(".")
    fields = {f.name for f in dataclasses.fields(obj)}
    if head not in fields:
        raise UsageError(
            f"{flag} {dotted_key}: {type(obj).__name__} has no field {head!r}; its fields are "
            f"{', '.join(sorted(fields))}"
        )
    current = getattr(obj, head)
    if rest:
        if not dataclasses.is_dataclass(current):
            raise UsageError(f"{flag} {dotted_key}: {type(obj).__name__}.{head} has no fields")
        new = replaced(current, rest, text, flag, dotted_key)
    else:
        new = convert(text, typing.get_type_hints(type(obj))[head], f"{flag} {dotted_key}")
    try:
        return dataclasses.replace(obj, **{head: new})
    except (TypeError, ValueError) as exc:
        raise UsageError(f"{flag} {dotted_key}: {' '.join(str(exc).split())}") from None


def apply_sets(cfg: Any, items: list[str], flag: str = "--set") -> Any:
    """``cfg`` with every ``KEY.PATH=VALUE`` of ``items`` applied in order."""
    for item in items:
        key, text = _split(item, flag)
        cfg = replaced(cfg, key, text, flag)
    return cfg


def physics(items: list[str], flag: str = "--physics") -> Any:
    """``GraspPhysics`` with the ``KEY=VALUE`` of ``items`` replacing its defaults, or None
    when there are none (the defaults stand). Every number must be finite and above 0, the
    timestep at most ``MAX_TIMESTEP``; a text field one of its ``PHYSICS_CHOICES``."""
    if not items:
        return None
    from tactinsert.sim.scenes import PHYSICS_CHOICES, GraspPhysics

    ph = apply_sets(GraspPhysics(), items, flag)
    for f in dataclasses.fields(ph):
        v = getattr(ph, f.name)
        if f.name in PHYSICS_CHOICES:
            if v not in PHYSICS_CHOICES[f.name]:
                allowed = " or ".join(PHYSICS_CHOICES[f.name])
                raise UsageError(f"{flag} {f.name}: expected {allowed}, got {v!r}")
        elif not v > 0:
            raise UsageError(f"{flag} {f.name}: expected a number > 0, got {v!r}")
    if ph.timestep > MAX_TIMESTEP:
        raise UsageError(
            f"{flag} timestep: expected at most 1/240 s (one step per F/T sample), got "
            f"{ph.timestep:g}"
        )
    return ph
