"""The ``batbench`` command line (DESIGN.md, contract): thin wrappers over the library.

Each subcommand is one :class:`Command` in the :data:`COMMANDS` table: a function that adds its
arguments to an ``argparse`` sub-parser and a function that runs it and returns the exit code.
To add a subcommand (``demo``, ``track``, ``info`` ...) write those two functions and add one
``Command(...)`` line to the table; :func:`main` builds the parser from it. Heavy imports live
inside the run functions so ``batbench --help`` stays instant.

Errors that batbench raises on purpose (:class:`batbench.errors.BatbenchError`) are printed as
``batbench <command>: error: <message>`` with exit code 2, without a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["Command", "COMMANDS", "build_parser", "main"]


@dataclass(frozen=True)
class Command:
    """One subcommand: its name, one-line help, argument set-up and runner.

    Attributes
    ----------
    name : str
    help : str
    add_arguments : callable
        ``add_arguments(parser: argparse.ArgumentParser) -> None``.
    run : callable
        ``run(args: argparse.Namespace) -> int`` (the exit code).
    description : str
        Longer text shown by ``batbench <name> --help`` (default: ``help``).
    """

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]
    description: str = ""


# ------------------------------------------------------------------------------ simulate
def _simulate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, metavar="DIR", help="sequence folder to create")
    p.add_argument("--frames", type=int, default=240, metavar="N", help="frames (default 240)")
    p.add_argument("--cameras", type=int, default=4, metavar="K", help="cameras (default 4)")
    p.add_argument("--seed", type=int, default=7, metavar="S", help="random seed (default 7)")
    p.add_argument("--size", type=int, nargs=2, default=(1024, 1024), metavar=("W", "H"),
                   help="image width and height, px (default 1024 1024)")
    p.add_argument("--fps", type=float, default=1000.0, metavar="F",
                   help="frame rate (default 1000)")
    p.add_argument("--frequency", type=float, default=10.0, metavar="HZ",
                   help="wingbeat frequency before variation (default 10 Hz)")
    p.add_argument("--speed", type=float, default=3.0, metavar="M_PER_S",
                   help="flight speed before variation (default 3 m/s)")
    p.add_argument("--manoeuvre", action="append", default=[],
                   choices=("roll", "turn", "pitch_up"),
                   help="add a manoeuvre (repeat for several)")
    p.add_argument("--distortion", action="store_true", help="mild lens distortion")
    p.add_argument("--video", choices=("png", "mkv"), default="png",
                   help="frames as PNG folders (default: fast random access) or lossless "
                        "FFV1 .mkv videos (smaller)")
    p.add_argument("--no-vary", action="store_true",
                   help="use the flight parameters as given (no seed-driven variation)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _simulate(args: argparse.Namespace) -> int:
    import time
    from dataclasses import replace

    from batbench.sim import FlightConfig, SimulationConfig, simulate

    flight = replace(FlightConfig(), fps=args.fps, frequency=args.frequency, speed=args.speed,
                     manoeuvres=tuple(dict.fromkeys(args.manoeuvre)))
    config = SimulationConfig(n_frames=args.frames, n_camera=args.cameras,
                              size=tuple(args.size), seed=args.seed,
                              distortion=args.distortion, flight=flight, video=args.video,
                              vary=not args.no_vary)
    start = time.perf_counter()
    out = simulate(args.out, config, overwrite=args.overwrite, progress=not args.quiet)
    elapsed = time.perf_counter() - start
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    print(f"wrote {out} ({args.frames} frames x {args.cameras} cameras, "
          f"{size / 1e6:.1f} MB) in {elapsed:.1f} s")
    return 0


# ------------------------------------------------------------------------------ the table
COMMANDS: tuple[Command, ...] = (
    Command("simulate", "simulate a flight and write a sequence folder",
            _simulate_arguments, _simulate,
            description="Simulate a bat flight (bat52, flapping forward flight), render it in "
                        "a camera rig and write a sequence folder: sequence.toml, "
                        "calibration.toml, lossless frames (PNG folders or FFV1 videos), "
                        "truth.nc and observations.nc."),
)


def build_parser(commands=COMMANDS) -> argparse.ArgumentParser:
    """The ``batbench`` argument parser with one sub-parser per :class:`Command`."""
    from batbench import __version__

    parser = argparse.ArgumentParser(
        prog="batbench",
        description="3D articulated flight kinematics of bats from synchronised cameras.")
    parser.add_argument("--version", action="version", version=f"batbench {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for cmd in commands:
        p = sub.add_parser(cmd.name, help=cmd.help, description=cmd.description or cmd.help)
        cmd.add_arguments(p)
        p.set_defaults(_command=cmd)
    return parser


def main(argv=None) -> int:
    """Entry point of the ``batbench`` console script; returns the exit code."""
    from batbench.errors import BatbenchError

    parser = build_parser()
    args = parser.parse_args(argv)
    cmd: Command = args._command
    try:
        return int(cmd.run(args) or 0)
    except BatbenchError as exc:
        print(f"batbench {cmd.name}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"batbench {cmd.name}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
