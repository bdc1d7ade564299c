"""Command-line flags from dataclasses (argparse): ``--field-name VALUE`` per field, the field's
docstring as its help.

:func:`parse_dataclass_args` parses a script's ``Args`` dataclass; :func:`config_args` builds such
an ``Args`` from a configuration dataclass (e.g. :class:`~quadformation_env.harness.training.TrainConfig`)
with some fields renamed, left out or given other defaults, and :func:`config_from_args` turns
the parsed ``Args`` back into the configuration, so a script states only how its flags differ.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import re
import textwrap
from collections.abc import Mapping, Sequence
from typing import Any, get_type_hints

__all__ = ["config_args", "config_from_args", "field_docs", "given_fields", "parse_dataclass_args"]

_ROLE = re.compile(r":[a-z]+:`~?([^`]+)`")


def _plain(text: str) -> str:
    """A docstring as plain help text (reST roles and literals unwrapped, whitespace folded)."""
    text = _ROLE.sub(lambda m: m.group(1).rsplit(".", 1)[-1], text)
    text = re.sub(r"(?<![\w*])\*([^*\s][^*]*?)\*(?![\w*])", r"\1", text)  # *emphasis*, not a product
    return " ".join(text.replace("``", "").split())


def field_docs(cls) -> dict[str, str]:
    """The string literal under each field of a dataclass (attribute docstrings, read from the
    source; a class made by :func:`config_args` carries them as ``__field_docs__``)."""
    given = getattr(cls, "__field_docs__", None)
    if given is not None:
        return dict(given)
    try:
        src = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    docs: dict[str, str] = {}
    body = ast.parse(src).body[0].body
    for prev, node in zip(body, body[1:], strict=False):
        if (isinstance(prev, ast.AnnAssign) and isinstance(prev.target, ast.Name) and isinstance(node, ast.Expr)
                and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str)):
            docs[prev.target.id] = " ".join(node.value.value.split())
    return docs


def _int_like(text: str) -> int:
    """An integer that may be written as a float: ``2e6``, ``1_000_000``."""
    v = float(text.replace("_", ""))
    if not v.is_integer():
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number")
    return int(v)


def _optional(conv):
    def parse(text: str):
        return None if text.lower() in ("none", "null", "") else conv(text)

    parse.__name__ = getattr(conv, "__name__", "value")
    return parse


def parse_dataclass_args(cls, argv: Sequence[str] | None = None, description: str | None = None):
    """Parse ``argv`` into ``cls`` (a dataclass): ``--field-name VALUE`` per field, the field's
    docstring as help; bools as ``--flag/--no-flag``, tuples as ``nargs="+"``, ``None`` accepted
    for optional fields, integers also as ``2e6``."""
    hints = get_type_hints(cls)
    docs = field_docs(cls)
    parser = argparse.ArgumentParser(description=description or (cls.__doc__ or "").strip(),
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        flag = "--" + f.name.replace("_", "-")
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        text = str(tp)
        optional = "None" in text or "Optional" in text
        kw: dict[str, Any] = {"default": default, "help": docs.get(f.name, "").replace("%", "%%"), "dest": f.name}
        if tp is bool:
            kw["action"] = argparse.BooleanOptionalAction
        elif "tuple" in text or "list" in text:
            base = _int_like if "int" in text else (float if "float" in text else str)
            kw.update(nargs="+", type=base)
        else:
            base = _int_like if "int" in text and "float" not in text else (
                float if "float" in text else str)
            kw["type"] = _optional(base) if optional else base
        parser.add_argument(flag, **kw)
    ns = parser.parse_args(argv)
    values = vars(ns)
    for f in dataclasses.fields(cls):
        if isinstance(values[f.name], list):
            values[f.name] = tuple(values[f.name])
    obj = cls(**values)
    # Which fields the command line set (a second pass without defaults): --resume uses only those.
    for action in parser._actions:
        if action.dest != "help":
            action.default = argparse.SUPPRESS
    given, _ = parser.parse_known_args(argv)
    object.__setattr__(obj, "_given", frozenset(vars(given)))
    return obj


def given_fields(args) -> frozenset[str]:
    """Fields of a parsed ``Args`` set on the command line (programmatic ``Args``: those that differ
    from the class default)."""
    given = getattr(args, "_given", None)
    if given is not None:
        return given
    out = set()
    for f in dataclasses.fields(args):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        if getattr(args, f.name) != default:
            out.add(f.name)
    return frozenset(out)


def config_args(config_cls, *, name: str = "Args", doc: str | None = None, fields: Sequence[str] | None = None,
                rename: Mapping[str, str] | None = None, defaults: Mapping[str, Any] | None = None,
                help: Mapping[str, str] | None = None,  # noqa: A002 - argparse's word
                extra: Mapping[str, tuple[Any, Any, str]] | None = None) -> type:
    """A dataclass ``name`` of command-line fields over the configuration dataclass ``config_cls``.

    Args:
        config_cls: The configuration dataclass whose fields become flags (types, defaults and
            field docstrings taken from it).
        doc: The parser's description. fields: The configuration fields to expose, in order
            (default: all). rename: configuration field -> flag field (``{"out_dir": "out"}``
            gives ``--out``). defaults / help: by flag field, where the script differs from the
            configuration. extra: flag fields that are not configuration fields, as
            ``name: (type, default, help)`` (e.g. ``resume``).

    The class maps its fields back with :func:`config_from_args`.
    """
    rename, defaults, help = dict(rename or {}), dict(defaults or {}), dict(help or {})  # noqa: A001
    by_name = {f.name: f for f in dataclasses.fields(config_cls)}
    names = list(fields) if fields is not None else list(by_name)
    unknown = sorted((set(names) | set(rename)) - set(by_name))
    if unknown:
        raise ValueError(f"{config_cls.__name__} has no field(s) {unknown}")
    hints, docs = get_type_hints(config_cls), field_docs(config_cls)
    specs, helps, mapping = [], {}, {}
    for fname in names:
        f, arg = by_name[fname], rename.get(fname, fname)
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        specs.append((arg, hints[fname], dataclasses.field(default=defaults.pop(arg, default))))
        helps[arg] = help.pop(arg, _plain(docs.get(fname, "")))
        mapping[arg] = fname
    for arg, (tp, default, text) in (extra or {}).items():
        specs.append((arg, tp, dataclasses.field(default=default)))
        helps[arg] = text
    if defaults or help:
        raise ValueError(f"defaults / help for flags that are not exposed: {sorted(set(defaults) | set(help))}")
    return dataclasses.make_dataclass(name, specs, namespace={
        "__doc__": doc or config_cls.__doc__, "__field_docs__": helps, "__config_fields__": mapping})


def config_from_args(args, config_cls, **fixed):
    """The ``config_cls`` of parsed ``args`` (made by :func:`config_args`), plus the ``fixed`` fields."""
    mapping = type(args).__config_fields__
    return config_cls(**{fname: getattr(args, arg) for arg, fname in mapping.items()}, **fixed)
