"""``balance-harness run``: one trial from a scenario file (or from a trial's MCAP log)."""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path
from typing import Any

from harness.errors import UsageError
from models.inertial import InertialErrors, check_bounds

#: the controllers ``run`` knows
CONTROLLERS = ("classic", "robust", "robust_plus")


def _format_line(r: dict[str, Any]) -> str:
    def f(x: Any, nd: int = 3) -> str:
        return "—" if x is None else (f"{x:.{nd}f}" if isinstance(x, float) else str(x))

    parts = [
        f"{r['controller']:>7}",
        f"seed={r['seed']}",
        f"mass±{r['mass_error_pct']:g}%",
        f"com±{r['com_error_mm']:g}mm",
        f"fell={r['fell']}"
        + (f" at {f(r['fall_time_s'])} s ({r.get('fall_reason', '')})" if r["fell"] else ""),
        f"task_time={f(r['task_time_s'])} s",
        f"task_error={f(r['task_error_mm'], 1)} mm",
        f"cp_violation(real/est)={f(r['max_cp_violation_real_mm'], 2)}/"
        f"{f(r['max_cp_violation_est_mm'], 2)} mm",
        f"qp_fallbacks={r['qp_relaxed']}+{r['qp_failures']}",
        f"steps={r['steps']}",
        f"wall={f(r['wall_time_s'], 2)} s",
    ]
    return "  ".join(parts)


def cmd_run(args: argparse.Namespace) -> int:
    """Run one trial and print its result line (or JSON)."""
    from harness import scenario as sc_mod
    from harness.loop import run_trial
    from harness.trial import TrialSpec
    from models.mjcf import load_true_model
    from models.nominal import nominal

    true_model = None
    if args.from_log:
        from harness.mcap_log import read_trial

        log = read_trial(Path(args.from_log))
        meta = log.metadata.get("trial", {})
        if not meta:
            raise UsageError(f"{args.from_log}: no 'trial' metadata; not a balance-harness trial log")
        scenario = sc_mod.loads(meta["scenario"], args.set or [])
        controller = args.controller or meta["controller"]
        mass, com = float(meta["mass_error_pct"]), float(meta["com_error_mm"])
        seed = int(meta["seed"])
        errors = InertialErrors.from_dict(json.loads(meta["errors"]), source=f"{args.from_log}:errors")
        xml = log.attachments.get("true_robot.xml")
        if xml is None:
            raise UsageError(f"{args.from_log}: no true_robot.xml attachment")
        true_model = load_true_model(xml.decode(), errors)
        cell, trial = int(meta.get("cell", -1)), int(meta.get("trial", -1))
    else:
        if not args.scenario:
            raise UsageError("run needs SCENARIO.toml (or --from-log TRIAL.mcap)")
        scenario = sc_mod.load(args.scenario, args.set or [])
        controller = args.controller or "classic"
        mass, com, seed = args.mass_error, args.com_error, args.seed
        check_bounds(mass, com)
        errors = None
        cell = trial = -1
        if args.errors_file:
            nom = nominal(scenario.robot)
            errors = InertialErrors.read(args.errors_file)
            errors.validate(nom.links)
            em, ec = errors.max_abs()
            if em > mass + 1e-9 or ec > com + 1e-9:
                warnings.warn(
                    f"errors file exceeds the assumed bounds (mass {em:.2f} % > {mass:g} % or CoM "
                    f"{ec:.2f} mm > {com:g} mm): the robust controller's polytope is mis-specified",
                    stacklevel=1,
                )
    if controller not in CONTROLLERS:
        raise UsageError(f"--controller {controller!r}: allowed {', '.join(map(repr, CONTROLLERS))}")
    log_path = None
    if args.out and not args.no_log:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        log_path = out / f"{controller}-{seed}.mcap"
    spec = TrialSpec(
        scenario, controller, mass, com, seed=seed, errors=errors, cell=cell, trial=trial, log_path=log_path
    )
    result = run_trial(spec, true_model=true_model)
    if args.out:
        (Path(args.out) / f"{controller}-{seed}.json").write_text(json.dumps(result, indent=1) + "\n")
    if args.json:
        print(json.dumps(result))
    else:
        print(_format_line(result))
        if log_path is not None:
            print(f"log: {log_path}  (replay: balance-harness replay {log_path})", file=sys.stderr)
    return 0


def cmd_plot_cp(args: argparse.Namespace) -> int:
    """Draw one trial's real and estimated capture points over the support polygon."""
    from harness.mcap_log import read_trial
    from harness.report import plot_capture_points

    log = read_trial(Path(args.log))
    out = Path(args.out) if args.out else Path(args.log).with_suffix(".cp.png")
    plot_capture_points(log, out)
    print(f"wrote {out}" + (" (log truncated)" if log.truncated else ""))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Register ``run`` and ``plot-cp``."""
    p = sub.add_parser("plot-cp", help="plot a trial's real and estimated capture points over the polygon")
    p.add_argument("log", help="trial .mcap log")
    p.add_argument("--out", help="output PNG (default: beside the log)")
    p.set_defaults(func=cmd_plot_cp)

    p = sub.add_parser("run", help="run one trial and print its result line")
    p.add_argument("scenario", nargs="?", help="scenario TOML file")
    p.add_argument("--controller", choices=CONTROLLERS, default=None, help="default: classic")
    p.add_argument(
        "--mass-error", type=float, default=0.0, help="mass error bound [%%]: sampling and robust bound"
    )
    p.add_argument(
        "--com-error", type=float, default=0.0, help="CoM error bound [mm]: sampling and robust bound"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the sampled errors")
    p.add_argument(
        "--errors-file", help="true robot's errors (JSON); the bounds still set the robust polytope"
    )
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario field")
    p.add_argument("--out", help="directory for the result JSON and the trial's MCAP log")
    p.add_argument("--no-log", action="store_true", help="with --out: do not write the MCAP log")
    p.add_argument("--from-log", help="re-run exactly the trial recorded in this MCAP log")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_run)
