"""Command-line options made from a config dataclass: one per field whose metadata names a ``flag``, its
attribute docstring as the help, its type as the option's. Given options become ``dotted.key=value``
overrides (common/config.py), so a flag, ``--set`` and a TOML file go through the same checks.

    add_options(parser, RunConfig)
    overrides = given_overrides(parser.parse_args(argv))   # e.g. ["topology.actors=4", 'env.action_mode="control"']

A bool field becomes a switch away from its default (``--in-process-envs``, ``--no-sampled``); a dict
field an option taking ``KEY=VALUE`` (repeatable) that sets ``field.KEY``.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap
import typing
from collections.abc import Collection

from common.config import toml_value

PREFIX = "config:"


def attribute_docs(cls: type) -> dict[str, str]:
    """Field name -> the string literal right below its annotation in the class body, on one line."""
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    docs = {}
    for field, doc in zip(body, body[1:]):
        if (isinstance(field, ast.AnnAssign) and isinstance(field.target, ast.Name) and isinstance(doc, ast.Expr)
                and isinstance(doc.value, ast.Constant) and isinstance(doc.value.value, str)):
            docs[field.target.id] = " ".join(doc.value.value.split())
    return docs


def add_options(parser: argparse.ArgumentParser, cls: type, prefix: str = "", only: Collection[str] = ()) -> None:
    """An option for each field of ``cls`` (and of its nested dataclasses) that names a flag; ``only``: of
    these fields of ``cls`` alone."""
    hints, docs, defaults = typing.get_type_hints(cls), attribute_docs(cls), cls()
    for field in dataclasses.fields(cls):
        if only and field.name not in only:
            continue
        key = field.metadata.get("key", field.name)  # its name in files (common/config.py)
        hint, name, default = hints[field.name], f"{prefix}{key}", getattr(defaults, field.name)
        if dataclasses.is_dataclass(hint) and "flag" not in field.metadata:
            add_options(parser, hint, prefix if field.metadata.get("flatten") else f"{name}.")
            continue
        if not field.metadata.get("flag"):
            continue
        text = docs.get(field.name, "").replace("%", "%%")
        common = {"dest": PREFIX + name, "default": argparse.SUPPRESS}
        if hint is bool:
            parser.add_argument(field.metadata["flag"], action="store_const", const=not default,
                                help=f"{'turn off: ' if default else ''}{text}", **common)
        elif typing.get_origin(hint) is dict:
            example = field.metadata.get("example")
            parser.add_argument(field.metadata["flag"], action="append", metavar="KEY=VALUE",
                                help=f"{text}{f' E.g. {example}.' if example else ''} Repeatable.", **common)
        else:
            parser.add_argument(field.metadata["flag"], type=hint, metavar=key.upper(),
                                help=f"{text} (default: {default})", **common)


def given_overrides(args: argparse.Namespace) -> list[str]:
    """The options given on the command line as overrides, in the order first given."""
    overrides = []
    for dest, value in vars(args).items():
        if dest.startswith(PREFIX):
            name = dest.removeprefix(PREFIX)
            if isinstance(value, list):
                overrides += [f"{name}.{setting.strip()}" for setting in value]
            else:
                overrides.append(f"{name}={toml_value(value)}")
    return overrides

