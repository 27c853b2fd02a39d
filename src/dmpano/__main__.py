"""``python -m dmpano``: the same as the ``dmpano`` command."""

from dmpano.cli import entry

if __name__ == "__main__":
    entry()
