"""Command-line flags from a configuration dataclass: every field becomes ``--field-name``.

The ``udac train`` command and the single-file scripts under ``examples/`` share this: a config
dataclass at the top of a script, and every field can be overridden from the command line.

Supported field types (as annotations, ``from __future__ import annotations`` style):
``int``, ``float``, ``str``, ``bool`` (``--flag`` / ``--no-flag``) and ``X | None`` for the first
three (``none``, ``null`` or an empty string give ``None``).
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar

__all__ = ["add_dataclass_flags", "comma_list", "optional", "parse_config"]

T = TypeVar("T")

_KINDS: dict[str, type] = {"int": int, "float": float, "str": str}


def optional(kind: type) -> Callable[[str], Any]:
    """A parser of ``kind`` that reads ``none``, ``null`` or ``""`` as ``None``.

    Examples:
        >>> parse = optional(int)
        >>> parse("3"), parse("None")
        (3, None)
    """

    def parse(text: str) -> Any:
        return None if text.lower() in ("none", "null", "") else kind(text)

    parse.__name__ = kind.__name__
    return parse


def comma_list(kind: type, what: str = "numbers") -> Callable[[str], list[Any]]:
    """A parser of comma-separated values of ``kind``; an empty string is an empty list. A
    value that is not a ``kind`` is refused as an argparse error naming ``what`` was expected.

    Examples:
        >>> comma_list(float)("0.1, 0.25"), comma_list(int)("")
        ([0.1, 0.25], [])
    """

    def parse(text: str) -> list[Any]:
        try:
            return [kind(v) for v in text.split(",") if v.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected comma-separated {what}, got {text!r}"
            ) from None

    parse.__name__ = f"{kind.__name__} list"
    return parse


def _field_parser(cls: type, field: dataclasses.Field) -> tuple[str, Callable[[str], Any] | None]:
    kind = field.type
    text = kind.__name__ if isinstance(kind, type) else str(kind).replace(" ", "")
    if text == "bool":
        return "bool", None
    base, _, rest = text.partition("|")
    if base not in _KINDS or rest not in ("", "None"):
        raise TypeError(
            f"{cls.__name__}.{field.name} has type {field.type!r}; command-line fields must be "
            "int, float, str or bool, optionally '| None'."
        )
    kind = _KINDS[base]
    return base, optional(kind) if rest == "None" else kind


def add_dataclass_flags(
    parser: argparse.ArgumentParser,
    cls: type,
    *,
    choices: Mapping[str, Sequence[Any]] | None = None,
    help: Mapping[str, str] | None = None,
    defaults: Mapping[str, Any] | None = None,
) -> argparse.ArgumentParser:
    """Adds one ``--field-name`` flag per field of the dataclass ``cls`` to ``parser``.

    Each flag's default is the field's default, or its value in ``defaults``; booleans get
    ``--name`` / ``--no-name``.

    Args:
        parser: the parser (or sub-parser) to extend.
        cls: a dataclass whose fields all have defaults.

    Keyword Args:
        choices: allowed values of some fields, ``{field_name: values}``.
        help: extra help text of some fields, appended to ``"default: ..."``.
        defaults: defaults of some fields that replace the dataclass's (a preset's), shown in
            the help as the flags' defaults.

    Returns:
        ``parser``.

    Raises:
        TypeError: when ``cls`` is not a dataclass or a field has an unsupported type or no
            default.

    Examples:
        >>> from dataclasses import dataclass
        >>> @dataclass
        ... class Config:
        ...     steps: int = 10
        ...     clip: float | None = None
        ...     plots: bool = True
        >>> parser = add_dataclass_flags(argparse.ArgumentParser(), Config)
        >>> args = parser.parse_args(["--steps", "3", "--clip", "1.5", "--no-plots"])
        >>> args.steps, args.clip, args.plots
        (3, 1.5, False)
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass.")
    choices = dict(choices or {})
    help = dict(help or {})
    defaults = dict(defaults or {})
    unknown = (set(choices) | set(help) | set(defaults)) - {f.name for f in dataclasses.fields(cls)}
    if unknown:
        raise TypeError(
            f"{cls.__name__} has no fields {sorted(unknown)} (given choices/help/defaults)."
        )
    for field in dataclasses.fields(cls):
        if field.default is dataclasses.MISSING:
            raise TypeError(
                f"{cls.__name__}.{field.name} has no default; every command-line field needs one."
            )
        flag = "--" + field.name.replace("_", "-")
        default = defaults.get(field.name, field.default)
        help_text = f"default: {default}" + (f" {help[field.name]}" if field.name in help else "")
        base, parse = _field_parser(cls, field)
        if base == "bool":
            parser.add_argument(
                flag, action=argparse.BooleanOptionalAction, default=default, help=help_text
            )
            continue
        extra: dict[str, Any] = {}
        if field.name in choices:
            extra["choices"] = tuple(choices[field.name])
        parser.add_argument(flag, type=parse, default=default, help=help_text, **extra)
    return parser


def parse_config(
    cls: type[T],
    argv: Sequence[str] | None = None,
    *,
    description: str | None = None,
    choices: Mapping[str, Sequence[Any]] | None = None,
    help: Mapping[str, str] | None = None,
) -> T:
    """Parses ``argv`` (default: ``sys.argv[1:]``) into an instance of the dataclass ``cls``.

    Args:
        cls: the configuration dataclass.
        argv: the command-line arguments.

    Keyword Args:
        description: the ``--help`` description (default: the first paragraph of the docstring
            of ``cls``).
        choices, help: see :func:`add_dataclass_flags`.

    Examples:
        >>> from dataclasses import dataclass
        >>> @dataclass
        ... class Config:
        ...     env_id: str = "Hopper-v5"
        ...     seed: int = 0
        >>> parse_config(Config, ["--seed", "2"])
        Config(env_id='Hopper-v5', seed=2)
    """
    doc = (cls.__doc__ or "").strip().split("\n\n")[0]
    parser = argparse.ArgumentParser(description=description if description is not None else doc)
    add_dataclass_flags(parser, cls, choices=choices, help=help)
    args = parser.parse_args(argv)
    return cls(**{f.name: getattr(args, f.name) for f in dataclasses.fields(cls)})
