"""The `dem` command line: `dem run CONFIG.toml --out DIR` runs a silo discharge (or, for a config with a
[heap] table, the angle-of-repose test of `dem.heap`), `dem check CONFIG.toml` validates a config and prints
it resolved.

Exit codes: 0 success, 1 a run that ended with status "failed" (the reason is printed), 2 bad input
(a config error, a missing or unreadable file, an output folder it cannot write, bad arguments), reported
as one `dem: error: ...` line, always before any compute, 130 interrupted (Ctrl-C or SIGTERM: one line;
a checkpoint is kept for the rerun to resume from).

The result (the rate, the output folder, the resolved config) goes to stdout; notes go through
:mod:`logging` (logger ``dem``) to stderr: ``dem run -q`` shows only warnings and errors and no progress
bar, ``-v`` also describes the config it runs (at DEBUG).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
import tomllib
import typing
from collections.abc import Sequence
from pathlib import Path

from dem import __version__
from dem.atomic import WriteError
from dem.config import (
    ConfigError,
    HeapConfig,
    SiloConfig,
    check_threads,
    config_to_dict,
    config_to_toml,
    fill_z_range_m,
    heap_fill_z_range_m,
    hopper_height_m,
    load_config,
    particle_count,
    with_overrides,
)

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
LOGGER = logging.getLogger("dem")
LEVELS = {-1: logging.WARNING, 0: logging.INFO, 1: logging.DEBUG}  # -q, default, -v


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `dem` console script; returns the exit code."""
    args = _parser().parse_args(argv)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    LOGGER.handlers = [handler]
    LOGGER.setLevel(LEVELS[getattr(args, "verbosity", 0)])
    try:
        return args.command(args)
    except ConfigError as exc:
        return _bad_input(str(exc))
    except tomllib.TOMLDecodeError as exc:
        return _bad_input(f"{args.config}: invalid TOML: {exc}")
    except WriteError as exc:  # an output that could not be written (full disk, I/O error): nothing left half-written
        return _bad_input(str(exc))
    except OSError as exc:  # FileNotFoundError, IsADirectoryError, PermissionError, ...
        return _bad_input(f"{exc.filename}: {exc.strerror}" if exc.filename else str(exc))


class _Parser(argparse.ArgumentParser):
    """argparse with this command's error form: one `dem: error: ...` line, exit code 2 (no usage block)."""

    def error(self, message: str) -> typing.NoReturn:
        # "argument --threads: ..." -> "--threads: ..."; the hint stands in for the usage block
        raise SystemExit(_bad_input(f"{message.removeprefix('argument ')} (see {self.prog} --help)"))


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="dem", description="Numba DEM of a silo discharge.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    commands = parser.add_subparsers(title="commands", required=True, metavar="COMMAND")

    run = commands.add_parser("run", help="settle a fill, open the outlet, measure the discharge rate")
    run.add_argument("config", type=Path, metavar="CONFIG.toml")
    run.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder (created)")
    run.add_argument("--threads", type=int, metavar="N", help="Numba threads, at most the cores (default: all)")
    run.add_argument("--seed", type=_int_at_least(0), metavar="S", help="overrides run.seed")
    run.add_argument(
        "--vtk-every",
        type=_int_at_least(1),
        metavar="N",
        help="write VTK particle files every N steps (default: none)",
    )
    run.add_argument(
        "--checkpoint-every",
        type=_positive_seconds,
        metavar="S",
        help="save the run's state to DIR/checkpoint.npz every S seconds of simulated time; rerunning the "
        "same command resumes from it (for long runs; an interrupted run keeps it)",
    )
    run.add_argument(
        "--resume-across-versions",
        action="store_true",
        help="continue a checkpoint written at another thread count or DEM version (same config and seed); "
        "summary.json records the earlier segments, and the run is no longer bit-reproducible from scratch",
    )
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    loud = run.add_mutually_exclusive_group()
    loud.add_argument("-q", "--quiet", dest="verbosity", action="store_const", const=-1, default=0,
                      help="only warnings and errors besides the result; no progress bar")
    loud.add_argument("-v", "--verbose", dest="verbosity", action="store_const", const=1,
                      help="also what it runs (as `dem check` describes it)")
    run.set_defaults(command=_cmd_run)

    check = commands.add_parser("check", help="validate a config and print it with every default filled in")
    check.add_argument("config", type=Path, metavar="CONFIG.toml")
    check.add_argument("--json", action="store_true", help="print JSON instead of TOML")
    check.set_defaults(command=_cmd_check)
    return parser


def _cmd_run(args: argparse.Namespace) -> int:
    # every input is checked before the solver is loaded: options, config, output folder
    check_threads(args.threads, "--threads")
    cfg = load_config(args.config)
    if args.seed is not None:
        cfg = with_overrides(cfg, {"run.seed": args.seed})
    LOGGER.debug(_describe(cfg))
    from dem.output import ensure_writable_dir

    try:
        ensure_writable_dir(args.out)
    except OSError as exc:
        return _bad_input(f"--out {exc.filename}: cannot write the outputs there ({exc.strerror})")
    from dem.checkpoint import FILE_NAME
    from dem.silo import run_silo  # imported here: it compiles the Numba kernels

    checkpoint = None
    if args.checkpoint_every is not None:
        checkpoint = args.out / FILE_NAME
        if checkpoint.exists():
            LOGGER.info(f"resuming from {checkpoint}")
    run = run_silo
    if isinstance(cfg, HeapConfig):  # a [heap] table: the lifted-cylinder test
        from dem.heap import run_heap as run
    before = signal.signal(signal.SIGTERM, signal.default_int_handler)  # SIGTERM stops a run as Ctrl-C does
    try:
        result = run(
            cfg,
            out_dir=args.out,
            threads=args.threads,
            seed=cfg.run.seed,
            vtk_every=args.vtk_every,
            progress=not (args.no_progress or args.verbosity < 0),
            checkpoint=checkpoint,
            checkpoint_every_s=args.checkpoint_every or 0.01,
            resume_across_versions=args.resume_across_versions,
        )
    except KeyboardInterrupt:
        if checkpoint is None:
            kept = " (no checkpoint: with --checkpoint-every S a rerun resumes)"
        elif checkpoint.exists():
            kept = f"; {checkpoint} is kept: rerun the same command to resume from it"
        else:
            kept = " before the first checkpoint"
        print(f"dem: interrupted{kept}", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        signal.signal(signal.SIGTERM, before)
    if result.status != "ok":
        print(f"dem: run failed: {result.reason} (see {args.out / 'summary.json'})", file=sys.stderr)
        return EXIT_FAILED
    summary = result.summary
    if isinstance(cfg, HeapConfig):
        print(f"angle = {summary['angle_deg']:.2f} ± {summary['angle_stderr_deg']:.2g} deg")
    else:
        print(f"rate = {summary['rate_kg_s']:.4g} ± {summary['rate_stderr_kg_s']:.2g} kg/s")
    print(f"outputs in {args.out}")
    return EXIT_OK


def _cmd_check(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    if args.json:
        print(json.dumps(config_to_dict(cfg), indent=2))
    else:
        print(_describe(cfg))
        print(config_to_toml(cfg), end="")
    return EXIT_OK


def _describe(cfg: SiloConfig | HeapConfig) -> str:
    """TOML comment lines with the quantities the config implies."""
    if isinstance(cfg, HeapConfig):
        z_min, z_max = heap_fill_z_range_m(cfg)
        return (f"# config OK: heap test, {particle_count(cfg)} particles, fill region z = {z_min:.4g} .. "
                f"{z_max:.4g} m in the cylinder\n")
    z_min, z_max = fill_z_range_m(cfg)
    return (
        f"# config OK: {particle_count(cfg)} particles, hopper height {hopper_height_m(cfg.geometry):.4g} m, "
        f"fill region z = {z_min:.4g} .. {z_max:.4g} m\n"
    )


def _bad_input(message: str) -> int:
    print("dem: error: " + " ".join(message.split()), file=sys.stderr)
    return EXIT_BAD_INPUT


def _positive_seconds(text: str) -> float:
    """An argparse type: a finite number of seconds > 0."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds > 0, got {text!r}")
    return value


def _int_at_least(minimum: int):
    """An argparse type: an integer >= `minimum`."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = minimum - 1
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}, got {text!r}")
        return value

    return parse


if __name__ == "__main__":
    raise SystemExit(main())
