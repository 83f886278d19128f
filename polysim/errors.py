"""The one error type polysim lets escape (a clear, one-line message for bad input), and the one
helper that makes text from a file or a path safe to print on a terminal."""

from __future__ import annotations

import math
import numbers
import re
import traceback

# C0/C1 controls, DEL, and the Unicode line/paragraph separators and bidi overrides: a file or path
# holding them could retitle or clear the terminal, hide text, or split a one-line message.
_UNPRINTABLE = re.compile("[\x00-\x1f\x7f-\x9f\u2028\u2029\u200e\u200f\u202a-\u202e\u2066-\u2069\ud800-\udfff]")


def _escape(match: re.Match) -> str:
    code = ord(match.group())
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"


def printable(text: object) -> str:
    """``text`` with every control character shown as an escape (``\\x1b``, ``\\n``, ``\\u202e``), so
    printing it can neither drive the terminal nor break a line. Multi-line reports apply it per line."""
    return _UNPRINTABLE.sub(_escape, str(text))


def describe(exc: BaseException) -> str:
    """What a third-party reader's exception says, on one line (``AssertionError: ...``); where it
    failed when it says nothing (trimesh's bare asserts), so the message names a problem."""
    text = " ".join(str(exc).split())[:200]
    if not text and exc.__traceback__ is not None:
        frame = traceback.extract_tb(exc.__traceback__)[-1]
        text = f"a check failed in {frame.name} ({frame.filename.rsplit('/', 1)[-1]}, line {frame.lineno})"
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


class PolysimError(Exception):
    """Bad input or an impossible request. The message is one line and names the file and problem.

    The CLI prints ``polysim: error: <message>`` and exits with status 2; any other exception
    escaping polysim is a bug. The message is passed through ``printable`` here, so a file name or a
    name read from a file can never add a line or a terminal escape to it. ``cli`` is the wording
    the command line prints when it differs (it names options, not parameters).
    """

    def __init__(self, message: object = "", cli: object = None) -> None:
        super().__init__(printable(message))
        #: the same message in the command line's words (``--overwrite`` for ``overwrite=True``)
        self.cli = printable(cli) if cli is not None else str(self)


def require_number(value: object, name: str, low: float, low_ok: bool = True, integer: bool = False) -> None:
    """Refuse ``value`` unless it is a finite real number (an integer when ``integer``) ≥ ``low``
    (> ``low`` when not ``low_ok``); the message names ``name``, and ``--name`` on the command line."""
    kind = numbers.Integral if integer else numbers.Real
    ok = isinstance(value, kind) and not isinstance(value, bool)
    ok = ok and (isinstance(value, numbers.Integral) or math.isfinite(value))  # huge ints are finite
    ok = ok and (value >= low if low_ok else value > low)
    if not ok:
        what = f"{'an integer' if integer else 'a finite number'} {'≥' if low_ok else '>'} {low:g}"
        raise PolysimError(f"{name} must be {what}, got {value!r}",
                           cli=f"--{name.replace('_', '-')}: must be {what}, got {value!r}")
