"""Reports: every page, table and figure comes from export rows (or the registry) only."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable


def regenerate(argv: list[str] | None, prog: str, out: str, make: Callable[..., str],
               source: str | None = None) -> int:
    """The command line of a generated document: ``[--from CSV] [--out FILE]``, written
    atomically; a bad export or an unwritable file is one line on stderr and exit 2.
    ``make`` gets the export's rows where ``source`` (the default export) is given."""
    from dio_bench import export
    from dio_bench.errors import DioError

    ap = argparse.ArgumentParser(prog=prog, description=f"regenerate {out}")
    if source is not None:
        ap.add_argument("--from", dest="source", default=source)
    ap.add_argument("--out", default=out)
    args = ap.parse_args(argv)
    try:
        text = make(export.read(Path(args.source))) if source is not None else make()
        export.atomic_write(Path(args.out), text)
    except DioError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"error: cannot write {args.out}: {err.strerror}", file=sys.stderr)
        return 2
    print(args.out)
    return 0
