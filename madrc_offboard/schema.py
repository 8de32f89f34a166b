"""Validated YAML → frozen dataclasses: the one loader behind every file we read.

A schema is a tree of frozen dataclasses whose leaf fields are declared with
``param()`` (meaning, unit, place in the paper, allowed range). ``build()`` takes
parsed YAML and the defaults, refuses unknown keys, wrong types, non-finite and
out-of-range values with the dotted field, the value, the allowed range and the
file:line, and returns the defaults with the given keys replaced. Leaf types:
``float``, ``int``, ``bool``, ``str`` (with ``choices``), fixed-length vectors
``tuple[float, ...]`` of numbers (each element range-checked),
``tuple[Section, ...]`` lists of sections, and any of the leaves ``| None`` (a
default that something else fills in, e.g. the emulator's per-flavour defaults;
``null`` in the file asks for it).
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from dataclasses import field

import yaml

from .errors import ConfigError


def param(
    default: object,
    unit: str,
    doc: str,
    paper: str,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    choices: tuple[str, ...] | None = None,
) -> typing.Any:
    """A documented field with its allowed range (closed unless ``low_open``)."""
    metadata = {
        "unit": unit,
        "doc": doc,
        "paper": paper,
        "low": low,
        "high": high,
        "low_open": low_open,
        "choices": choices,
    }
    if isinstance(default, list | dict):
        raise TypeError("mutable defaults: use a tuple")
    return field(default=default, metadata=metadata)


def _node_to_python(
    node: yaml.Node, constructor: yaml.constructor.SafeConstructor, path: str, lines: dict
) -> object:
    """Build plain Python from a YAML node, remembering each dotted path's line."""
    lines[path] = node.start_mark.line + 1
    if isinstance(node, yaml.MappingNode):
        result: dict[str, object] = {}
        for key_node, value_node in node.value:
            key = constructor.construct_object(key_node)
            where = f"line {key_node.start_mark.line + 1}"
            if not isinstance(key, str):
                raise ConfigError(path or "(top)", key, "keys must be strings", where)
            child = f"{path}.{key}" if path else key
            if key in result:
                raise ConfigError(child, key, "duplicate key", where)
            result[key] = _node_to_python(value_node, constructor, child, lines)
        return result
    if isinstance(node, yaml.SequenceNode):
        return [
            _node_to_python(item, constructor, f"{path}[{i}]", lines)
            for i, item in enumerate(node.value)
        ]
    return constructor.construct_object(node)


def load_yaml_with_lines(text: str, source: str) -> tuple[object, dict[str, int]]:
    """Parse YAML (safe) into Python and a map dotted path → line number."""
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f"{source}:{mark.line + 1}" if mark else source
        raise ConfigError("(file)", None, f"not valid YAML: {error}", where) from None
    finally:
        loader.dispose()
    lines: dict[str, int] = {}
    if node is None:
        return {}, lines
    return _node_to_python(node, yaml.constructor.SafeConstructor(), "", lines), lines


def _range_text(meta: dict) -> str:
    bracket = "(" if meta["low_open"] else "["
    return f"allowed range {bracket}{meta['low']}, {meta['high']}] {meta['unit']}".rstrip()


def _check_number(meta: dict, kind: type, value: object, path: str, where: str) -> float | int:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(path, value, f"must be a number ({meta['unit']})", where)
    if kind is int and not float(value).is_integer():
        raise ConfigError(path, value, "must be a whole number", where)
    if not math.isfinite(value):
        raise ConfigError(path, value, "must be finite", where)
    low, high = meta["low"], meta["high"]
    low_ok = low is None or (value > low if meta["low_open"] else value >= low)
    if not low_ok or (high is not None and value > high):
        raise ConfigError(path, value, _range_text(meta), where)
    return int(value) if kind is int else float(value)


def _check_leaf(spec: dataclasses.Field, kind: object, value: object, path: str, where: str):
    meta = spec.metadata
    if typing.get_origin(kind) in (typing.Union, types.UnionType):
        if value is None:  # X | None: null asks for the default filled in elsewhere
            return None
        kind = next(arg for arg in typing.get_args(kind) if arg is not type(None))
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(path, value, "must be true or false", where)
        return value
    if kind is str:
        choices = meta["choices"]
        if not isinstance(value, str) or (choices and value not in choices):
            raise ConfigError(path, value, f"must be one of {', '.join(choices or ())}", where)
        return value
    if typing.get_origin(kind) is tuple:
        args = typing.get_args(kind)
        if not isinstance(value, list) or len(value) != len(args):
            raise ConfigError(path, value, f"must be a list of {len(args)} numbers", where)
        return tuple(
            _check_number(meta, arg, item, f"{path}[{i}]", where)
            for i, (arg, item) in enumerate(zip(args, value, strict=True))
        )
    return _check_number(meta, kind, value, path, where)


def _is_section_list(kind: object) -> bool:
    args = typing.get_args(kind)
    return (
        typing.get_origin(kind) is tuple
        and len(args) == 2
        and args[1] is Ellipsis
        and dataclasses.is_dataclass(args[0])
    )


def build(defaults: object, data: object, source: str, lines: dict[str, int], path: str = ""):
    """``defaults`` with the keys present in ``data`` replaced, recursively, after validation."""
    where = f"{source}:{lines.get(path, 1)}"
    if not isinstance(data, dict):
        raise ConfigError(path or "(top)", data, "must be a mapping of keys to values", where)
    cls = type(defaults)
    hints = typing.get_type_hints(cls)
    known = {spec.name: spec for spec in dataclasses.fields(cls)}
    values = {}
    for key, value in data.items():
        child = f"{path}.{key}" if path else key
        here = f"{source}:{lines.get(child, 1)}"
        if key not in known:
            raise ConfigError(child, value, f"unknown key (allowed here: {', '.join(known)})", here)
        kind = hints[key]
        if dataclasses.is_dataclass(kind):
            values[key] = build(getattr(defaults, key), value, source, lines, child)
        elif _is_section_list(kind):
            if not isinstance(value, list):
                raise ConfigError(child, value, "must be a list", here)
            item_cls = typing.get_args(kind)[0]
            values[key] = tuple(
                build(item_cls(), item, source, lines, f"{child}[{i}]")
                for i, item in enumerate(value)
            )
        else:
            values[key] = _check_leaf(known[key], kind, value, child, here)
    return dataclasses.replace(defaults, **values)


def iter_fields(cls: type, prefix: str = "") -> typing.Iterator[tuple[str, dataclasses.Field]]:
    """Every leaf field as (dotted path, field): for documentation and its tests."""
    hints = typing.get_type_hints(cls)
    for spec in dataclasses.fields(cls):
        path = f"{prefix}{spec.name}"
        kind = hints[spec.name]
        if dataclasses.is_dataclass(kind):
            yield from iter_fields(kind, f"{path}.")
        elif _is_section_list(kind):
            yield from iter_fields(typing.get_args(kind)[0], f"{path}[].")
        else:
            yield path, spec


def dump_yaml(config: object) -> str:
    """A configuration dataclass as YAML, every field with its meaning, unit, range and
    source as a comment (config/*.yaml, and the site files ``identify`` and ``tune`` write)."""
    return "\n".join(_dump(config, 0, [])) + "\n"


def _yaml_string(value: str) -> str:
    """The string as it reads back: plain when YAML would read it as this very string,
    quoted otherwise (``on``, ``""``, ``a: b``, ``x # y``)."""
    plain = value
    try:
        if value and yaml.safe_load(plain) == value and "#" not in value:
            return plain
    except yaml.YAMLError:
        pass
    return json.dumps(value, ensure_ascii=False)


def _yaml_number(value: object) -> str:
    """repr, but a float that YAML 1.1 (PyYAML) reads back as a float: ``9e-06`` is a
    string there, ``9.0e-06`` a number."""
    text = repr(value)
    if isinstance(value, float) and "e" in text and "." not in text:
        mantissa, exponent = text.split("e")
        text = f"{mantissa}.0e{exponent}"
    return text


def _dump(obj: object, indent: int, out: list[str]) -> list[str]:
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        pad = "  " * indent
        if dataclasses.is_dataclass(hints[f.name]):
            doc = (hints[f.name].__doc__ or "").strip().splitlines()[0]
            out.append(f"{pad}{f.name}:{'  # ' + doc if doc else ''}")
            _dump(v, indent + 1, out)
        elif isinstance(v, tuple) and v and dataclasses.is_dataclass(v[0]):
            doc = (type(v[0]).__doc__ or "").strip().splitlines()[0]
            out.append(f"{pad}{f.name}:  # a list; {doc}")
            for item in v:
                sub = _dump(item, indent + 2, [])
                sub[0] = pad + "  - " + sub[0].lstrip()
                out.extend(sub)
        else:
            m = f.metadata
            if isinstance(v, bool):
                s = "true" if v else "false"
            elif isinstance(v, str):
                s = _yaml_string(v)
            elif isinstance(v, tuple):
                s = "[" + ", ".join(_yaml_number(x) for x in v) + "]"
            else:
                s = _yaml_number(v)
            rng = ""
            if m["choices"]:
                rng = " | ".join(m["choices"])
            elif m["low"] is not None:
                rng = f"{'(' if m['low_open'] else '['}{m['low']}, {m['high']}]"
            out.append(f"{pad}{f.name}: {s}  # {m['doc']} [{m['unit']}] {rng}; {m['paper']}")
    return out
