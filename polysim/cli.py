"""The ``polysim`` command: a thin layer over the Python API.

Each subcommand lives in ``polysim/commands/<name>.py`` and defines ``register(subparsers)``,
which adds its parser and sets ``func`` (taking the parsed args, returning an exit code).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from importlib import import_module

from polysim import __version__
from polysim.errors import PolysimError
from polysim.util.atomic import PENDING

#: Exit status of an unexpected exception (EX_SOFTWARE): a crash is never a failed check (1).
INTERNAL_ERROR = 70

# Subcommands, in the order --help lists them.
COMMANDS: list[str] = ["reconstruct", "demo", "export", "check", "robot", "batch"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="polysim",
        description="Reconstruct a solid from a point cloud as a union of convex polytopes "
        "and export physics collision assets (MJCF, URDF, glTF).",
    )
    parser.add_argument("--version", action="version", version=f"polysim {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        import_module(f"polysim.commands.{name}").register(sub)
    return parser


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that every pending atomic write removes its temp file."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C, as a subclass of KeyboardInterrupt. With the bare class, ``python -m polysim`` caught it
    and printed our line, yet CPython still re-raised SIGINT at exit (code -2, not 130) in about 1 run
    of 3; its "unhandled KeyboardInterrupt" test compares the exact type, so a subclass is immune."""


def _on_sigterm(signum, frame):  # pragma: no cover - exercised through a subprocess in the tests
    PENDING.append(Terminated())
    raise PENDING[-1]


def _on_sigint(signum, frame):  # pragma: no cover - exercised through a subprocess in the tests
    PENDING.append(Interrupted())  # kept: a library that swallows the exception cannot lose the signal
    raise PENDING[-1]


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    previous = {sig: signal.signal(sig, handler)
                for sig, handler in ((signal.SIGTERM, _on_sigterm), (signal.SIGINT, _on_sigint))}
    PENDING.clear()
    try:
        code = int(args.func(args) or 0)
        if PENDING:  # a signal whose exception something swallowed still ends the run
            raise PENDING[0]
        return code
    except PolysimError as exc:
        print(f"polysim: error: {exc.cli}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("polysim: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print("polysim: terminated", file=sys.stderr)
        return 143
    except BrokenPipeError:  # `polysim ... | head`: the reader left; say nothing more
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except Exception as exc:  # a bug: never exit 1 (a failed check) or 2 (bad input) for it
        print(f"polysim: internal error: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
              " (a bug; please report it)", file=sys.stderr)
        return INTERNAL_ERROR
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        PENDING.clear()  # this run's signals end with it (the API in the same process is not affected)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
