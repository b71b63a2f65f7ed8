"""Entry point of the ``undertone`` command.

Each command lives in its own module ``cmd_<name>.py`` of this package with ``register(sub)``
(adds its parser and sets ``func``). Every error Undertone raises on purpose, and
every argument error, becomes one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from ..engine.errors import UndertoneError

COMMANDS = ("demo", "render", "analyze", "presets", "paper", "bench", "play", "devices", "map",
            "find-undertone", "build-plugin", "build-engine")

EXIT_OK = 0
EXIT_USAGE = 2


class OneLineParser(argparse.ArgumentParser):
    """argparse prints usage plus the error; we promise a single line."""

    def error(self, message):  # noqa: D401 - argparse API
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


class _Version(argparse.Action):
    """--version, reading the package metadata only when asked (it costs start-up time)."""

    def __call__(self, parser, namespace, values, option_string=None):
        from .. import __version__

        sys.stdout.write(f"undertone {__version__}\n")
        parser.exit(0)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="undertone",
        description="Undertone: a physical bowed-string synthesizer with ALF undertones.",
    )
    parser.add_argument("--version", action=_Version, nargs=0,
                        help="show the installed version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND",
                                parser_class=OneLineParser)
    sub.required = True
    for name in COMMANDS:
        importlib.import_module(f".cmd_{name.replace('-', '_')}", __package__).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # build-engine and build-plugin say it themselves; --quiet asks for silence
    quiet = getattr(args, "quiet", False)
    if args.command not in ("build-engine", "build-plugin") and not quiet:
        from .progress import announce_compiles

        announce_compiles()
    try:
        return int(args.func(args) or EXIT_OK)
    except UndertoneError as exc:
        print(f"undertone {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:             # output piped into head and the like: not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except KeyboardInterrupt:
        print(f"undertone {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
