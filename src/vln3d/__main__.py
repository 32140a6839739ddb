"""`python -m vln3d` is the `pipeline` command."""

from vln3d.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
