"""What every stage entry point shares: params loading and the one-line error exit."""

from __future__ import annotations

import sys
from collections.abc import Callable

from pipeline.errors import PipelineError


def run(main: Callable[[], None]) -> None:
    """Run a stage; a PipelineError becomes `error: <message>` on stderr and exit status 1."""
    try:
        main()
    except PipelineError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(1)
