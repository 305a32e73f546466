"""The ``opticap`` command line.

Only this package prints, sets up logging handlers and draws progress bars; the
library logs through ``logging`` and reports progress through callbacks. A
user error (:class:`opticap.errors.OpticapError`) is printed as one line and
the command exits with status 2, never with a traceback.
"""

from __future__ import annotations

import sys

import typer

from opticap.cli._app import app, console

# The commands register on the app as their modules are imported, in this order
# (the order of `opticap --help`).
# isort: off
from opticap.cli import takes  # noqa: F401
from opticap.cli import calibrate  # noqa: F401
from opticap.cli import detect  # noqa: F401
from opticap.cli import pipeline  # noqa: F401
from opticap.cli import outputs  # noqa: F401
from opticap.cli import reconstruct  # noqa: F401

# isort: on
from opticap.errors import OpticapError

__all__ = ["app", "main"]


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``opticap`` console script."""
    try:
        app(args=argv, standalone_mode=False)
    except OpticapError as exc:
        console.print(f"[bold red]opticap: error:[/] {exc}", highlight=False, soft_wrap=True)
        sys.exit(2)
    except KeyboardInterrupt:
        console.print("opticap: interrupted")
        sys.exit(130)
    except (typer.Exit, SystemExit) as exc:
        code = exc.exit_code if isinstance(exc, typer.Exit) else exc.code
        sys.exit(code)
    except Exception as exc:
        # Usage errors of click (vendored by recent typer as typer._click): shown, exit 2.
        if type(exc).__name__ in _USAGE_ERRORS and hasattr(exc, "show"):
            exc.show()
            sys.exit(getattr(exc, "exit_code", 2))
        raise


_USAGE_ERRORS = {"UsageError", "BadParameter", "MissingParameter", "NoSuchOption",
                 "BadOptionUsage", "BadArgumentUsage", "ClickException", "FileError"}  # fmt: skip


if __name__ == "__main__":
    main()
