"""`geal train` subcommand (placeholder until its issue's work lands: it refuses to run)."""


def add_parser(subparsers):
    parser = subparsers.add_parser("train", help="(not yet implemented)")
    parser.set_defaults(func=run)
    return parser


def run(args) -> int:
    raise RuntimeError("this subcommand is not implemented yet")
