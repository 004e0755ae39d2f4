"""Typed options, declared once: a dataclass field per option with its help, choices and what it decides.

The run configuration (:mod:`supnerf_bench.run.config`) and the protocols' own option sections
(:mod:`supnerf_bench.protocols.toolkit_options`, :mod:`supnerf_bench.protocols.release_options`) declare
their options with :func:`option`; the command line, ``--config`` files and the run's fingerprint are
generated from those declarations. Needs no torch.
"""

from __future__ import annotations

import typing
from dataclasses import field

# ``results=INPUT``: the option names a file or folder; what enters the fingerprint is its content as the
# run read it (the driver supplies it under the option's ``input_key``), never its path.
INPUT = "input"


def device_type(device: str) -> str:
    """What of ``--device`` decides results: its type (``cuda:0`` and ``cuda:1`` compute the same)."""
    return str(device).split(":")[0]


def option(
    default: object = None,
    help: str = "",
    choices: tuple[str, ...] | None = None,  # noqa: A002
    metavar: str | None = None,
    flag: str | None = None,
    *,
    results: bool | str | typing.Callable[[typing.Any], typing.Any],
    protocols: tuple[str, ...] | None = None,
    input_key: str | None = None,
) -> typing.Any:
    """A config field with its command-line help (``flag`` overrides ``--<field-name>``), declared once.

    ``results`` (required, so that no option is declared without saying it): whether the option
    changes a run's results. ``True``: its value enters the run's fingerprint; a function: what of the
    value does (``device_type``); :data:`INPUT`: the content of the file it names does, under
    ``input_key``; ``False``: it never does (batching, engines). ``protocols``: the protocols that accept
    it (default: its section's, :data:`SECTION_PROTOCOLS`); another protocol refuses a non-default value.
    """
    if results == INPUT and not input_key:
        raise TypeError("an INPUT option needs its input_key")
    return field(
        default=default,
        metadata={
            "help": help,
            "choices": choices,
            "metavar": metavar,
            "flag": flag,
            "results": results,
            "protocols": protocols,
            "input_key": input_key,
        },
    )


def flag_of(f: typing.Any) -> str:
    """The command-line flag of a config field: ``--batch-size`` for ``batch_size``."""
    return f.metadata.get("flag") or "--" + f.name.replace("_", "-")


def field_type(cls: type, name: str) -> str:
    """The annotation of a field as text (``from __future__ import annotations`` keeps them as strings)."""
    return cls.__annotations__[name]


def parse_int_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in str(text).split(","))
    except ValueError:
        raise ValueError(f"--record {text!r}: comma-separated iteration numbers, e.g. 0,20,50") from None


def convert_value(cls: type, f: typing.Any, value: object) -> object:
    """A value from the command line or a config file as the field's type (one error naming the option)."""
    if value is None:
        return None
    kind = field_type(cls, f.name)
    try:
        if kind.startswith("bool"):
            if not isinstance(value, bool):
                raise ValueError
            return value
        if kind.startswith("int"):
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise ValueError
            return int(value)  # type: ignore[call-overload]
        if kind.startswith("float"):
            return float(value)  # type: ignore[arg-type]
        if kind.startswith("tuple"):
            if isinstance(value, (list, tuple)):
                return tuple(int(x) for x in value)
            return parse_int_list(str(value))
        return str(value)
    except (TypeError, ValueError) as exc:
        if str(exc).startswith("--"):
            raise
        raise ValueError(f"{flag_of(f)} {value!r}: not a valid {kind.split(' ')[0]}") from None
