"""The ``ebenv`` command.

Subcommands: ``presets``, ``analyze``, ``simulate``, ``sweep``, ``reproduce``, ``train``,
``evaluate``, ``compare``, ``bench`` and ``demo`` (the built-in tour). Most take
``--preset NAME`` or ``--config FILE.toml``, ``--seed``, ``--out DIR`` and ``--json``
(machine-readable result on stdout). Bad input prints one line on stderr and exits with 2.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from ebenv.config import NetworkConfig, load_toml, preset, preset_description, presets
from ebenv.outputs import dumps_json, result_set, writable_dir, writable_file, write_json
from ebenv.plots import threshold_panels

__all__ = ["main", "parse_deltas", "parse_trigger"]

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
DEFAULT_PRESET = "paper_network"
MAX_SWEEP_POINTS = 10_000


class UsageError(Exception):
    """Bad input from the user: reported as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr and exit code 2."""

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {message} (see --help)", file=sys.stderr)
        sys.exit(EXIT_USAGE)


# --------------------------------------------------------------------------- parsing helpers


def parse_trigger(text: str) -> Any:
    """Build a trigger from ``NAME[:ARGS]``: ``threshold:1.0``, ``threshold:0.5,1,2``,
    ``prob:0.3,0.5``, ``periodic:4``, ``periodic:4,0,stagger``, ``random:0.3``, ``always``, ``never``.

    Raises:
        UsageError: an unknown name, a wrong number of arguments, or a value that is not a
            number (or not an integer where one is needed); the message names ``--trigger``.
    """
    from ebenv import triggers

    name, _, args = text.partition(":")
    name = name.strip().lower()
    parts = [a.strip() for a in args.split(",")] if args.strip() else []
    stagger = name == "periodic" and "stagger" in parts
    parts = [a for a in parts if not (stagger and a == "stagger")]

    def fail(why: str) -> NoReturn:
        raise UsageError(f"--trigger {text!r}: {why}")

    arity = {"threshold": (1, None), "prob": (1, None), "periodic": (1, 2), "random": (1, 1), "always": (0, 0)}
    arity["never"] = (0, 0)
    if name not in arity:
        fail(f"unknown trigger; use one of {', '.join(arity)}")
    low, high = arity[name]
    if any(not a for a in parts):
        fail("empty argument; separate numbers by single commas")
    if len(parts) < low:
        fail(f"{name} needs {'an argument' if low == 1 else f'{low} arguments'}, e.g. {name}:1.0")
    if high is not None and len(parts) > high:
        allowed = "no arguments" if high == 0 else (f"exactly {high}" if high == low else f"at most {high}")
        fail(f"{name} takes {allowed}, got {len(parts)}")
    try:
        values = [float(v) for v in parts]
    except ValueError:
        fail("arguments must be numbers separated by commas")
    if name == "periodic" and any(not v.is_integer() for v in values if math.isfinite(v)):
        fail("the period and the phase must be integers")
    if not all(math.isfinite(v) for v in values):
        fail("arguments must be finite numbers")
    makers: dict[str, Callable[[], Any]] = {
        "threshold": lambda: triggers.Threshold(values[0] if len(values) == 1 else values),
        "prob": lambda: triggers.EventProbability(values),
        "periodic": lambda: triggers.Periodic(*(int(v) for v in values), stagger=stagger),
        "random": lambda: triggers.Random(values[0]),
        "always": triggers.Always,
        "never": triggers.Never,
    }
    try:
        return makers[name]()
    except (ValueError, TypeError) as exc:
        fail(str(exc))


def parse_deltas(text: str) -> list[float]:
    """``START:STOP:STEP`` (inclusive) or a comma-separated list of thresholds (each >= 0)."""
    usage = f"--deltas {text!r}: use START:STOP:STEP with STEP > 0, or a list like 0,1,2"
    try:
        if ":" in text:
            start, stop, step = (float(v) for v in text.split(":"))
            if not (math.isfinite(start) and math.isfinite(stop) and math.isfinite(step)) or step <= 0:
                raise ValueError
            if stop < start:
                raise ValueError
            count = math.floor((stop - start) / step + 0.5) + 1
            if count > MAX_SWEEP_POINTS:
                raise UsageError(f"--deltas {text!r}: {count} thresholds; at most {MAX_SWEEP_POINTS}")
            deltas = [round(start + i * step, 10) for i in range(count)]
        else:
            items = [v.strip() for v in text.split(",")]
            if any(not v for v in items) and len(items) > 1:
                raise ValueError
            deltas = [float(v) for v in items if v]
    except ValueError:
        raise UsageError(usage) from None
    if not deltas:
        raise UsageError(f"--deltas {text!r}: no thresholds given; {usage.split(': ', 1)[1]}")
    for d in deltas:
        if not math.isfinite(d) or d < 0:
            raise UsageError(f"--deltas: thresholds must be finite and >= 0, got {d}")
    if len(deltas) > MAX_SWEEP_POINTS:
        raise UsageError(f"--deltas: {len(deltas)} thresholds; at most {MAX_SWEEP_POINTS}")
    return deltas


def _int_at_least(minimum: int) -> Callable[[str], int]:
    """An argparse ``type`` for integers ``>= minimum`` (argparse names the option in its error)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}, got {value}")
        return value

    parse.__name__ = f"integer >= {minimum}"
    return parse


def _nonnegative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return value


_positive_int = _int_at_least(1)
_seed = _int_at_least(0)


def _network_given(args: argparse.Namespace) -> bool:
    """Whether the user named a network (``--preset`` or ``--config``)."""
    return bool(getattr(args, "config", None) or getattr(args, "preset", None))


def _config(args: argparse.Namespace) -> NetworkConfig:
    if getattr(args, "config", None):
        return load_toml(args.config)
    return preset(getattr(args, "preset", None) or DEFAULT_PRESET)


def _network_name(args: argparse.Namespace) -> str:
    return str(args.config) if getattr(args, "config", None) else (getattr(args, "preset", None) or DEFAULT_PRESET)


def _out_dir(path: Path) -> Path:
    return writable_dir(path)


def _check_memory(config: NetworkConfig, n_networks: int, option: str = "--networks") -> None:
    """Refuse, before any work, a batch of networks that cannot fit in this machine's memory."""
    needed = n_networks * _bytes_per_network(config)
    available = _available_memory()
    if available is not None and needed > available:
        fits = max(int(available // max(_bytes_per_network(config), 1)), 0)
        raise UsageError(
            f"{option} {n_networks}: needs about {needed / 2**30:.1f} GiB of memory, "
            f"{available / 2**30:.1f} GiB available; at most about {fits} networks of this size fit"
        )


def _bytes_per_network(config: NetworkConfig, probe: int = 64) -> float:
    """Memory one network of ``config`` takes in the engine, measured on a small batch."""
    import tracemalloc

    from ebenv.core.engine import NetworkEngine

    tracemalloc.start()
    try:
        engine = NetworkEngine(config, n_networks=probe, seed=0)
        engine.reset(seed=0)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    del engine
    return 2.0 * peak / probe  # margin for the evaluator's statistics and temporaries


def _available_memory() -> float | None:
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def _print_json(data: Any) -> None:
    print(dumps_json(data))


def _progress(args: argparse.Namespace) -> bool:
    return not getattr(args, "json", False) and sys.stderr.isatty()


def _fmt(value: float, half: float | None = None) -> str:
    if half is None or (isinstance(half, float) and math.isnan(half)):
        return f"{value:.4f}"
    return f"{value:.4f} ± {half:.4f}"


# --------------------------------------------------------------------------- subcommands


def _cmd_presets(args: argparse.Namespace) -> int:
    rows = [{"name": name, "description": preset_description(name)} for name in presets()]
    if args.json:
        _print_json(rows)
    else:
        for row in rows:
            print(f"{row['name']:24s} {row['description']}")
    return 0


def _simulation_table(res: Any) -> str:
    ci = res.ci
    lines = [
        "| statistic | value ± 95% CI |",
        "|---|---|",
        f"| reliability P(delta=1) | {_fmt(res.reliability, ci['reliability'])} |",
        f"| LQG cost per loop | {_fmt(res.lqg_cost, ci['lqg_cost'])} |",
        f"| event rate | {_fmt(res.event_rate, ci['event_rate'])} |",
        f"| mean delay (periods) | {_fmt(res.mean_delay, ci['mean_delay'])} |",
    ]
    for r, (p, h) in enumerate(zip(res.busy_prob, ci["busy_prob"]), start=1):
        lines.append(f"| busy probability, stage {r} | {_fmt(p, h)} |")
    for m, (p, h) in enumerate(zip(res.event_prob, ci["event_prob"])):
        label = f"p_gamma,{m + 1}" if m < len(res.event_prob) - 1 else "p_gamma,f"
        if not np.isnan(p):
            lines.append(f"| event probability {label} (m={m}) | {_fmt(p, h)} |")
    if getattr(res, "diverged", False):
        lines.append(f"| diverged | {_diverged_text(res)} |")
    return "\n".join(lines)


def _loop_list(indices: Sequence[int]) -> str:
    """``[0, 1, 2, 5]`` as ``"loops 0-2, 5"`` (the loops' indices, as in the agents' names)."""
    out: list[str] = []
    idx = sorted(int(i) for i in indices)
    i = 0
    while i < len(idx):
        j = i
        while j + 1 < len(idx) and idx[j + 1] == idx[j] + 1:
            j += 1
        out.append(str(idx[i]) if i == j else f"{idx[i]}-{idx[j]}")
        i = j + 1
    return ("loop " if len(idx) == 1 else "loops ") + ", ".join(out)


def _diverged_text(res: Any) -> str:
    loops = np.flatnonzero(np.asarray(res.diverged_per_loop))
    at = np.asarray(res.diverged_at, dtype=np.float64)[loops] if res.diverged_at is not None else np.array([])
    when = f" (first at period {int(np.nanmin(at))})" if at.size and np.isfinite(np.nanmin(at)) else ""
    return f"{_loop_list(loops)} diverged{when}: their LQG cost is infinite"


def _run_simulation(args: argparse.Namespace, config: NetworkConfig, trigger: Any, label: str, network: str) -> int:
    from ebenv.simulate import simulate

    out = _out_dir(args.out) if args.out else None
    _check_memory(config, args.networks)
    res = simulate(
        config,
        trigger,
        n_networks=args.networks,
        n_periods=args.periods,
        seed=args.seed,
        burn_in=args.burn_in,
        progress=_progress(args),
    )
    if out is not None:
        write_json(out / "simulation.json", res.to_dict())
    if args.json:
        print(res.to_json())
        return 0
    print(
        f"network: {network}   trigger: {label}   {args.networks} networks x {args.periods} periods, seed {args.seed}"
    )
    print(_simulation_table(res))
    if out is not None:
        print(f"\nwritten: {out / 'simulation.json'}")
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    trigger = parse_trigger(args.trigger)
    return _run_simulation(args, _config(args), trigger, repr(trigger), _network_name(args))


def _model_network(args: argparse.Namespace, model: Path) -> tuple[NetworkConfig, str]:
    """The network to run ``model`` on: ``--preset/--config`` if given, else the recorded one."""
    from agents.ppo import recorded_config

    if _network_given(args):
        return _config(args), _network_name(args)
    return recorded_config(model), f"the network recorded with {model}"


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from agents.ppo import load_trigger

    config, network = _model_network(args, args.model)
    trigger = load_trigger(args.model, config, deterministic=not args.stochastic)
    return _run_simulation(args, config, trigger, f"{trigger!r} from {args.model}", network)


def _cmd_analyze(args: argparse.Namespace) -> int:
    from ebenv.analysis import analyze

    config = _config(args)
    out = _out_dir(args.out) if args.out else None
    if args.event_probs:
        try:
            probs = [float(v) for v in args.event_probs.split(",")]
        except ValueError:
            raise UsageError(f"--event-probs {args.event_probs!r}: numbers separated by commas") from None
        res = analyze(config, event_probs=probs, contention=args.contention)
        label = f"event probabilities {probs}"
    else:
        trigger = parse_trigger(args.trigger)
        if type(trigger).__name__ not in ("Threshold", "EventProbability", "Never", "Always"):
            raise UsageError(
                f"--trigger {args.trigger!r}: the analysis takes threshold:..., prob:..., always or never triggers"
            )
        res = analyze(config, trigger=trigger, contention=args.contention)
        label = repr(trigger)
    if out is not None:
        write_json(out / "analysis.json", res.to_dict())
    if args.json:
        _print_json(res.to_dict())
        return 0
    contention = res.extra.get("contention", args.contention)
    model = "exact per-period contention" if contention == "exact" else "Bianchi's decoupling"
    print(f"network: {_network_name(args)}   trigger: {label}   (analysis: Markov chain, {res.mode}, {model})")
    print("| statistic | value |\n|---|---|")
    print(f"| reliability P(delta=1) | {res.reliability:.4f} |")
    print(f"| P(delivery given event) | {res.delivery_prob:.4f} |")
    print(f"| event rate | {res.event_rate:.4f} |")
    print(f"| mean delay (periods) | {res.mean_delay:.4f} |")
    if res.lqg_cost is not None:
        print(f"| LQG cost per loop | {res.lqg_cost:.4f} |")
    for r, p in enumerate(np.atleast_1d(res.busy_prob), start=1):
        print(f"| busy probability, stage {r} | {p:.4f} |")
    for m, p in enumerate(np.atleast_1d(res.event_prob)):
        print(f"| event probability, m={m} | {p:.4f} |")
    stable = getattr(res, "stable_per_loop", None)
    if stable is not None and not np.all(stable):
        unstable = np.flatnonzero(~np.asarray(stable, dtype=bool))
        reasons = getattr(res, "stability_reason_per_loop", None) or [None] * config.M
        why = reasons[int(unstable[0])] or "the estimation error grows without bound"
        print(f"| stability | {_loop_list(unstable)} unstable (infinite LQG cost): {why} |")
    print(
        f"| fixed point | {'converged' if res.converged else 'NOT converged'} in {res.iterations} iterations, "
        f"residual {res.residual:.1e} |"
    )
    if out is not None:
        print(f"\nwritten: {out / 'analysis.json'}")
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from ebenv.analysis import analyze
    from ebenv.simulate import simulate
    from ebenv.triggers import Threshold

    config = _config(args)
    deltas = parse_deltas(args.deltas)
    out = _out_dir(args.out) if args.out else None
    _check_memory(config, args.networks)
    rows = []
    iterator: Any = deltas
    if _progress(args):
        from tqdm.auto import tqdm

        iterator = tqdm(deltas, desc="sweep", unit="Delta")
    for d in iterator:
        a = analyze(config, trigger=Threshold(d))
        s = simulate(
            config, Threshold(d), n_networks=args.networks, n_periods=args.periods, seed=args.seed, burn_in=args.burn_in
        )
        rows.append(
            {
                "delta": d,
                "analysis_reliability": a.reliability,
                "simulation_reliability": s.reliability,
                "simulation_reliability_ci": s.ci["reliability"],
                "analysis_lqg_cost": a.lqg_cost,
                "simulation_lqg_cost": s.lqg_cost,
                "simulation_lqg_cost_ci": s.ci["lqg_cost"],
                "simulation_event_rate": s.event_rate,
            }
        )
    files = _write_sweep(rows, out, f"{_network_name(args)}: threshold sweep") if out is not None else []
    if args.json:
        _print_json({"rows": rows, "files": [str(f) for f in files]})
        return 0
    print("| Delta | reliability: analysis | simulation ± CI | LQG cost: analysis | simulation ± CI |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['delta']:g} | {r['analysis_reliability']:.4f} | "
            f"{_fmt(r['simulation_reliability'], r['simulation_reliability_ci'])} | {r['analysis_lqg_cost']:.3f} | "
            f"{r['simulation_lqg_cost']:.3f} ± {r['simulation_lqg_cost_ci']:.3f} |"
        )
    if files:
        print(f"\nwritten: {', '.join(str(f) for f in files)}")
    return 0


def _write_sweep(rows: list[dict[str, Any]], out: Path, title: str) -> list[Path]:
    """The sweep's CSV, JSON and figure, written as one set (all new or all old)."""
    sim = [
        {
            "delta": r["delta"],
            **{k: r[f"simulation_{k}"] for k in ("reliability", "reliability_ci", "lqg_cost", "lqg_cost_ci")},
        }
        for r in rows
    ]
    ana = [
        {"delta": r["delta"], "reliability": r["analysis_reliability"], "lqg_cost": r["analysis_lqg_cost"]}
        for r in rows
    ]
    with result_set(out) as rs:
        files = [rs.write_csv("sweep.csv", rows), rs.write_json("sweep.json", rows)]
        try:
            fig, ax_rel, _ = threshold_panels(sim, ana, title, figsize=(10, 4))
        except ImportError:
            print(
                "ebenv sweep: note: no plots without matplotlib; install it with: pip install matplotlib",
                file=sys.stderr,
            )
        else:
            ax_rel.legend()
            fig.tight_layout()
            files += rs.save_figure(fig, "sweep")
    return files


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from ebenv.reproduce import reproduce

    out = _out_dir(args.out)
    files = reproduce(out, quick=args.quick, seed=args.seed, progress=_progress(args))
    if args.json:
        _print_json({"out": str(out), "files": sorted(str(p) for p in files.values())})
        return 0
    print((out / "table1.md").read_text())
    print(f"results in {out}/ (open report.md): {', '.join(sorted(files))}")
    return 0


def _read_settings(path: Path | None) -> dict[str, Any]:
    if path is None:
        return {}
    import tomllib

    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise UsageError(f"cannot read settings file {str(path)!r}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise UsageError(f"settings file {str(path)!r} is not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"settings file {str(path)!r} is not valid TOML: {exc}") from None


def _cmd_train(args: argparse.Namespace) -> int:
    from agents.ppo import TrainSettings, train

    config = _config(args)
    data = _read_settings(args.settings)
    flags = {
        "reward": args.reward,
        "tx_cost": args.tx_cost,
        "total_steps": args.steps,
        "n_networks": args.networks,
        "seed": args.seed,
        "max_cycles": args.max_cycles,
        "checkpoint_every": args.checkpoint_every,
    }
    data |= {k: v for k, v in flags.items() if v is not None}
    settings = TrainSettings.from_mapping(data)
    if args.resume is not None and not args.resume.is_file():
        raise UsageError(f"--resume: checkpoint {str(args.resume)!r} does not exist")
    if args.resume is not None and args.overwrite:
        raise UsageError("--resume and --overwrite exclude each other")
    out = _out_dir(args.out)
    _check_memory(config, settings.n_networks)
    path = train(
        config,
        settings=settings,
        out_dir=out,
        resume=args.resume,
        overwrite=args.overwrite,
        progress=_progress(args),
        env=args.env,
    )
    if args.json:
        _print_json({"model": str(path)})
    else:
        print(f"saved {path}; evaluate with: ebenv evaluate --model {path}")
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from agents.compare import Budget, compare, markdown_table, write_outputs
    from agents.ppo import load_trigger

    models = []
    for item in args.model:
        name, sep, path = item.partition("=")
        if not sep:
            name, path = Path(item).stem, item
        models.append((name, Path(path)))
    if models:
        config, _ = _model_network(args, models[0][1])
    else:
        config = _config(args)
    learned = {name: load_trigger(path, config) for name, path in models}
    budget = Budget.quick() if args.quick else Budget()
    budget = budget.resized(args.networks, args.periods)
    out = _out_dir(args.out)
    _check_memory(config, budget.n_networks)
    comp = compare(config, learned, budget=budget, seed=args.seed, progress=_progress(args))
    files = write_outputs(comp, out)
    if args.json:
        _print_json({"rows": [r.record() for r in comp.rows], "files": sorted(str(p) for p in files.values())})
        return 0
    print(markdown_table(comp))
    print(f"\nresults in {out}/: {', '.join(sorted(p.name for p in files.values()))}")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.out is not None:
        writable_file(args.out)
    # a fresh interpreter, so that numpy starts single-threaded (see ebenv.bench)
    cmd = [sys.executable, "-c", "import sys, ebenv.bench as b; b.main(sys.argv[1:])"]
    if args.quick:
        cmd.append("--quick")
    if args.out:
        cmd += ["--out", str(args.out)]
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return subprocess.call(cmd, env=env)


def _cmd_demo(args: argparse.Namespace) -> int:
    """The tour: the paper reproduced (quick), a small PPO trigger, and every policy compared."""
    from agents.compare import Budget, compare, markdown_table, write_outputs
    from agents.ppo import load_trigger, train
    from ebenv.reproduce import reproduce

    out = _out_dir(args.out)
    progress = _progress(args)
    print("1/3 reproducing the paper (quick budget) ...", flush=True)
    reproduce(out / "reproduce", quick=True, seed=args.seed, progress=progress)
    print((out / "reproduce" / "table1.md").read_text())
    print(f"2/3 training a small PPO trigger ({args.steps:,} agent-steps, team reward) ...", flush=True)
    model = train(
        "paper_network",
        args.steps,
        reward="team",
        seed=args.seed,
        out_dir=out / "ppo",
        checkpoint_every=max(args.steps // 2, 1),
        progress=progress,
        overwrite=True,
    )
    budget = Budget.quick()
    print(
        f"3/3 comparing every policy on paper_network ({budget.n_networks} networks x {budget.n_periods} periods "
        "each; `ebenv compare` without --quick uses the full budget) ...",
        flush=True,
    )
    comp = compare(
        preset("paper_network"),
        {"PPO (demo)": load_trigger(model)},
        budget=budget,
        seed=args.seed,
        progress=progress,
    )
    write_outputs(comp, out / "compare")
    print(markdown_table(comp))
    print(f"\nresults in {out}/: reproduce/report.md, compare/table.md and plots, ppo/model.zip")
    return 0


# --------------------------------------------------------------------------- parser


def _network_options(p: argparse.ArgumentParser, out_default: str | None = None) -> None:
    group = p.add_mutually_exclusive_group()
    group.add_argument(
        "--preset", default=None, help=f"built-in network (see `ebenv presets`; default {DEFAULT_PRESET})"
    )
    group.add_argument("--config", type=Path, help="network configuration file (TOML)")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the run's random generator (integer >= 0, default 0)")
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    p.add_argument(
        "--out",
        type=Path,
        default=Path(out_default) if out_default else None,
        help=f"output folder{f' (default {out_default})' if out_default else ''}",
    )


def _mc_options(p: argparse.ArgumentParser, networks: int = 256, periods: int = 2000) -> None:
    p.add_argument(
        "--networks", type=_positive_int, default=networks, help=f"independent networks (default {networks})"
    )
    p.add_argument(
        "--periods", type=_positive_int, default=periods, help=f"recorded periods per network (default {periods})"
    )
    p.add_argument("--burn-in", type=_int_at_least(0), default=100, help="periods discarded first (default 100)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="ebenv",
        description="Networks of event-triggered control loops on a shared CSMA channel.",
        epilog="Example: ebenv reproduce --quick",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)
    triggers_help = "threshold:D[,D..] | prob:P[,P..] | periodic:K[,PHASE][,stagger] | random:P | always | never"

    p = sub.add_parser("presets", help="list the built-in networks", epilog="Example: ebenv presets --json")
    p.add_argument("--json", action="store_true", help="print the list as JSON")
    p.set_defaults(func=_cmd_presets)

    p = sub.add_parser(
        "analyze",
        help="analytic evaluation (Markov chain; exact or Bianchi contention), no simulation",
        epilog="Example: ebenv analyze --preset paper_network --event-probs 0.3171,0.5138",
    )
    _network_options(p)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--trigger", default="threshold:1.0", help=f"threshold or prob trigger: {triggers_help}")
    g.add_argument("--event-probs", help="p_gamma,1..F then p_gamma,f, comma-separated")
    p.add_argument(
        "--contention",
        choices=["auto", "bianchi", "exact"],
        default="auto",
        help="busy-channel model: the paper's per-stage Bianchi decoupling, or exact per-period "
        "contention of independent loops (auto: exact where it applies)",
    )
    p.set_defaults(func=_cmd_analyze)

    p = sub.add_parser(
        "simulate",
        help="Monte-Carlo evaluation of a trigger with 95%% confidence intervals",
        epilog="Example: ebenv simulate --preset two_loops_no_retx --trigger threshold:2 --periods 5000",
    )
    _network_options(p)
    _mc_options(p)
    p.add_argument("--trigger", default="threshold:1.0", help=triggers_help)
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser(
        "sweep",
        help="threshold sweep: analysis and simulation side by side (table, CSV, plots)",
        epilog="Example: ebenv sweep --preset paper_network --deltas 0:8:1 --out results/sweep",
    )
    _network_options(p)
    _mc_options(p, networks=64, periods=1000)
    p.add_argument("--deltas", default="0:8:1", help="START:STOP:STEP or a list (default 0:8:1)")
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser(
        "reproduce",
        help="the paper's Table 1 and Section VI figures, with a report",
        epilog="Example: ebenv reproduce --quick --out results/paper",
    )
    p.add_argument("--quick", action="store_true", help="small budget (about 10 s; the full run about 35 s)")
    p.add_argument("--seed", type=_seed, default=0, help="seed (integer >= 0, default 0)")
    p.add_argument("--json", action="store_true", help="print the list of files as JSON")
    p.add_argument("--out", type=Path, default=Path("results/reproduce"), help="output folder")
    p.set_defaults(func=_cmd_reproduce)

    p = sub.add_parser(
        "train",
        help="train a PPO trigger shared by all loops (checkpoints, resume, TensorBoard)",
        epilog="Example: ebenv train --preset paper_network --reward team --steps 2000000 --out runs/team",
    )
    _network_options(p, out_default="runs/ppo")
    p.add_argument("--settings", type=Path, help="training settings (TOML); flags override it")
    p.add_argument("--reward", choices=["team", "individual"])
    p.add_argument("--tx-cost", type=_nonnegative_float, help="reward penalty per event (>= 0)")
    p.add_argument("--steps", type=_positive_int, help="total agent-steps (default 2000000)")
    p.add_argument("--networks", type=_positive_int, help="networks in parallel (default 64)")
    p.add_argument("--max-cycles", type=_positive_int, help="training episode length (default 500)")
    p.add_argument("--checkpoint-every", type=_positive_int, help="agent-steps between checkpoints")
    p.add_argument("--env", choices=["vec", "single"], default="vec", help="all loops learn (vec) or one (single)")
    p.add_argument("--resume", type=Path, help="checkpoint (.zip) to continue from")
    p.add_argument(
        "--overwrite", action="store_true", help="replace the run already in --out (its model and checkpoints)"
    )
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser(
        "evaluate",
        help="Monte-Carlo evaluation of a trained model",
        epilog="Example: ebenv evaluate --model runs/team/model.zip --networks 128",
    )
    _network_options(p)
    _mc_options(p, networks=128)
    p.add_argument("--model", type=Path, required=True, help="model saved by `ebenv train`")
    p.add_argument("--stochastic", action="store_true", help="sample actions instead of taking the most likely")
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser(
        "compare",
        help="every baseline and learned trigger side by side (table, CSV, JSON, plots)",
        epilog='Example: ebenv compare --model "PPO team=runs/team/model.zip" --out results/compare',
    )
    _network_options(p, out_default="results/compare")
    p.add_argument("--model", action="append", default=[], metavar="NAME=PATH", help="learned trigger (repeatable)")
    p.add_argument("--quick", action="store_true", help="tiny budget")
    p.add_argument("--networks", type=_positive_int, help="networks per evaluation (default 128)")
    p.add_argument("--periods", type=_positive_int, help="periods per evaluation (default 2000)")
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser(
        "bench",
        help="benchmarks of the engine and the environments",
        epilog="Example: ebenv bench --quick --out bench.json",
    )
    p.add_argument("--quick", action="store_true", help="small sizes (about 20 s)")
    p.add_argument("--out", type=Path, help="JSON file for the results")
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser(
        "demo",
        help="the tour: reproduce (quick), train a small PPO trigger, compare everything",
        epilog="Example: ebenv demo --out results/demo",
    )
    p.add_argument("--out", type=Path, default=Path("results/demo"), help="output folder (default results/demo)")
    p.add_argument(
        "--steps", type=_positive_int, default=6_000_000, help="PPO agent-steps (default 6000000, about 30 s)"
    )
    p.add_argument("--seed", type=_seed, default=0, help="seed (integer >= 0, default 0)")
    p.set_defaults(func=_cmd_demo, json=False)
    return parser


def _one_line_warnings(command: str) -> None:
    """Show our own warnings (divergence, non-convergence) as one line each on stderr."""

    def show(message: Warning | str, category: type[Warning], *_args: Any, **_kwargs: Any) -> None:
        text = " ".join(str(message).split())
        print(f"ebenv {command}: warning: {text}", file=sys.stderr)

    warnings.showwarning = show
    warnings.filterwarnings("ignore", category=UserWarning, module=r"(stable_baselines3|torch|gymnasium)\b")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    _one_line_warnings(args.command)
    try:
        return int(args.func(args))
    except BrokenPipeError:  # the reader went away (e.g. `| head`)
        sys.stderr.close()
        return 0
    except (UsageError, ValueError, OSError) as exc:
        message = " ".join(str(exc).split())
        print(f"ebenv {args.command}: error: {message}", file=sys.stderr)
        return EXIT_USAGE
    except MemoryError:
        print(f"ebenv {args.command}: error: out of memory; use fewer --networks", file=sys.stderr)
        return EXIT_USAGE
    except ImportError as exc:
        print(
            f"ebenv {args.command}: error: {exc.name or exc} is not installed; install the extras: "
            'pip install -e ".[rl,plot]"',
            file=sys.stderr,
        )
        return EXIT_USAGE
    except KeyboardInterrupt as exc:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not cut this message
        detail = " ".join(str(exc).split())
        print(f"ebenv {args.command}: interrupted{f': {detail}' if detail else ''}", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
