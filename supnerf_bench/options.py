"""Typed options, declared once: a dataclass field per option with its help, choices and what it decides.

The run configuration (:mod:`supnerf_bench.run.config`) and the protocols' own option sections
(:mod:`supnerf_bench.protocols.toolkit_options`, :mod:`supnerf_bench.protocols.release_options`) declare
their options with :func:`option`; the command line, ``--config`` files and the run's fingerprint are
generated from those declarations. Needs no torch.
"""

from __future__ import annotations

import argparse
import dataclasses
import numbers
import os
import typing
from dataclasses import MISSING as MISSING_FACTORY
from dataclasses import field
from pathlib import Path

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


# --- the commands' options: declared once, as dataclass fields ---------------------------------------------------
#
# Every ``supbench`` command has a frozen dataclass of its options (``supnerf_bench.command_options``;
# ``run``: the :class:`~supnerf_bench.run.config.RunConfig` tree). From the fields come the command line
# (:func:`add_options`), the Python API's keyword arguments and their checks (:func:`resolve_options`), the
# ``--config FILE`` files of every command (:func:`read_options_file`) and the docs' option tables
# (:func:`options_markdown`).


class OptionsError(TypeError):
    """A command called with an unknown option, a missing required one, or a value of the wrong type: a
    ``TypeError`` for a function call, one line and exit code 2 on the command line."""


class OptionValueError(ValueError):
    """A value its option cannot take (not one of its choices, not a number): one line, exit code 2."""


class ConfigFileError(ValueError):
    """A ``--config`` file that is missing, not YAML, not a mapping, or names an unknown option."""


def command_option(
    default: object = None,
    help: str = "",  # noqa: A002
    choices: tuple[str, ...] | None = None,
    metavar: str | None = None,
    flag: str | None = None,
    *,
    aliases: tuple[str, ...] = (),
    renamed_from: tuple[str, ...] = (),
    required: bool = False,
    positional: bool = False,
    many: bool = False,
    group: str | None = None,
    datasets: tuple[str, ...] | None = None,
    empty: str | None = None,
) -> typing.Any:
    """A field of a command's options with its command-line help, declared once.

    ``aliases``: further flags of the same meaning (``--root`` for ``--dataroot``); ``renamed_from``: former
    flags, still accepted with a warning naming the new one (a name that meant two things across commands
    was renamed, see ``docs/api.md``); ``required``: the command refuses to start without it (from the
    command line or a ``--config`` file); ``positional``: given without a flag (``inspect TABLE``); ``many``:
    a list given as several values (``--results A B``; lists without ``many`` are one comma-separated
    value, ``--format md,tex``); ``group``: the help section; ``empty``: the error's words for a text that
    names no item; ``datasets``: the datasets whose command has the option (``version``:
    nuScenes only). Choices of a list field apply to each item.
    """
    return field(
        default=default,
        metadata={
            "help": help,
            "choices": choices,
            "metavar": metavar,
            "flag": flag,
            "aliases": aliases,
            "renamed_from": renamed_from,
            "required": required,
            "positional": positional,
            "many": many,
            "group": group,
            "datasets": datasets,
            "empty": empty,
        },
    )


def command_fields(cls: type, dataset: str | None = None) -> list[typing.Any]:
    """The fields of a command's options class that ``dataset``'s command has (all without a dataset)."""
    from dataclasses import fields

    out = []
    for f in fields(cls):
        only = f.metadata.get("datasets")
        if dataset is not None and only is not None and dataset not in only:
            continue
        out.append(f)
    return out


def field_choices(cls: type, f: typing.Any, dataset: str | None) -> tuple | None:
    """The field's choices, for ``dataset`` where the class varies them (``split``)."""
    dynamic = getattr(cls, "dynamic_choices", None)
    if dynamic is not None and f.name in dynamic():
        return tuple(dynamic()[f.name])
    per = getattr(cls, "dataset_choices", None)
    if per is not None and dataset is not None:
        found = per(dataset).get(f.name)
        if found is not None:
            return tuple(found)
    return f.metadata.get("choices")


def field_default(cls: type, f: typing.Any, dataset: str | None) -> object:
    per = getattr(cls, "dataset_defaults", None)
    if per is not None and dataset is not None and f.name in per(dataset):
        return per(dataset)[f.name]
    return f.default if f.default_factory is MISSING_FACTORY else f.default_factory()  # type: ignore[misc]


def _help_text(cls: type, f: typing.Any, dataset: str | None) -> str:
    text = f.metadata.get("help") or ""
    if dataset is not None:
        text = text.replace("{dataset}", dataset)
    default = field_default(cls, f, dataset)
    if default not in (None, False, ()) and "default" not in text:
        text = f"{text} (default: {displayed_default(cls, f, dataset)})".lstrip()
    return text


def displayed_default(cls: type, f: typing.Any, dataset: str | None) -> object:
    """The default as the command line writes it: ``on``/``off`` for an on/off bool, a list comma-joined."""
    default = field_default(cls, f, dataset)
    if f.metadata.get("choices") == ("on", "off") and field_type(cls, f.name).startswith("bool"):
        return "on" if default else "off"
    return ",".join(map(str, default)) if isinstance(default, tuple) else default


class _RenamedFlag(argparse.Action):
    """A former flag: the value goes to the option, with a warning naming the new flag."""

    def __init__(self, *args: typing.Any, new_flag: str = "", **kwargs: typing.Any) -> None:
        self.new_flag = new_flag
        super().__init__(*args, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):  # type: ignore[no-untyped-def]
        import sys

        sys.stderr.write(f"{parser.prog}: warning: {option_string} is now {self.new_flag}\n")
        setattr(namespace, self.dest, True if self.nargs == 0 else values)


def add_options(parser: argparse.ArgumentParser, cls: type, dataset: str | None = None) -> None:
    """The command-line options of the options class ``cls`` (and ``--config FILE``).

    Every default is ``argparse.SUPPRESS``: the namespace holds only what was typed, so that a ``--config``
    file fills the rest (:func:`resolve_options`) and required options are checked once, after both.
    """
    parser.add_argument(
        "--config",
        default=argparse.SUPPRESS,
        metavar="FILE.yaml",
        help="a YAML file of this command's options by name (e.g. `out: DIR`); the options given here override it",
    )
    groups: dict[str, typing.Any] = {}
    for f in command_fields(cls, dataset):
        where = parser
        if f.metadata.get("group"):
            where = groups.setdefault(f.metadata["group"], parser.add_argument_group(f.metadata["group"]))
        add_field_argument(where, cls, f, dataset)


def add_field_argument(where: typing.Any, cls: type, f: typing.Any, dataset: str | None = None) -> None:
    """One declared field as a command-line option of ``where`` (a parser or an argument group), default
    ``SUPPRESS``: the one generator of every command's options (``run``'s sections too)."""
    meta = f.metadata
    kind = field_type(cls, f.name)
    kw: dict[str, object] = {"default": argparse.SUPPRESS, "help": _help_text(cls, f, dataset)}
    choices = field_choices(cls, f, dataset)
    on_off = choices == ("on", "off") and kind.startswith("bool")
    if kind.startswith("bool") and not on_off:
        kw["action"] = "store_true"
    else:
        if choices and not kind.startswith("tuple"):
            kw["choices"] = choices
        if kind.startswith("int"):
            kw["type"] = int
        elif kind.startswith("float"):
            kw["type"] = float
        if meta.get("many"):
            kw.update(nargs="+", action="extend")
        if meta.get("metavar"):
            kw["metavar"] = meta["metavar"]
    if meta.get("positional"):
        where.add_argument(f.name, nargs="?", **kw)
        return
    where.add_argument(flag_of(f), *meta.get("aliases", ()), dest=f.name, **kw)
    for old in meta.get("renamed_from", ()):
        extra = {"nargs": 0} if kw.get("action") == "store_true" else {}
        where.add_argument(
            old,
            dest=f.name,
            default=argparse.SUPPRESS,
            help=argparse.SUPPRESS,
            action=_RenamedFlag,
            new_flag=flag_of(f),
            **{k: v for k, v in kw.items() if k in ("type", "choices", "nargs")},
            **extra,
        )


def typed_options(args: argparse.Namespace, cls: type, dataset: str | None = None) -> dict[str, object]:
    """The options of ``cls`` typed on a command line (by field name), and ``config`` when given."""
    names = {f.name for f in command_fields(cls, dataset)} | {"config"}
    return {k: v for k, v in vars(args).items() if k in names}


def load_yaml_file(path: str | Path) -> object:
    """A ``--config`` file's YAML (``run``'s tree, or another command's mapping of options)."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"--config {path}: no such file")
    try:
        return yaml.safe_load(path.read_text()) or {}
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ConfigFileError(f"--config {path}: not valid YAML ({str(exc).splitlines()[0]})") from None


def read_options_file(path: str | Path) -> dict[str, object]:
    """A ``--config`` file: a YAML mapping of option names (``on_error`` or ``on-error``) to values."""
    tree = load_yaml_file(path)
    if not isinstance(tree, dict):
        raise ConfigFileError(f"--config {path}: a mapping of option names to values")
    return {str(k).replace("-", "_"): v for k, v in tree.items()}


def _typed_value(cls: type, f: typing.Any, value: object, choices: tuple | None, where: str) -> object:
    """One value as the field's type: lists from a list or one comma-separated text, ``on``/``off`` for a
    bool that takes them, numbers from their text (as the command line gives them); anything else is a
    ``TypeError`` naming the option."""
    kind = field_type(cls, f.name)
    flag = flag_of(f)
    if value is None:
        return None
    if kind.startswith("tuple"):
        if isinstance(value, (str, os.PathLike)):
            items = [value] if f.metadata.get("many") else [v.strip() for v in str(value).split(",") if v.strip()]
        elif isinstance(value, (list, tuple)):
            items = list(value)
        else:
            raise OptionsError(f"{where}: {f.name}={value!r}: must be text or a path, not a {type(value).__name__}")
        if not all(isinstance(v, (str, os.PathLike)) for v in items):
            raise OptionsError(f"{where}: {f.name}={value!r}: the items must be names or paths")
        items = [str(v) for v in items]
        if not items:
            why = f.metadata.get("empty") or "names nothing (give comma-separated names)"
            raise OptionValueError(f"{flag} {value!r}: {why}")
        bad = [v for v in items if choices and v not in choices]
        if bad:
            raise OptionValueError(f"{flag} {bad[0]!r}: each one of {', '.join(map(str, choices))}")
        return tuple(items)
    if isinstance(value, (list, tuple, set, dict)):
        raise OptionsError(f"{where}: {f.name}={value!r}: takes one value, not a {type(value).__name__}")
    if kind.startswith("bool"):
        if isinstance(value, str) and choices == ("on", "off") and value in choices:
            return value == "on"
        if not isinstance(value, bool):
            raise OptionsError(f"{where}: {f.name}={value!r}: must be True or False")
        return value
    if kind.startswith(("int", "float")):
        what = "an integer" if kind.startswith("int") else "a number"
        if isinstance(value, str):
            try:
                return (int if kind.startswith("int") else float)(value.strip())
            except ValueError:
                raise OptionValueError(f"{flag} {value!r}: must be {what}") from None
        number = numbers.Integral if kind.startswith("int") else numbers.Real
        if isinstance(value, bool) or not isinstance(value, number):
            raise OptionsError(
                f"{where}: {f.name}={value!r}: must be {what} (or a string of one, as on the command line)"
            )
        return value
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        value = str(value)  # a text option (--iteration 20): what the command line would give
    if not isinstance(value, (str, os.PathLike)):
        raise OptionsError(f"{where}: {f.name}={value!r}: must be text or a path, not a {type(value).__name__}")
    if choices and value not in choices:
        raise OptionValueError(f"{flag} {value!r}: one of {', '.join(map(str, choices))}")
    return value


def resolve_options(cls: type, given: dict[str, object], where: str, dataset: str | None = None) -> typing.Any:
    """The options of one command call as an instance of ``cls``: the defaults, then the ``config`` file
    in ``given`` (if any), then the other values of ``given``, each checked and converted to its field's
    type; an unknown name is a ``TypeError`` naming the valid ones, a missing required option a
    ``TypeError`` naming its flag. Nothing is read or written but the config file."""
    given = dict(given)
    config = given.pop("config", None)
    fs = {f.name: f for f in command_fields(cls, dataset)}
    unknown = sorted(set(given) - set(fs))
    if unknown:
        raise OptionsError(f"{where}: unknown option {unknown[0]!r}; the valid ones: {', '.join(sorted(fs))}")
    values: dict[str, object] = {}
    if config is not None:
        from_file = read_options_file(config)
        bad = sorted(set(from_file) - set(fs))
        if bad:
            raise ConfigFileError(f"--config {config}: unknown option {bad[0]!r} (options: {', '.join(sorted(fs))})")
        values.update(from_file)
    values.update(given)
    out = {}
    for name, f in fs.items():
        choices = field_choices(cls, f, dataset)
        value = _typed_value(cls, f, values[name], choices, where) if name in values else field_default(cls, f, dataset)
        if f.metadata.get("required") and value is None:
            raise OptionsError(f"{where}: missing the required option {name!r} ({flag_of(f)})")
        out[name] = value
    excluded = {f.name: f.default for f in dataclasses.fields(cls) if f.name not in fs}
    return cls(**out, **excluded)


def options_markdown(cls: type, dataset: str | None = None) -> str:
    """The options of ``cls`` as a Markdown table (flag, type, default, meaning): the docs' tables."""
    rows = ["| option | type | default | meaning |", "|---|---|---|---|"]
    if getattr(cls, "command", None):
        rows.append(
            "| `--config FILE` | path | | a YAML file of these options by name; those given on the command line "
            "override it |"
        )
    for f in command_fields(cls, dataset):
        kind = field_type(cls, f.name).replace(" | None", "")
        choices = field_choices(cls, f, dataset)
        kind = {"tuple[str, ...]": "list", "tuple[int, ...]": "list of int", "str": "text"}.get(kind, kind)
        if kind == "bool" and choices == ("on", "off"):
            kind = "on/off"
        elif choices and kind not in ("list", "bool"):
            kind = "choice"
        flag = f.name.upper() if f.metadata.get("positional") else flag_of(f)
        default = displayed_default(cls, f, dataset)
        shown = (
            "required"
            if f.metadata.get("required")
            else ("" if default is None or default is False or default == "" else f"`{default}`")
        )
        text = (f.metadata.get("help") or "").replace("|", "\\|").replace("{dataset}", dataset or "<dataset>")
        if choices:
            text += f" (one of {', '.join(map(str, choices))})"
        if f.metadata.get("aliases"):
            text += "; also " + ", ".join(f"`{a}`" for a in f.metadata["aliases"])
        if f.metadata.get("renamed_from"):
            text += "; formerly " + ", ".join(f"`{a}`" for a in f.metadata["renamed_from"])
        rows.append(f"| `{flag}` | {kind} | {shown} | {text} |")
    return "\n".join(rows) + "\n"
