"""``python -m dmpano``: the same as the ``dmpano`` command."""

from dmpano.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
