"""``python -m marl_restore.cases ieee123 --check`` (or ``--write``): the partition tool's CLI."""

from __future__ import annotations

import argparse
import sys

from ..grid.spec import spec_path
from .partition import build
from .plans import PLANS
from .render import render


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="Write or check a networked-microgrid case spec")
    parser.add_argument("case", choices=sorted(PLANS))
    parser.add_argument("--write", action="store_true", help="rewrite the bundled spec")
    parser.add_argument("--check", action="store_true", help="exit 1 if the bundled spec differs")
    parser.add_argument("--feeders-root", default=None)
    args = parser.parse_args(argv)
    text = render(build(args.case, args.feeders_root))
    path = spec_path(args.case)
    if args.write:
        path.write_text(text)
        print(f"wrote {path}")
    elif args.check:
        if not path.is_file() or path.read_text() != text:
            print(f"{path} is stale: rerun with --write", file=sys.stderr)
            return 1
        print(f"{path} is up to date")
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
