"""Console scripts. Each ``main_*`` only parses arguments and calls the ``renderer`` API.

Exit codes, the same for every command: 0 success, 1 failure (bad input, failed job,
interrupted), 2 usage error. Failures print one line on stderr, never a traceback
(set RENDERER_DEBUG=1 to see one).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence

from renderer.errors import RendererError, UsageError


def _run(prog: str, body: Callable[[], int | None]) -> int:
    try:
        return int(body() or 0)
    except UsageError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except RendererError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - last resort: one line, not a traceback
        if os.environ.get("RENDERER_DEBUG"):
            raise
        print(f"{prog}: internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1


def main_render(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="render-turntable")
    args = parser.parse_args(argv)
    raise SystemExit(_run(parser.prog, lambda: 0))


def main_score(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="score-clips")
    args = parser.parse_args(argv)
    raise SystemExit(_run(parser.prog, lambda: 0))


def main_distort(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="distort-mesh")
    args = parser.parse_args(argv)
    raise SystemExit(_run(parser.prog, lambda: 0))


def main_study(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="run-study")
    args = parser.parse_args(argv)
    raise SystemExit(_run(parser.prog, lambda: 0))
