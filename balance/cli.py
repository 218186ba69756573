"""What the command-line front ends share (``play.py``, ``python -m balance.sim2sim``, ``train.py``): the one
error type for bad input, ``key=value`` options checked against a dataclass, and the ``main()`` wrapper that turns
bad input into one ``error: ...`` line and exit code 2."""

from __future__ import annotations

import sys
from dataclasses import MISSING, fields
from typing import Callable

from .runs import UsageError


def split_options(args: list[str], options: type) -> list[tuple[str, str]]:
    """``key=value`` strings -> ``(key, value)`` pairs, every key a field of the dataclass ``options``."""
    allowed = [f.name for f in fields(options)]
    out = []
    for a in args:
        if "=" not in a:
            raise UsageError(f"unknown argument {a!r}: options are key=value; allowed keys: {', '.join(allowed)}")
        key, value = a.split("=", 1)
        key = key.lstrip("+")
        if key.split(".", 1)[0] not in allowed:  # a dotted key sets an entry of a dict option (scene.x=...)
            raise UsageError(f"unknown option {key!r}; allowed: {', '.join(allowed)}")
        out.append((key, value))
    return out


def _describe(f) -> str:
    """``name=default`` for --help; a dict option (``default_factory=dict``) reads ``name.<key>=<value>``."""
    if f.default is not MISSING:
        return f"{f.name}={f.default}"
    if f.default_factory is dict:
        return f"{f.name}.<key>=<value>"
    return f"{f.name}={f.default_factory()}" if f.default_factory is not MISSING else f.name


def main(argv: list[str] | None, usage: str, options: type, body: Callable[[list[str]], object]) -> int:
    """Run ``body(argv)``; ``-h``/``--help`` prints ``usage`` and the options with their defaults. Returns the exit
    code: 0, or 2 with ``error: <message>`` on stderr for a :class:`UsageError` or a
    :class:`balance.config.ConfigError`."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in ("-h", "--help"):
        print(usage)
        print("options (defaults): " + ", ".join(_describe(f) for f in fields(options)))
        return 0
    from .config import ConfigError

    try:
        body(argv)
    except (UsageError, ConfigError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0
