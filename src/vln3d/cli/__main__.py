"""`python -m vln3d.cli` is the `pipeline` command too (as `python -m vln3d`)."""

import sys

from vln3d.cli import main

if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
