"""Analyse recorded sessions (placeholder).

Placeholder written by the packaging work so that the console script resolves;
it handles ``-h/--help`` and otherwise exits 2.
"""
import argparse
import sys


def main(argv=None):
    parser = argparse.ArgumentParser(prog='uam-analyze', description=__doc__.splitlines()[0])
    parser.parse_args(sys.argv[1:] if argv is None else argv)
    print('uam-analyze' + ': not implemented yet', file=sys.stderr)
    return 2


if __name__ == '__main__':
    sys.exit(main())
