"""What the command-line front ends share (``play.py``, ``python -m balance.sim2sim``, ``balance.sweep``,
``balance.bench``, ``balance.curves``, ``balance.physics_study``, ``balance.mjcf``): the ``main()`` wrapper that prints
``--help`` (the usage line and every ``key=value`` option of the front end's dataclass, from
:func:`balance.config.help_text`) and turns bad input into one ``error: ...`` line and exit code 2. The options
themselves are parsed by :func:`balance.config.parse_options`. Nothing here imports more than
:mod:`balance.config`, so that a front end of any layer can use it."""

from __future__ import annotations

import sys
import warnings
from typing import Callable

from .config import UsageError  # the one error type for bad input (config's checks raise its ConfigError)


def quiet() -> None:
    """Silence Warp's per-module load lines and Newton's joint-order notice (front ends only)."""
    import warp as wp

    if hasattr(wp, "LOG_WARNING"):
        wp.config.log_level = wp.LOG_WARNING  # warp >= 1.19 (config.quiet is gone)
    wp.config.quiet = True
    warnings.filterwarnings("ignore", message="Joint order is not in depth-first")


def main(argv: list[str] | None, usage: str, options: type, body: Callable[[list[str]], object]) -> int:
    """Run ``body(argv)``; ``-h``/``--help`` prints ``usage`` and the options of the dataclass ``options``, each with
    its default and description. Returns the exit code: 0, or 2 with ``error: <message>`` on stderr for a
    :class:`UsageError` (a :class:`balance.config.ConfigError` is one)."""
    from .config import help_text

    argv = sys.argv[1:] if argv is None else list(argv)
    if any(a in ("-h", "--help") for a in argv):
        print(usage)
        print("\noptions (key=value, shown with the default):")
        print(help_text(options))
        return 0
    try:
        body(argv)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0
