"""The ``ebenv`` command.

Every subcommand takes ``--preset NAME`` or ``--config FILE.toml``, ``--seed`` and ``--json``
(machine-readable result on stdout). Bad input prints one line on stderr and exits with 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ebenv.config import NetworkConfig, load_toml, preset, preset_description, presets

__all__ = ["main", "parse_trigger"]

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad input from the user: reported as one line, exit code 2."""


def parse_trigger(text: str) -> Any:
    """Build a trigger from ``NAME[:ARGS]``: ``threshold:1.0``, ``threshold:0.5,1,2``,
    ``prob:0.3,0.5``, ``periodic:4``, ``random:0.3``, ``always``, ``never``."""
    from ebenv import triggers

    name, _, args = text.partition(":")
    name = name.strip().lower()
    try:
        values = [float(v) for v in args.split(",")] if args.strip() else []
    except ValueError:
        raise UsageError(f"--trigger {text!r}: arguments must be numbers separated by commas") from None
    makers: dict[str, Callable[[], Any]] = {
        "threshold": lambda: triggers.Threshold(values[0] if len(values) == 1 else values),
        "prob": lambda: triggers.EventProbability(values),
        "periodic": lambda: triggers.Periodic(*(int(v) for v in values)),
        "random": lambda: triggers.Random(values[0]),
        "always": triggers.Always,
        "never": triggers.Never,
    }
    if name not in makers:
        raise UsageError(f"--trigger {text!r}: unknown trigger; use one of {', '.join(makers)}")
    needs_args = name in ("threshold", "prob", "periodic", "random")
    if needs_args and not values:
        raise UsageError(f"--trigger {text!r}: {name} needs arguments, e.g. {name}:1.0")
    try:
        return makers[name]()
    except (ValueError, TypeError) as exc:
        raise UsageError(f"--trigger {text!r}: {exc}") from None


def _config(args: argparse.Namespace) -> NetworkConfig:
    if getattr(args, "config", None):
        return load_toml(args.config)
    return preset(args.preset)


def _common(parser: argparse.ArgumentParser) -> None:
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--preset", default="paper_network", help="built-in network (see `ebenv presets`)")
    group.add_argument("--config", type=Path, help="network configuration file (TOML)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the run's random generator")
    parser.add_argument("--json", action="store_true", help="print the result as JSON on stdout")


def _cmd_presets(args: argparse.Namespace) -> int:
    rows = [{"name": name, "description": preset_description(name)} for name in presets()]
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for row in rows:
            print(f"{row['name']:24s} {row['description']}")
    return 0


def _fmt(value: float, half: float) -> str:
    return f"{value:.4f} ± {half:.4f}"


def _cmd_simulate(args: argparse.Namespace) -> int:
    from ebenv.simulate import simulate

    config = _config(args)
    trigger = parse_trigger(args.trigger)
    res = simulate(config, trigger, n_networks=args.networks, n_periods=args.periods, seed=args.seed,
                   burn_in=args.burn_in, progress=not args.json and sys.stderr.isatty())
    if args.json:
        print(res.to_json())
        return 0
    ci = res.ci
    print(f"network: {args.config or args.preset}   trigger: {trigger!r}   "
          f"{args.networks} networks x {args.periods} periods, seed {args.seed}")
    print("| statistic | value ± 95% CI |")
    print("|---|---|")
    print(f"| reliability P(delta=1) | {_fmt(res.reliability, ci['reliability'])} |")
    print(f"| LQG cost per loop | {_fmt(res.lqg_cost, ci['lqg_cost'])} |")
    print(f"| event rate | {_fmt(res.event_rate, ci['event_rate'])} |")
    print(f"| mean delay (periods) | {_fmt(res.mean_delay, ci['mean_delay'])} |")
    for r, (p, h) in enumerate(zip(res.busy_prob, ci["busy_prob"]), start=1):
        print(f"| busy probability, stage {r} | {_fmt(p, h)} |")
    for m, (p, h) in enumerate(zip(res.event_prob, ci["event_prob"])):
        label = f"p_gamma,{m + 1}" if m < len(res.event_prob) - 1 else "p_gamma,f"
        if not np.isnan(p):
            print(f"| event probability {label} (m={m}) | {_fmt(p, h)} |")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ebenv",
        description="Networks of event-triggered control loops on a shared CSMA channel.",
        epilog="Example: ebenv simulate --preset paper_network --trigger threshold:1.0",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("presets", help="list the built-in networks", epilog="Example: ebenv presets --json")
    p.add_argument("--json", action="store_true", help="print the list as JSON")
    p.set_defaults(func=_cmd_presets)

    p = sub.add_parser(
        "simulate",
        help="Monte-Carlo evaluation of a trigger, with 95%% confidence intervals",
        epilog="Example: ebenv simulate --preset two_loops_no_retx --trigger threshold:2 --periods 5000",
    )
    _common(p)
    p.add_argument("--trigger", default="threshold:1.0",
                   help="threshold:D[,D..] | prob:P[,P..] | periodic:K[,PHASE] | random:P | always | never")
    p.add_argument("--networks", type=int, default=256, help="independent networks simulated together")
    p.add_argument("--periods", type=int, default=2000, help="recorded periods per network")
    p.add_argument("--burn-in", type=int, default=100, help="periods discarded first")
    p.set_defaults(func=_cmd_simulate)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (UsageError, ValueError, OSError) as exc:
        print(f"ebenv {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"ebenv {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
