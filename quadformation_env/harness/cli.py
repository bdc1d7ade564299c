"""Command-line flags from dataclasses (argparse): ``--field-name VALUE`` per field, the field's
docstring as its help.

:func:`parse_dataclass_args` parses a script's ``Args`` dataclass; :func:`config_args` builds such
an ``Args`` from a configuration dataclass (e.g. :class:`~quadformation_env.harness.training.TrainConfig`)
with some fields renamed, left out or given other defaults, and :func:`config_from_args` turns
the parsed ``Args`` back into the configuration, so a script states only how its flags differ.

Errors: every script ends in :func:`run_main`, which turns the errors a user can cause (a bad
flag value, an unknown name, an output path that cannot be written, a damaged checkpoint, a
missing extra, an unreachable Ray cluster) into one line ``<script>: error: <message>`` on
stderr with exit status 2 (argparse's convention), and an interrupt into one line
``interrupted`` (exit status 130). ``--debug`` (a flag of every parser made here) or the
environment variable ``QUADFORMATION_DEBUG=1`` shows the full traceback instead; any other
exception (a bug) keeps its traceback. :func:`argument_parser` is the scripts' parser (one-line
argparse errors, ``--debug``, every help stating its default once), :func:`add_scenario_argument`
a ``--scenario`` flag that names the registered scenarios, and :func:`check_output_dir` /
:func:`check_output_file` refuse an unwritable ``--out`` / ``--video`` before any work.
"""

from __future__ import annotations

import argparse
import ast
import copy
import dataclasses
import inspect
import linecache
import os
import re
import shlex
import sys
import tempfile
import textwrap
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NoReturn, get_type_hints

__all__ = ["DEBUG_ENV", "ArgumentParser", "HelpFormatter", "UsageError", "add_scenario_argument", "argument_parser",
           "check_output_dir", "check_output_file", "config_args", "config_from_args", "debug_requested",
           "field_docs", "given_fields", "nonnegative_float", "nonnegative_int", "parse_dataclass_args",
           "positive_float", "positive_int", "run_main", "scenario_names", "user_message"]

DEBUG_ENV = "QUADFORMATION_DEBUG"
"""Environment variable: ``1`` (or ``true``, ``yes``, ``on``) makes :func:`run_main` show full tracebacks,
as ``--debug`` does."""
DEBUG_HELP = f"show the full traceback of an error instead of one line (also: {DEBUG_ENV}=1)"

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


# ---------------------------------------------------------------------------------------------
# The scripts' parser: one-line errors, --debug, each default stated once
# ---------------------------------------------------------------------------------------------
class UsageError(Exception):
    """A mistake on the command line (a value, a path, a combination of flags): :func:`run_main`
    prints its message as one line, ``<script>: error: <message>``, with exit status 2."""


_DEBUG_FLAGS = {"--debug"}
_debug_parsed = False  # set by a parsed --debug
_current_parser: ArgumentParser | None = None  # the latest parser that parsed (its flags name the fields)


def debug_requested(argv: Sequence[str] | None = None) -> bool:
    """Whether full tracebacks were asked for: ``--debug`` on the command line (``argv``, default
    ``sys.argv[1:]``) or parsed, or :data:`DEBUG_ENV` set to ``1``/``true``/``yes``/``on``."""
    if os.environ.get(DEBUG_ENV, "").strip().lower() in ("1", "true", "yes", "on"):
        return True
    args = sys.argv[1:] if argv is None else argv
    return _debug_parsed or any(a in _DEBUG_FLAGS for a in args)


class _DebugAction(argparse.Action):
    """``--debug``: stores nothing in the namespace (a dataclass ``Args`` has no such field)."""

    def __init__(self, option_strings, dest, **kw):
        kw.pop("default", None)
        super().__init__(option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, nargs=0, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        global _debug_parsed
        _debug_parsed = True


_STATES_DEFAULT = re.compile(r"\(default\b|%\(default\)", re.IGNORECASE)


def _shown(value: Any) -> str:
    """A default as it would be typed: sequences space-separated, an empty one ``none``."""
    if isinstance(value, (tuple, list)):
        return " ".join(str(v) for v in value) if value else "none"
    return str(value)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``(default: X)`` after every option's help, once: not where the help already states its
    default (``(default ...)``), also for an option without a help text;
    sequences shown as typed (``1000 1001``), switches as on / off."""

    @staticmethod
    def _default_text(action) -> str | None:
        if action.default is argparse.SUPPRESS or not (
                action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE)):
            return None
        if isinstance(action, argparse._StoreTrueAction | argparse._StoreFalseAction):
            return f"(default: {'on' if action.default else 'off'})"
        return f"(default: {_shown(action.default)})".replace("%", "%%")

    def _get_help_string(self, action):
        text = action.help or ""
        default = None if _STATES_DEFAULT.search(text) else self._default_text(action)
        return text if default is None else f"{text} {default}".strip()

    def _format_action(self, action):
        if not action.help and self._default_text(action) is not None:  # no help text: the default alone
            action = copy.copy(action)
            action.help = ""
            action.help = self._get_help_string(action)
        return super()._format_action(action)


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser whose errors are one line, ``<prog>: error: <message>`` (exit status 2),
    without the usage block (``--help`` prints it)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {_one_line(message)} (see --help)\n")

    def parse_known_args(self, args=None, namespace=None):
        global _current_parser, _debug_parsed
        _current_parser, _debug_parsed = self, False  # this command line's --debug, not an earlier one's
        return super().parse_known_args(args, namespace)


def argument_parser(description: str | None = None, **kwargs) -> ArgumentParser:
    """The scripts' parser: :class:`ArgumentParser` with :class:`HelpFormatter` and ``--debug``
    (full tracebacks, :func:`run_main`)."""
    kwargs.setdefault("formatter_class", HelpFormatter)
    parser = ArgumentParser(description=description, **kwargs)
    parser.add_argument("--debug", action=_DebugAction, help=DEBUG_HELP)
    return parser


def scenario_names() -> list[str]:
    """The registered scenario names in the registry's order (``paper`` first)."""
    from ..scenarios import SCENARIOS

    return list(SCENARIOS)


class _NameAction(argparse.Action):
    """A name (or ``nargs`` names) from ``names``; another is refused naming the flag and the choices:
    ``--scenario nosuch: unknown scenario 'nosuch'; choose from paper, tetrahedron, ...``."""

    def __init__(self, option_strings, dest, names: Sequence[str] = (), kind: str = "name", **kw):
        self.names, self.kind = tuple(names), kind
        super().__init__(option_strings, dest, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        for v in values if isinstance(values, list) else [values]:
            if v not in self.names:  # the message names the flag and the choices: no "see --help"
                parser.exit(2, f"{parser.prog}: error: {option_string} {v}: unknown {self.kind} {v!r}; "
                               f"choose from {', '.join(self.names)}\n")
        setattr(namespace, self.dest, values)


def _choices_help(text: str, names: Sequence[str]) -> str:
    listed = ", ".join(names).replace("%", "%%")
    return f"{text.rstrip('. ')}; choices: {listed}" if text else f"choices: {listed}"


def add_scenario_argument(parser: argparse.ArgumentParser, flag: str = "--scenario", *, default: Any = "paper",
                          names: Sequence[str] | None = None, help: str = "registered scenario",  # noqa: A002
                          kind: str = "scenario", **kwargs) -> argparse.Action:
    """A flag of scenario names (``names``, default :func:`scenario_names`): the help lists them and
    an unknown one is refused naming the flag and the choices (``nargs="+"`` for several)."""
    names = scenario_names() if names is None else list(names)
    return parser.add_argument(flag, action=_NameAction, names=names, kind=kind, default=default,
                               metavar=kwargs.pop("metavar", "NAME"), help=_choices_help(help, names), **kwargs)


def _checked(conv, test, what: str):
    def parse(text: str):
        try:
            v = conv(text)
        except (TypeError, ValueError, argparse.ArgumentTypeError):
            raise argparse.ArgumentTypeError(f"{what} expected, got {text!r}") from None
        if not test(v):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return v

    parse.__name__ = what
    return parse


positive_int = _checked(lambda s: _int_like(s), lambda v: v >= 1, "a positive integer")
"""argparse ``type``: an integer >= 1 (also written ``2e3``)."""
nonnegative_int = _checked(lambda s: _int_like(s), lambda v: v >= 0, "a non-negative integer")
"""argparse ``type``: an integer >= 0."""
positive_float = _checked(float, lambda v: v > 0 and v != float("inf"), "a positive number")
"""argparse ``type``: a finite number > 0."""
nonnegative_float = _checked(float, lambda v: 0 <= v < float("inf"), "a non-negative number")
"""argparse ``type``: a finite number >= 0."""


# ---------------------------------------------------------------------------------------------
# Output paths, checked before any work
# ---------------------------------------------------------------------------------------------
def _unwritable(path: str) -> str | None:
    """Why no folder ``path`` can be written into (``None``: it can), by writing and deleting a probe
    file in ``path`` or, where it does not exist yet, in its nearest existing parent."""
    target = os.path.abspath(path)
    here = target
    while not os.path.lexists(here):
        up = os.path.dirname(here)
        if up == here:
            break
        here = up
    if os.path.islink(here) and not os.path.exists(here):
        return f"{here} is a broken link"
    if not os.path.isdir(here):
        return "it is a file" if here == target else f"cannot be created: {here} is a file"
    try:
        fd, probe = tempfile.mkstemp(prefix=".write-probe-", dir=here)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        return f"cannot write there: {reason}" if here == target else f"cannot write in {here}: {reason}"
    return None


def check_output_dir(path: str | os.PathLike, flag: str = "--out") -> str:
    """``path`` if it is, or can be made, a folder this process can write into; else a
    :class:`UsageError` naming ``flag`` (before a script spends its run on a path it cannot write).

    Creates nothing: it writes and deletes a probe file in ``path``, or in its nearest existing
    parent where ``path`` does not exist yet (permissions, read-only file systems and a file in the
    way all show there)."""
    path = os.fspath(path)
    why = _unwritable(path)
    if why is not None:
        raise UsageError(f"{flag} {path}: {why}")
    return path


def check_output_file(path: str | os.PathLike, flag: str) -> str:
    """``path`` if a file can be written there (not a folder; its folder is, or can be made, a
    writable one: :func:`check_output_dir`; the writer creates it); else a :class:`UsageError`
    naming ``flag``."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise UsageError(f"{flag} {path}: it is a folder; give a file path")
    why = _unwritable(os.path.dirname(os.path.abspath(path)))
    if why is not None:
        raise UsageError(f"{flag} {path}: its folder {why.replace('it is a file', 'is a file')}")
    return path


# ---------------------------------------------------------------------------------------------
# run_main: user errors as one line, interrupts as one line, bugs with their traceback
# ---------------------------------------------------------------------------------------------
_EXTRAS = {"torch": "rl", "stable_baselines3": "rl", "tensorboard": "rl", "matplotlib": "viz", "imageio": "viz",
           "imageio_ffmpeg": "viz", "plotly": "viz", "ray": "ray"}
"""Top-level module -> the package extra that installs it (``pyproject.toml``)."""


def _one_line(text: str) -> str:
    return "; ".join(line.strip() for line in str(text).splitlines() if line.strip())


def _raised_by_raise(exc: BaseException) -> bool:
    """Whether ``exc`` came from a ``raise`` statement (a check's message), not from the interpreter
    (``x[k]`` of a missing key, an operation on the wrong type: a bug)."""
    tb = exc.__traceback__
    if tb is None:
        return True
    while tb.tb_next is not None:
        tb = tb.tb_next
    return linecache.getline(tb.tb_frame.f_code.co_filename, tb.tb_lineno).lstrip().startswith("raise")


def _field_flags() -> dict[str, str]:
    """Field (and configuration field) name -> its flag, of the latest parser."""
    parser = _current_parser
    if parser is None:
        return {}
    out: dict[str, str] = {}
    for action in parser._actions:
        longs = [o for o in action.option_strings if o.startswith("--")]
        if longs and action.dest not in (argparse.SUPPRESS, "help"):
            out.setdefault(action.dest, longs[0])
    for arg, field in getattr(parser, "_config_fields", {}).items():
        if arg in out:
            out.setdefault(field, out[arg])
    return out


def _name_the_flag(message: str) -> str:
    """``message`` prefixed with the flag of the field it starts with (``num_envs must ...``,
    ``TrainConfig.num_envs must ...``) or names qualified (``... Scenario.duration ...``)."""
    flags = _field_flags()
    if not flags or re.search(r"(?<![\w-])--[a-z]", message):
        return message
    m = re.match(r"(?:[A-Z]\w*\.)?([a-z_][a-z0-9_]*)(?=:|\s*=|\s+(?:must|is|are|has|should|needs|expects)\b)",
                 message)
    names = [m.group(1)] if m else []
    names += re.findall(r"\b[A-Z]\w*\.([a-z_][a-z0-9_]*)\b", message)
    for name in names:
        if name in flags:
            return f"{flags[name]}: {message}"
    return message


def user_message(exc: BaseException) -> str | None:
    """The one-line message of an error the user caused (or can fix), ``None`` for a bug.

    User errors: :class:`UsageError`; ``ValueError``; ``TypeError`` and ``KeyError`` raised by a
    check (a ``raise`` statement, e.g. a configuration's validation or an unknown name);
    ``FileExistsError``, ``FileNotFoundError``, ``PermissionError`` and other ``OSError`` of a path;
    ``ConnectionError`` / ``TimeoutError`` (a cluster); ``CheckpointError``
    (:mod:`quadformation_env.harness.runs`); an ``ImportError`` of a package extra (with the
    install hint). A Ray task's error is judged by its cause."""
    cause = getattr(exc, "cause", None)
    if "RayTaskError" in type(exc).__name__ and isinstance(cause, BaseException):
        exc = cause
    names = {c.__name__ for c in type(exc).__mro__}
    if isinstance(exc, UsageError) or names & {"CheckpointError", "DependencyNotInstalled"}:
        return _one_line(exc)
    if isinstance(exc, ImportError):
        text = str(exc)
        if "pip install" in text:
            return _one_line(text)
        top = (exc.name or "").split(".")[0]
        if isinstance(exc, ModuleNotFoundError) and top in _EXTRAS:
            extra = _EXTRAS[top]
            return (f'{top} is not installed; it comes with the "{extra}" extra: '
                    f'pip install "quadformation_env[{extra}]"')
        return None
    if isinstance(exc, OSError):
        if isinstance(exc, ConnectionError | TimeoutError) or exc.filename is not None or isinstance(
                exc, FileExistsError | FileNotFoundError | PermissionError | NotADirectoryError | IsADirectoryError):
            if exc.filename is not None and exc.strerror:
                other = f" -> {exc.filename2}" if exc.filename2 is not None else ""
                return f"{exc.filename}{other}: {exc.strerror}"
            return _one_line(exc)
        return None
    if isinstance(exc, KeyError):
        if not _raised_by_raise(exc):
            return None
        text = exc.args[0] if len(exc.args) == 1 and isinstance(exc.args[0], str) else str(exc)
        return _name_the_flag(_one_line(text))
    if isinstance(exc, TypeError):
        return _name_the_flag(_one_line(exc)) if _raised_by_raise(exc) else None
    if isinstance(exc, ValueError):
        return _name_the_flag(_one_line(exc)) or type(exc).__name__
    return None


def _command(argv: Sequence[str]) -> str:
    prefix = ["python"] if argv and argv[0].endswith(".py") else []
    return shlex.join([*prefix, *argv])


def run_main(main: Callable[[], Any], *, resume_flag: str | None = None) -> NoReturn:
    """Run a script's ``main()`` and exit: its return value as the exit status where it is an
    ``int`` (else 0).

    A user error (:func:`user_message`; also ``SystemExit`` with a message) prints one line
    ``<script>: error: <message>`` on stderr and exits with status 2; ``KeyboardInterrupt`` prints
    ``interrupted`` and exits with 130 (``resume_flag``, for the training scripts: the line says
    how to continue, ``interrupted; continue this run with: <the same command> --resume``). Any
    other exception is a bug and propagates with its traceback, as every error does with
    ``--debug`` or ``QUADFORMATION_DEBUG=1`` (:func:`debug_requested`).

    >>> if __name__ == "__main__":                                      # doctest: +SKIP
    ...     run_main(lambda: main(parse_dataclass_args(Args)))
    """
    prog = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else "python"
    try:
        rc = main()
    except SystemExit as exc:
        if isinstance(exc.code, str) and not debug_requested():
            _fail(prog, exc.code)
        raise
    except KeyboardInterrupt:
        if debug_requested():
            raise
        line = "interrupted"
        if resume_flag is not None:
            argv = list(sys.argv)
            line += f"; continue this run with: {_command(argv if resume_flag in argv else [*argv, resume_flag])}"
        _stderr_line(line)
        sys.exit(130)
    except Exception as exc:
        message = None if debug_requested() else user_message(exc)
        if message is None:
            raise
        _fail(prog, message)
    sys.exit(rc if isinstance(rc, int) and not isinstance(rc, bool) else 0)


def _stderr_line(line: str) -> None:
    try:
        sys.stdout.flush()
    except (OSError, ValueError):
        pass
    lead = "\n" if getattr(sys.stderr, "isatty", lambda: False)() else ""  # past a progress bar's line
    print(f"{lead}{line}", file=sys.stderr, flush=True)


def _fail(prog: str, message: str) -> NoReturn:
    _stderr_line(f"{prog}: error: {_one_line(message)}")
    sys.exit(2)


def parse_dataclass_args(cls, argv: Sequence[str] | None = None, description: str | None = None,
                         names: Mapping[str, Sequence[str]] | None = None):
    """Parse ``argv`` into ``cls`` (a dataclass): ``--field-name VALUE`` per field, the field's
    docstring as help (its default added once, :class:`HelpFormatter`); bools as
    ``--flag/--no-flag``, tuples as ``nargs="+"``, ``None`` accepted for optional fields, integers
    also as ``2e6``; ``--debug`` as every script's (:func:`run_main`).

    ``names``: field -> the names it takes (the help lists them, another is refused naming the
    flag); a field ``scenario`` (or a tuple field ``scenarios``) takes the registered scenario
    names unless ``names`` says otherwise. Errors are one line (:class:`ArgumentParser`)."""
    hints = get_type_hints(cls)
    docs = field_docs(cls)
    parser = argument_parser(description=description or (cls.__doc__ or "").strip())
    parser._config_fields = dict(getattr(cls, "__config_fields__", {}))
    names = dict(names or {})
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        flag = "--" + f.name.replace("_", "-")
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        text = str(tp)
        optional = "None" in text or "Optional" in text
        kw: dict[str, Any] = {"default": default, "help": docs.get(f.name, "").replace("%", "%%"), "dest": f.name}
        if f.name in ("scenario", "scenarios") and f.name not in names and "str" in text:
            names[f.name] = scenario_names()
        if tp is bool:
            kw["action"] = argparse.BooleanOptionalAction
        elif "tuple" in text or "list" in text:
            base = _int_like if "int" in text else (float if "float" in text else str)
            kw.update(nargs="+", type=base)
        else:
            base = _int_like if "int" in text and "float" not in text else (
                float if "float" in text else str)
            kw["type"] = _optional(base) if optional else base
        if f.name in names:
            kind = "scenario" if f.name in ("scenario", "scenarios") else f.name.rstrip("s").replace("_", " ")
            kw.update(action=_NameAction, names=list(names[f.name]), kind=kind, metavar="NAME",
                      help=_choices_help(kw["help"], names[f.name]))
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
