"""Command-line options made from the typed configuration objects, so each option is declared once.

A command names which fields of a pydantic model (or of a dataclass with
attribute docstrings) it offers as flags; the flag's type, default and help
come from the field, and validation stays the model's. `from_model` hands the
command the values the user gave, as overrides keyed by the field's dotted
path (nested with `__`, as `SitlConfig.load` takes them); `from_dataclass`
hands it the dataclass itself, built from its defaults and the flags.

    @app.command()
    @from_model(SitlConfig, {"seed": "seed", "wind_north": "vehicle.wind.north_mps"})
    def sitl(config: Path | None = typer.Option(None), *, overrides: dict) -> None: ...
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import textwrap
import types
import typing
from collections.abc import Callable
from typing import Any

import typer
from pydantic import BaseModel

KW = inspect.Parameter.KEYWORD_ONLY


def _unoptional(annotation: Any) -> Any:
    """X for X | None (and Optional[X]); the annotation itself otherwise."""
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return annotation


def _cli_type(annotation: Any) -> tuple[Any, bool]:
    """The type typer parses a field's flag as, and whether the flag repeats (tuples and lists)."""
    annotation = _unoptional(annotation)
    origin = typing.get_origin(annotation)
    if origin in (tuple, list):
        return list[typing.get_args(annotation)[0]], True
    return annotation, False


def _option(
    flag: str,
    annotation: Any,
    default: Any,
    help_text: str,
    required_default: Any,
    envvar: str | None = None,
    short: str = "",
) -> inspect.Parameter:
    kind, repeats = _cli_type(annotation)
    shown = ", ".join(map(str, default)) if repeats and default else default
    text = help_text.rstrip(".") + (f" (default {shown})." if shown not in (None, "", []) else ".")
    text = text[0].upper() + text[1:]
    if kind is bool:
        option = typer.Option(required_default, f"--{flag}/--no-{flag}", help=text, envvar=envvar)
    else:
        names = (f"--{flag}", f"-{short}") if short else (f"--{flag}",)
        option = typer.Option(required_default, *names, help=text, envvar=envvar)
    return inspect.Parameter(flag.replace("-", "_"), KW, default=option, annotation=kind | None)


def _model_field(model: type[BaseModel], path: str) -> tuple[Any, Any]:
    """The pydantic field at a dotted path through nested models, and its effective default (a nested
    model's default may set its fields otherwise than their own defaults)."""
    first, *rest = path.split(".")
    field = model.model_fields[first]
    default = field.get_default(call_default_factory=True)
    for part in rest:
        model = _unoptional(field.annotation)
        field = model.model_fields[part]
        default = getattr(default, part)
    return field, default


def _attach(func: Callable, options: list[inspect.Parameter], call: Callable) -> Callable:
    """`func` with `options` as keyword-only CLI parameters; `call(func, kwargs, given)` runs it."""
    names = {p.name for p in options}
    own = [p for p in inspect.signature(func).parameters.values() if p.name not in ("overrides", "args")]

    @functools.wraps(func)
    def command(**kwargs):
        given = {name: kwargs.pop(name) for name in list(kwargs) if name in names}
        return call(kwargs, given)

    command.__signature__ = inspect.Signature(own + options)
    return command


def from_model(model: type[BaseModel], flags: dict[str, str]) -> Callable[[Callable], Callable]:
    """Flags (name -> dotted field path) from a pydantic model; the command gets `overrides`. A name
    "instance/i" also gives the flag a short form (-i)."""

    def decorate(func: Callable) -> Callable:
        options, path_of = [], {}
        for named, path in flags.items():
            flag, _, short = named.partition("/")
            field, default = _model_field(model, path)
            text = field.description or path
            options.append(_option(flag, field.annotation, default, text, None, short=short))
            path_of[flag.replace("-", "_")] = path.replace(".", "__")

        def call(kwargs, given):
            # a repeatable flag not given arrives as an empty list: not an override
            overrides = {
                path_of[name]: value for name, value in given.items() if value is not None and value != []
            }
            return func(**kwargs, overrides=overrides)

        return _attach(func, options, call)

    return decorate


def attribute_docs(cls: type) -> dict[str, str]:
    """The docstring under each attribute of a class (the string literal right after its annotation)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    docs = {}
    for node, after in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            if isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant):
                docs[node.target.id] = " ".join(str(after.value.value).split())
    return docs


def from_dataclass(
    cls: type, fields: list[str], rename: dict[str, str] | None = None, envvar_prefix: str | None = None
) -> Callable[[Callable], Callable]:
    """Flags for these fields of a dataclass (help from its attribute docstrings); the command gets `args`,
    the dataclass built from its defaults and the flags given. `rename`: field -> flag name; with
    `envvar_prefix`, each flag is also read from PREFIX + its name in capitals (SKYTRACK_AGENT_POLICY)."""
    rename = rename or {}
    docs = attribute_docs(cls)
    hints = typing.get_type_hints(cls)
    by_name = {f.name: f for f in dataclasses.fields(cls)}

    def decorate(func: Callable) -> Callable:
        options, flag_of = [], {}
        for name in fields:
            field = by_name[name]
            default = field.default if field.default is not dataclasses.MISSING else field.default_factory()
            flag = rename.get(name, name).replace("_", "-")
            flag_of[flag.replace("-", "_")] = name
            envvar = envvar_prefix + flag.replace("-", "_").upper() if envvar_prefix else None
            options.append(_option(flag, hints[name], default, docs.get(name, name), None, envvar))

        def call(kwargs, given):
            values = {}
            for param, value in given.items():
                if value is None or value == []:
                    continue
                kind = hints[flag_of[param]]
                values[flag_of[param]] = (
                    tuple(value) if typing.get_origin(_unoptional(kind)) is tuple else value
                )
            try:
                args = cls(**values)
            except (TypeError, ValueError) as exc:
                typer.echo(f"error: {exc}", err=True)
                raise typer.Exit(2) from None
            return func(**kwargs, args=args)

        return _attach(func, options, call)

    return decorate


__all__ = ["attribute_docs", "from_dataclass", "from_model"]
