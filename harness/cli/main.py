"""Command-line interface: ``balance-harness <command> ...`` (also ``python -m balance_harness``).

Every command validates its input and exits with status 2 and a one-line message naming the bad
field, its value and what is allowed; it never prints a traceback for bad input.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from pathlib import Path

from balance_harness.errors import UsageError
from balance_harness.models.inertial import InertialErrors, InertialErrorsError, check_bounds
from balance_harness.models.robot import RobotError

__all__ = ["UsageError", "build_parser", "main"]


def _errors_from_args(robot_name: str, args: argparse.Namespace) -> InertialErrors:
    """The true robot's errors: from ``--errors-file`` if given, else sampled from the bounds and seed."""
    from balance_harness.models.nominal import nominal

    nm = nominal(robot_name)
    if getattr(args, "errors_file", None):
        errors = InertialErrors.read(args.errors_file)
        errors.validate(nm.links)
        return errors
    check_bounds(args.mass_error, args.com_error)
    return InertialErrors.sample(nm.links, args.mass_error, args.com_error, args.seed)


def cmd_export_mjcf(args: argparse.Namespace) -> int:
    """Write the true robot's MJCF (and optionally the sampled errors)."""
    from balance_harness.models.mjcf import SimOptions, build_true_model
    from balance_harness.models.robot import get_robot

    robot = get_robot(args.robot)
    if args.timestep <= 0:
        raise UsageError(f"--timestep {args.timestep} is not allowed: must be > 0 [s]")
    errors = _errors_from_args(args.robot, args)
    true = build_true_model(robot, errors, SimOptions(timestep=args.timestep))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(true.xml)
    if args.errors_out:
        errors.write(args.errors_out)
    m = true.model
    print(f"wrote {out} ({m.nbody - 1} bodies, {m.nu} motors, total mass {m.body_mass.sum():.6f} kg)")
    return 0


def _add_error_args(p: argparse.ArgumentParser, required_seed: bool = False) -> None:
    p.add_argument("--mass-error", type=float, default=0.0, help="max mass error [%%] (uniform, per link)")
    p.add_argument("--com-error", type=float, default=0.0, help="max CoM error per axis [mm] (uniform)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sampled errors")
    p.add_argument("--errors-file", help="JSON errors file (overrides sampling)")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every sub-command."""
    parser = argparse.ArgumentParser(
        prog="balance-harness",
        description="Evaluate balance controllers under inertial-parameter errors (Giftsun et al. 2017).",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("export-mjcf", help="write the true robot's MJCF with sampled inertial errors")
    p.add_argument("--robot", default="talos")
    _add_error_args(p)
    p.add_argument("--timestep", type=float, default=0.001, help="simulation step [s]")
    p.add_argument("--out", required=True, help="output .xml file")
    p.add_argument("--errors-out", help="also write the errors as JSON")
    p.set_defaults(func=cmd_export_mjcf)

    for module in COMMAND_MODULES:
        importlib.import_module(module).register(sub)
    return parser


# Each module registers its own sub-commands with ``register(subparsers)``.
COMMAND_MODULES = (
    "balance_harness.cli.commands",
    "balance_harness.batches.batch",
    "balance_harness.pictures.replay",
    "balance_harness.pictures.foxglove",
    "balance_harness.measure.bench",
    "balance_harness.analysis.compare",
    "balance_harness.measure.gate",
)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``balance-harness`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        rc = int(args.func(args))
    except (UsageError, InertialErrorsError, RobotError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except _user_errors() as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return rc


def _user_errors() -> tuple[type[BaseException], ...]:
    """Typed errors from other modules that are the user's input, not a bug."""
    from balance_harness.controllers.base import ControllerError
    from balance_harness.controllers.params import ParamsError

    errs: list[type[BaseException]] = [ControllerError, ParamsError]
    try:
        from balance_harness.trial.scenario import ScenarioError

        errs.append(ScenarioError)
    except ImportError:
        pass
    try:
        from balance_harness.logs.mcap_log import LogError

        errs.append(LogError)
    except ImportError:
        pass
    return tuple(errs) or (UsageError,)


if __name__ == "__main__":
    sys.exit(main())
