"""``--config FILE`` for every program: command-line options and library configs from one file.

A program builds its ``argparse`` parser as usual and parses with ``parse_args(parser, argv,
sections=...)`` instead of ``parser.parse_args(argv)``.  That adds ``--config FILE`` (YAML by
the ``.yaml``/``.yml`` extension, else JSON), whose top-level keys are

* the program's options, by their ``argparse`` names (``model_path`` or ``model-path`` for
  ``--model-path``; positionals too), typed by the option: ``type=int`` takes an integer,
  ``float`` a number, a path option a string, a flag ``true``/``false``, ``choices`` one of
  them, a many-valued option a list (or one value);
* typed sections for the library configs the program has (``fit:`` -> ``FitConfig``,
  ``sequence:`` -> ``SequenceConfig``), loaded strictly by ``config_io.from_dict``.

Explicit command-line flags override the file; the file overrides the options' defaults.  A
key that is not an option or section, or a value of the wrong type, ends the program with one
line, ``error: FILE: unknown key 'fit.solver.nmae' (...)``, and exit status 2.

``section(args, "fit", FitConfig, {"mode": "mode", "solver.name": "solver"})`` then builds a
section's config: the section's values over the defaults, and on top the options mapped to
fields, wherever an option was given (on the command line or in the file) or the section does
not set that field.
"""

from __future__ import annotations

import argparse
import copy
import os
import sys
from pathlib import Path

from prox_drake.config_io import type_name, from_dict, load_file, to_data, unknown_key
from prox_drake.errors import InputError

_FLAG_ACTIONS = (argparse._StoreTrueAction, argparse._StoreFalseAction, argparse.BooleanOptionalAction)


def _options(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {a.dest: a for a in parser._actions
            if a.dest not in ("help", "config") and a.dest is not argparse.SUPPRESS
            and not isinstance(a, (argparse._HelpAction, argparse._VersionAction))}


def _one(action: argparse.Action, value, source, key: str):
    """One value of option ``key`` from the file, converted as the command line would."""
    tp = action.type
    if tp is None or tp is str:
        if not isinstance(value, str):
            raise InputError(source, f"{key}: expected a string, got {type(value).__name__} {value!r} (quote it in "
                                     "YAML, e.g. '0:20' or 'off')")
        out = value
    elif tp in (int, float, bool):
        if isinstance(value, bool) != (tp is bool) or not isinstance(value, (int, float)) or \
                (tp is int and isinstance(value, float)):
            raise InputError(source, f"{key}: expected {type_name(tp)}, got {type(value).__name__} {value!r}")
        out = tp(value)
    elif isinstance(tp, type) and issubclass(tp, os.PathLike):
        if not isinstance(value, str):
            raise InputError(source, f"{key}: expected a path string, got {type(value).__name__} {value!r}")
        out = tp(value)
    else:  # a custom parsing function: give it the text the command line would
        text = ",".join(str(v) for v in value) if isinstance(value, list) else str(value)
        try:
            out = tp(text)
        except (argparse.ArgumentTypeError, ValueError, TypeError) as exc:
            raise InputError(source, f"{key}: {exc}") from None
    if action.choices is not None and out not in action.choices:
        raise InputError(source, f"{key}: expected one of {', '.join(map(str, action.choices))}, got {value!r}")
    return out


def _value(action: argparse.Action, value, source, key: str):
    if isinstance(action, _FLAG_ACTIONS):
        if not isinstance(value, bool):
            raise InputError(source, f"{key}: expected true or false, got {type(value).__name__} {value!r}")
        return value
    if value is None and action.default is None and not action.required:
        return None
    many = action.nargs in ("+", "*") or isinstance(action, (argparse._AppendAction, argparse._ExtendAction))
    if many:
        values = value if isinstance(value, list) else [value]
        if action.nargs == "+" and not values:
            raise InputError(source, f"{key}: expected at least one value")
        return [_one(action, v, source, f"{key}[{i}]") for i, v in enumerate(values)]
    if isinstance(value, list) and (action.type is None or action.type in (int, float, str)
                                    or isinstance(action.type, type)):
        raise InputError(source, f"{key}: expected one value, got a list")
    return _one(action, value, source, key)


def _resolve(cls):
    """A section's dataclass, given as the class or lazily as ``"module:Name"``."""
    if isinstance(cls, str):
        import importlib

        module, _, name = cls.partition(":")
        return getattr(importlib.import_module(module), name)
    return cls


def read_config(parser: argparse.ArgumentParser, path, sections: dict | None = None,
                aliases: dict | None = None) -> tuple[dict, dict]:
    """(option dest -> value, section -> data) from a configuration file, checked against the parser.

    Raises:
        InputError: naming the file and the key: unknown, wrong type, or a bad section value.
    """
    sections = sections or {}
    aliases = aliases or {}
    options = _options(parser)
    data = load_file(path)
    values: dict = {}
    found: dict = {}
    for raw, value in data.items():
        key = aliases.get(str(raw).replace("-", "_"), str(raw).replace("-", "_"))
        if key in sections and (isinstance(value, dict) or key not in options):
            from_dict(_resolve(sections[key]), value, source=path, where=key)  # check now: errors before any work
            found[key] = value
            if key in options and isinstance(options[key], argparse._StoreTrueAction):
                values[key] = True  # e.g. fit.py's `sequence:` section implies --sequence
        elif key in options:
            if key in values:
                raise InputError(path, f"'{raw}' given twice (as '{key}' and an alias)")
            values[key] = _value(options[key], value, path, str(raw))
        else:
            raise unknown_key(path, "", str(raw), [k for k in options] + [s for s in sections if s not in options])
    return values, found


def _given_on_command_line(parser: argparse.ArgumentParser, argv) -> set[str]:
    """Dests the command line sets explicitly (every default suppressed, nothing required)."""
    saved = [(a, a.default, a.required, a.nargs, a.type, a.choices) for a in parser._actions]
    try:
        for a in parser._actions:
            a.default = argparse.SUPPRESS
            a.required = False
            if not a.option_strings:  # an absent positional then stays SUPPRESS (no type, no choices)
                a.type, a.choices = None, None
                if a.nargs is None:
                    a.nargs = "?"
        ns, _ = parser.parse_known_args(argv)
    finally:
        for a, default, required, nargs, type_, choices in saved:
            a.default, a.required, a.nargs, a.type, a.choices = default, required, nargs, type_, choices
    return set(vars(ns))


def parse_args(parser: argparse.ArgumentParser, argv=None, sections: dict | None = None,
               aliases: dict | None = None) -> argparse.Namespace:
    """``parser.parse_args(argv)`` with ``--config FILE`` (see the module docstring).

    Args:
        sections: section name -> config dataclass the file may hold (``{"fit": FitConfig}``;
            or ``"module:Name"``, imported only when the file has that section).
        aliases: file key -> option dest (fit.py reads the run record's ``model`` as ``body``).

    Returns:
        The namespace, plus ``config_given`` (dests set on the command line or in the file) and
        ``config_sections`` (section -> its data in the file), for ``given`` and ``section``.
        A bad file prints ``error: FILE: ...`` and exits with status 2.
    """
    parser.add_argument("--config", type=Path, metavar="FILE",
                        help="YAML (.yaml) or JSON file of these options (keys: the option names; "
                             + (f"sections: {', '.join(sections)}; " if sections else "")
                             + "flags on the command line override it)")
    argv = list(sys.argv[1:] if argv is None else argv)
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--config", type=Path)
    config_path = pre.parse_known_args(argv)[0].config
    values, found = {}, {}
    if config_path is not None:
        try:
            values, found = read_config(parser, config_path, sections, aliases)
        except InputError as exc:
            print(f"error: {exc}", file=sys.stderr)
            raise SystemExit(2) from None
    options = _options(parser)
    for dest in values:  # given by the file: the command line need not repeat it
        action = options[dest]
        action.required = False
        if not action.option_strings and action.nargs is None:
            action.nargs = "?"
    args = parser.parse_args(argv)
    on_line = _given_on_command_line(parser, argv)
    for dest, value in values.items():
        if dest not in on_line:
            setattr(args, dest, value)
    args.config_given = on_line | set(values)
    args.config_sections = found
    return args


def given(args: argparse.Namespace) -> set[str]:
    """Dests given explicitly, on the command line or in the ``--config`` file."""
    return getattr(args, "config_given", set())


def _set(data: dict, dotted: str, value) -> None:
    *parents, last = dotted.split(".")
    for p in parents:
        data = data.setdefault(p, {})
    data[last] = value


def _has(data: dict, dotted: str) -> bool:
    for p in dotted.split("."):
        if not isinstance(data, dict) or p not in data:
            return False
        data = data[p]
    return True


def section(args: argparse.Namespace, name: str, cls, options: dict | None = None, **fixed):
    """The ``cls`` config of section ``name``: the file's section, then the mapped options.

    Args:
        options: dotted field -> option dest, or (dest, convert) to transform the option's
            value (``{"solver.name": "solver"}``).  An option is applied when it was given (on
            the command line or in the file) or when the section does not set that field.
        fixed: fields set regardless (e.g. ``frame=fit_config`` of a ``SequenceConfig``).

    Raises:
        InputError: (naming the config file) when the combination is not a valid ``cls``.
    """
    data = copy.deepcopy(getattr(args, "config_sections", {}).get(name) or {})
    source = getattr(args, "config", None)
    for k in fixed:
        if k in data:
            raise InputError(source, f"key '{name}.{k}' is not read here (this program sets it from other keys)")
    for field_name, spec in (options or {}).items():
        dest, convert = spec if isinstance(spec, tuple) else (spec, None)
        if dest in given(args) or not _has(data, field_name):
            value = getattr(args, dest)
            _set(data, field_name, to_data(convert(value) if convert else value))
    config = from_dict(cls, data, source=source, where=name)
    return config.with_(**fixed) if fixed and hasattr(config, "with_") else config
