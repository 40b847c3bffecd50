"""The one ``geal`` command. Each subcommand lives in ``geal/commands/<module>.py`` and defines
``add_parser(subparsers)``, which registers its parser with ``set_defaults(func=run)``, and
``run(args) -> int``. Heavy imports stay inside ``run`` so that ``geal --help`` is instant."""
import argparse
import importlib
import sys

# subcommand name -> module under geal.commands
COMMANDS = {
    "quickstart": "quickstart",
    "train": "train",
    "eval": "evaluate",
    "predict": "predict",
    "corrupt": "corrupt",
    "render": "render",
    "data": "data",
    "bench": "bench",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="geal", description="GEAL 3D affordance learning on the CPU.")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module_name in COMMANDS.values():
        importlib.import_module(f"geal.commands.{module_name}").add_parser(subparsers)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, KeyError, RuntimeError) as error:
        # Errors raised on purpose by geal carry a message meant for the user: print it, no traceback.
        if getattr(args, "debug", False):
            raise
        print(f"geal {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
