"""`wolf` entry point.

Each subcommand lives in the package that owns it and exposes
`register(subparsers) -> None`; the parser for a subcommand is built with argparse only,
and its handler imports heavy modules (mujoco, torch) when it runs. User mistakes
(WolfError, ModelError, missing files) print one line on stderr and exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys

# Subcommand modules, in the order `wolf --help` lists them.
SUBCOMMAND_MODULES: tuple[str, ...] = (
    "wolf_sim.cli.scene",
    "wolf_sim.cli.explore",
    "wolf_sim.cli.benchmark",
    "wolf_sim.cli.dataset",
    "wolf_model.cli.train",
    "wolf_sim.cli.eval_prediction",
    "wolf_model.cli.export",
    "hardware.cli.sitl",
    "hardware.cli.fly",
)


class WolfArgumentParser(argparse.ArgumentParser):
    """argparse with its usage errors on one line (subcommand parsers inherit the class)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        text = " ".join(message.split())
        # "argument --vmax: must be > 0, got '0'" -> "--vmax must be > 0, got '0'"
        text = re.sub(r"^argument ([^:]+): (?=must |expected |invalid )", r"\1 ", text)
        text = re.sub(r"^argument ([^:]+): ", r"\1: ", text)
        self.exit(2, f"{self.prog}: error: {text} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = WolfArgumentParser(
        prog="wolf",
        description="WOLF: world-model guided LiDAR exploration for quadrotors.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name is not None and name.startswith(exc.name):
                continue  # subcommand not built yet in this checkout
            raise
        module.register(sub)
    return parser


def _user_error_types() -> tuple[type[BaseException], ...]:
    types: list[type[BaseException]] = [
        FileNotFoundError,
        IsADirectoryError,
        NotADirectoryError,
        FileExistsError,
        PermissionError,
    ]
    from wolf_planner.errors import WolfError

    types.append(WolfError)
    try:
        from wolf_model.errors import ModelError

        types.append(ModelError)
    except ModuleNotFoundError:
        pass
    return tuple(types)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    for token in argv:
        # argparse turns `--opt=--` into an empty list without calling the option's type
        if token.startswith("-") and token.endswith("=--"):
            print(f"wolf: error: {token}: '--' is not a value (see `wolf --help`)", file=sys.stderr)
            return 2
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # a usage error (2, one line printed) or --help (0)
        return exc.code if isinstance(exc.code, int) else 2
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 0 if args.command is None else 2
    try:
        result = args.func(args)
    except KeyboardInterrupt:
        print("wolf: interrupted", file=sys.stderr)
        return 130
    except _user_error_types() as exc:
        text = " ".join(str(exc).split()) or type(exc).__name__
        print(f"wolf {args.command}: error: {text}", file=sys.stderr)
        return 2
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
