"""The ``hwdisplay`` command line.

Every error caused by input (a file, a value, an option) is printed as one line naming what is wrong and
exits with status 2; a device that is missing or fails (no GL, no display, a window failing mid-run) is one
line and status 1, after the device was put back in a safe state. ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import sys

try:  # a Ctrl-C while the modules load is one line, as later while the parser loads (main)
    import argparse
    import contextlib
    import logging
    import os
    import re
    import signal
    import time
    import warnings
    from collections.abc import Iterator, Sequence
    from typing import NoReturn

    from hwdisplay.commands import animate, calibrate, demo, dryrun, export, hdr, monitors, play, synth
    from hwdisplay.commands import refine as refine_command
    from hwdisplay.commands import verify as verify_command
    from hwdisplay.errors import DeviceError, FieldsNamed, InputError
except KeyboardInterrupt:
    print("hwdisplay: interrupted while starting; nothing was written", file=sys.stderr)
    raise SystemExit(130) from None

#: The subcommands by name, in the order ``--help`` lists them: each a module of :mod:`hwdisplay.commands` with
#: ``add_parser(sub)`` and ``run(args)``.
COMMANDS = {"synth": synth, "animate": animate, "play": play, "dryrun": dryrun, "monitors": monitors, "demo": demo,
            "export": export, "hdr": hdr, "calibrate": calibrate, "verify": verify_command,
            "refine": refine_command}


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line and exit 2, like every other input error (the usage
    stays in ``--help``)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _version() -> str:
    """The installed package's version (its metadata, as pip knows it)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("hwdisplay")
    except PackageNotFoundError:
        return "(not installed: pip install -e . in the repository)"


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    from hwdisplay.memory import ENV_VAR

    parser = _Parser(
        prog="hwdisplay",
        description="Adaptive image synthesis for compressive displays (Heide et al. 2013) and their drivers.")
    parser.add_argument("--version", action="version", version=f"hwdisplay {_version()}",
                        help="print the installed version (hwdisplay X.Y.Z) and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for command in COMMANDS.values():
        command.add_parser(sub)
    _add_at_every_level(parser, "--debug", action="store_true", default=False,
                        help="show tracebacks instead of one-line errors")
    _add_at_every_level(parser, "--max-memory", type=_max_memory, default=None, metavar="SIZE",
                        help="the most memory one allocation sized by the input may take, e.g. 4G "
                             f"(default: ${ENV_VAR}, else half of the physical memory or of ulimit -v, "
                             "whichever is less)")
    return parser


def _max_memory(text: str) -> int:
    from hwdisplay.memory import parse_size

    try:
        return parse_size(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _add_at_every_level(parser: argparse.ArgumentParser, flag: str, top: bool = True, **kwargs) -> None:
    """``flag`` on ``parser`` and on every subcommand below it, so that it may come before or after any
    subcommand (``hwdisplay --debug hdr play …`` and ``hwdisplay hdr play … --debug`` alike); below the top
    the option has no default of its own, so a value given earlier on the line stands."""
    parser.add_argument(flag, **(kwargs if top else {**kwargs, "default": argparse.SUPPRESS}))
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                _add_at_every_level(child, flag, top=False, **kwargs)



def _interrupt(signum: int, frame) -> None:
    raise KeyboardInterrupt


@contextlib.contextmanager
def _one_line_warnings(own_process: bool, parser: argparse.ArgumentParser) -> Iterator[None]:
    """This run's warnings on standard error as ``hwdisplay: warning: …``, one line each, like the errors: each
    distinct warning (message and place) once per run, whatever ran before in the process (the filters are
    copied and the once-per-place registries start afresh, so ``-W`` and a caller's filters still apply).

    In-process (``own_process`` false: :func:`main` called with its ``argv``) the caller gets the warnings too,
    issued again on leaving, to its own filters and recorders (``pytest.warns``, ``catch_warnings``). A warning
    that names fields (:class:`~hwdisplay.errors.FieldWarning`) names the options of ``parser`` instead."""
    shown: list[warnings.WarningMessage] = []

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        if isinstance(message, FieldsNamed):
            message = category(in_options(message, parser))
        print(f"hwdisplay: warning: {message}", file=sys.stderr)  # the stream of now (a caller may capture it)
        shown.append(warnings.WarningMessage(message, category, filename, lineno))

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default", append=True)  # below the caller's filters; resets the registries
            warnings.showwarning = show
            yield
    finally:
        if not own_process:
            for w in shown:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)


def _log_as_one_line_warnings(debug: bool) -> None:
    """The drivers' log records (a backlight lost and re-opened, a sender thread stopped) on standard error
    as ``hwdisplay: warning: …`` lines, like :func:`warnings.warn`'s; with ``--debug`` also the debug ones."""
    for name in ("drivers", "hwdisplay"):
        logger = logging.getLogger(name)
        handler = logging.StreamHandler(sys.stderr)  # this run's standard error
        handler.setFormatter(logging.Formatter("hwdisplay: warning: %(message)s"))
        logger.handlers[:] = [handler]
        logger.setLevel(logging.DEBUG if debug else logging.WARNING)


#: The options and arguments that name files or folders, by their ``args`` name; those in ``_SPECS`` may carry
#: ``?key=value`` options after the path.
_PATH_OPTIONS = {"scene": "--scene", "out": "--out", "result": "RESULT_DIR", "prototype": "--prototype",
                 "record": "--record", "timing": "--timing", "targets": "IMAGE.exr", "frames_in": "FRAMES"}
_SPECS = ("scene", "targets", "frames_in")
#: The longest file name (path component) and path the file system takes, in bytes (Linux: NAME_MAX, PATH_MAX).
NAME_MAX, PATH_MAX = 255, 4096


def _check_path_lengths(args: argparse.Namespace) -> None:
    """Refuse a path that no file system call would take, naming its option: a file name longer than
    :data:`NAME_MAX` or a path longer than :data:`PATH_MAX` bytes (the system's ``File name too long`` names
    neither the option nor which part).

    Raises
    ------
    InputError
        Naming the option, the start of the path and its length.
    """
    for dest, option in _PATH_OPTIONS.items():
        values = getattr(args, dest, None)
        for value in values if isinstance(values, list) else [values]:
            if value is None:
                continue
            path = str(value).partition("?")[0] if dest in _SPECS else str(value)
            longest = max((os.fsencode(part) for part in path.split("/")), key=len)
            start = f"{path[:40]}…" if len(path) > 40 else path
            if len(longest) > NAME_MAX:
                raise InputError(f"{option} {start}: a file name of {len(longest)} bytes, longer than the {NAME_MAX} "
                                 "a file system takes")
            if len(os.fsencode(path)) >= PATH_MAX:
                raise InputError(f"{option} {start}: a path of {len(os.fsencode(path))} bytes, longer than the "
                                 f"{PATH_MAX - 1} a file system takes")


#: A value that argparse would take for an option of its own: a negative number, or a list of numbers that
#: starts with one (``-1,1``, ``-.5,0.5``, ``-1e-3``).
_NEGATIVE_VALUE = re.compile(r"-\.?\d[\d.eE+,-]*")


def _value_options(parser: argparse.ArgumentParser) -> set[str]:
    """The option strings, of ``parser`` and every subcommand below it, that take exactly one value."""
    options = set()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                options |= _value_options(child)
        elif action.option_strings and action.nargs is None:
            options.update(action.option_strings)
    return options


def join_negative_values(parser: argparse.ArgumentParser, argv: Sequence[str]) -> list[str]:
    """``argv`` with each negative-number value written as its option's own (``--layer-depths -1,1`` becomes
    ``--layer-depths=-1,1``), so values beginning with '-' parse as users type them: argparse takes a token
    such as ``-1,1`` for an option, not a value. Only tokens after an option that takes one value and before
    ``--`` are joined."""
    takes_value, out = _value_options(parser), []
    tokens = iter(argv)
    for token in tokens:
        if token == "--":
            out.extend([token, *tokens])
            break
        if token in takes_value:
            value = next(tokens, None)
            if value is not None and _NEGATIVE_VALUE.fullmatch(value):
                out.append(f"{token}={value}")
                continue
            out.append(token)
            if value is not None:
                out.append(value)
            continue
        out.append(token)
    return out


#: The library's fields whose option has another name than the field (the rest are their options' ``dest``).
FIELD_OPTIONS = {"backlight_url": "--backlight", "subsets": "--sart-subsets"}


def _subcommand(parser: argparse.ArgumentParser, args: argparse.Namespace) -> argparse.ArgumentParser:
    """The parser of the (sub)subcommand that ``args`` ran: ``synth``'s, or ``hdr synth``'s."""
    for name in (args.command, getattr(args, "hdr_command", None)):
        children = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if name is None or not children:
            break
        parser = children[0].choices[name]
    return parser


def in_options(error: FieldsNamed, parser: argparse.ArgumentParser) -> str:
    """``error``'s message with each field it names (:attr:`~hwdisplay.errors.FieldsNamed.fields`) written as the
    option of ``parser`` that sets it (its long option string, or a positional's metavar), e.g. ``ray_budget must
    be in (0, 1], got 3`` as ``--ray-budget must be in (0, 1], got 3``; a field no option sets stays as it is."""
    options = {action.dest: action.option_strings[-1] if action.option_strings else action.metavar or action.dest
               for action in parser._actions}
    message = str(error)
    for field in error.fields:
        option = FIELD_OPTIONS.get(field) or options.get(field)
        if option is not None:
            # the field as a word of its own, not part of a path or a name (…/prototype.toml, prototype's)
            message = re.sub(rf"(?<![^\s(]){re.escape(field)}(?=[\s:,;)]|$)", option, message, count=1)
    return message


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hwdisplay`` console script; returns the exit status."""
    from hwdisplay.memory import set_budget

    try:
        parser = build_parser()  # loads the displays' modules (scipy): a Ctrl-C may come meanwhile
        args = parser.parse_args(join_negative_values(parser, sys.argv[1:] if argv is None else argv))
        args.command_line = ["hwdisplay", *(sys.argv[1:] if argv is None else argv)]  # recorded in result.json
        sub = _subcommand(parser, args)
        args.in_options = lambda error: in_options(error, sub)  # what a command prints naming fields, in options
    except KeyboardInterrupt:
        print("hwdisplay: interrupted while starting; nothing was written", file=sys.stderr)
        return 130
    set_budget(args.max_memory)
    command = " ".join(filter(None, (args.command, getattr(args, "hdr_command", None))))  # as typed: hdr synth
    started = time.perf_counter()
    _log_as_one_line_warnings(args.debug)
    # SIGTERM as Ctrl-C: playback restores the desktop and blanks the LEDs, and no partial result is left
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        _check_path_lengths(args)
        with _one_line_warnings(argv is None, _subcommand(parser, args)):
            return COMMANDS[args.command].run(args)
    except InputError as error:
        if args.debug:
            raise
        print(f"hwdisplay {command}: error: {in_options(error, _subcommand(parser, args))}", file=sys.stderr)
        return 2
    except DeviceError as error:
        if args.debug:
            raise
        print(f"hwdisplay {command}: device error: {in_options(error, _subcommand(parser, args))}", file=sys.stderr)
        return 1
    except OSError as error:  # a file system or system error mid-run (disk full, permissions)
        if args.debug:
            raise
        print(f"hwdisplay {command}: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as interrupt:  # what lies at --out now: hwdisplay.io.outdir.Interrupted's outcome
        outcome = getattr(interrupt, "outcome", None)
        print(f"hwdisplay {command}: interrupted after {time.perf_counter() - started:.1f} s"
              + (f"; {outcome}" if outcome else ""), file=sys.stderr)
        return 130
    finally:
        if argv is None:  # this process's own command, done: a signal now would only kill its exit, unannounced
            for signum in (signal.SIGINT, signal.SIGTERM):
                signal.signal(signum, signal.SIG_IGN)


if __name__ == "__main__":
    sys.exit(main())
