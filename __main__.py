"""``python -m motion_index <command>``: ``demo`` runs demo.py; every other command is cli.py's."""

import sys


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "demo":
        from . import demo
        return demo.main(argv[1:]) or 0
    try:
        from . import cli
    except ModuleNotFoundError as e:
        if e.name != f"{__package__}.cli":
            raise
        print("motion_index: only the 'demo' command is available in this installation", file=sys.stderr)
        return 2
    return cli.main(argv) or 0


if __name__ == "__main__":
    sys.exit(main())
