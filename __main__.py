"""``python -m motion_index <command>``: every command is cli.py's, ``demo`` too (it runs demo.py
under cli's check of stdout); without cli.py only ``demo`` is available."""

import sys


def main(argv=None):
    try:
        return _main(argv)
    except KeyboardInterrupt:   # Ctrl-C before cli's own handling is in place (while importing)
        print("motion_index: error: interrupted", file=sys.stderr)
        return 130


def _main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        from . import cli
    except ImportError as e:
        if argv and argv[0] == "demo":   # demo needs nothing of cli's
            from . import demo
            return demo.main(argv[1:]) or 0
        if not isinstance(e, ModuleNotFoundError) or e.name != f"{__package__}.cli":
            raise
        print("motion_index: only the 'demo' command is available in this installation", file=sys.stderr)
        return 2
    return cli.main(argv) or 0


if __name__ == "__main__":
    sys.exit(main())
