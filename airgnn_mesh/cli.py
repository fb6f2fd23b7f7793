"""``airgnn-mesh``: the command line.

Every command exits 0 on success, 2 with one line ``airgnn-mesh: error: ...`` on bad flags,
values, files or checkpoints (no traceback), 130 on Ctrl-C, and 141 (128 + SIGPIPE, as a
shell reports it) when the reader of its output goes away, e.g. ``... --dry-run | head``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from . import cli_mesh, config
from .chaos import cli as chaos_cli
from .checkpoint import CheckpointError
from .config import ConfigError
from .experiments import cli as experiments_cli
from .flocking_plots import write_flocking_figures
from .mesh.apps.publish_to import MeshPublisher
from .report import compare_modes, format_evaluation, format_run, format_table

PROG = "airgnn-mesh"


class UsageError(Exception):
    """Bad command-line usage; printed as one line, exit 2."""


class Parser(argparse.ArgumentParser):
    """argparse that reports errors as one line (no usage dump) and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{message} (see '{self.prog} --help')")


def _add_config_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", default=None, help="source-localization (default) | flocking | own-data (see --data)")
    p.add_argument(
        "--data",
        default=None,
        metavar="FILE.npz",
        help="train on your own graph and node data (task own-data; format: docs/own-data.md)",
    )
    p.add_argument(
        "--preset",
        default=None,
        help="quick (default) | paper | geometric-1000 (source localization on a 1,000-node geometric graph); "
        "TOML overrides in airgnn_mesh/presets",
    )
    p.add_argument(
        "--config",
        default=None,
        metavar="FILE.toml",
        help="a full or partial config in the preset format; flags and --set override it",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a config value, e.g. --set channel.beta=1.5 (repeatable)",
    )
    p.add_argument("--seed", type=int, default=None, help="run seed: graph, data, init, channel draws (default 0)")
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch CPU threads (default: torch's choice); use 1 when several jobs share the cores",
    )


def _config_sources(args: argparse.Namespace) -> tuple[dict, str, str, int, dict]:
    """(config file, task, preset, seed, section overrides) from --config, --task, --data,
    --preset, --seed and --set: a flag beats the file, --set beats both."""
    file = config.load_config_file(args.config) if args.config else {}
    task = args.task or file.get("task") or ("own-data" if args.data else "source-localization")
    if args.data is not None and task != "own-data":
        raise UsageError(f"--data trains on your own data (task own-data), not task {task}")
    preset = args.preset or file.get("preset") or "quick"
    seed = args.seed if args.seed is not None else file.get("seed", 0)
    overrides = config.merge_overrides(file, config.parse_set(args.overrides))
    if args.data is not None:
        overrides.setdefault("data", {})["path"] = args.data
    return file, task, preset, seed, overrides


def _run_config(args: argparse.Namespace) -> config.RunConfig:
    file, task, preset, seed, overrides = _config_sources(args)
    mode = args.mode or file.get("mode")
    if mode is None:
        raise UsageError("the following arguments are required: --mode (or mode = ... in --config)")
    return config.resolve(task, mode, preset, seed, overrides)


def _set_threads(n: int | None) -> None:
    """``torch.set_num_threads(n)``: with 2 threads in processes that compete for 2 cores, a
    training step was measured up to 10x slower than with 1 (OpenMP oversubscription)."""
    if n is None:
        return
    if n < 1:
        raise UsageError(f"--threads must be >= 1, got {n}")
    import torch

    torch.set_num_threads(n)


def _print_json(obj: Any) -> None:
    print(json.dumps(obj, indent=2, sort_keys=True, default=str))


# ---- train ------------------------------------------------------------------------------------
def cmd_train(args: argparse.Namespace) -> int:
    from .runs import check_out_dir
    from .train import train_run

    cfg = _run_config(args)
    _set_threads(args.threads)
    out = Path(args.out)
    check_out_dir(out, args.force)
    if args.publish_to is None:
        metrics = train_run(cfg, out, progress=not args.quiet)
    else:
        metrics = _train_publishing(cfg, out, args)
    summary = {k: metrics[k] for k in metrics if k not in ("history", "config")}
    if args.json:
        _print_json(summary)
    else:
        print(format_run(metrics, out))
    return 0


def _train_publishing(cfg, out: Path, args: argparse.Namespace) -> dict:
    """Train, publishing each new best model to the running mesh of ``--publish-to``."""
    from .train import train_run

    log = sys.stderr if args.json else sys.stdout
    with MeshPublisher(args.publish_to, timeout_s=args.publish_timeout) as pub:

        def on_best(weights, graph, info) -> None:
            version = pub.publish(weights, graph)
            why = "the phase's last model" if info["value"] is None else f"{info['metric']} {info['value']:.4g}"
            print(
                f"published weights version {version} to mesh '{pub.mesh}' (epoch {info['epoch']}, {why})",
                file=log,
                flush=True,
            )

        metrics = train_run(cfg, out, progress=not args.quiet, on_best=on_best)
    metrics["published_versions"] = pub.published
    return metrics


# ---- evaluate ---------------------------------------------------------------------------------
def _evaluate_overrides(args: argparse.Namespace) -> dict:
    """--config's sections (and a flocking run's mode) under --set."""
    file = config.load_config_file(args.config) if args.config else {}
    bad = sorted(set(file) & {"task", "seed", "preset"})
    if bad:
        raise UsageError(f"evaluate --config {args.config}: '{bad[0]}' is the run's own, evaluate cannot change it")
    overrides: dict[str, Any] = config.merge_overrides(file, config.parse_set(args.overrides))
    if "mode" in file:
        overrides["mode"] = file["mode"]
    return overrides


def cmd_evaluate(args: argparse.Namespace) -> int:
    from .runs import write_json
    from .train import evaluate_run

    result = evaluate_run(args.run, _evaluate_overrides(args), args.test_channel, args.seed)
    if args.out:
        write_json(Path(args.out), result)
    if args.json:
        _print_json({k: v for k, v in result.items() if k != "config"})
    else:
        print(format_evaluation(result))
    return 0


# ---- evaluate-dead-nodes: accuracy with dead nodes --------------------------------------------
def cmd_evaluate_dead_nodes(args: argparse.Namespace) -> int:
    from .report import format_dead_nodes
    from .runs import write_json
    from .train import evaluate_dead_nodes

    _set_threads(args.threads)
    result = evaluate_dead_nodes(args.run, args.fractions, args.sets, args.seed)
    if args.out:
        write_json(Path(args.out), result)
    _print_json(result) if args.json else print(format_dead_nodes(result))
    return 0


# ---- compare: the four methods over seeds -----------------------------------------------------
def cmd_compare(args: argparse.Namespace) -> int:
    if args.seeds < 1:
        raise UsageError(f"--seeds must be >= 1, got {args.seeds}")
    _, task, preset, seed, overrides = _config_sources(args)
    _set_threads(args.threads)
    if args.figures and task != "flocking":
        raise UsageError("--figures applies to --task flocking")
    root = Path(args.out)
    table = compare_modes(task, preset, list(range(seed, seed + args.seeds)), overrides, root, progress=not args.quiet)
    if args.figures:
        figures = write_flocking_figures(
            root,
            {
                "ideal (ideal channel)": (root / "ideal" / f"seed-{seed}", {}),
                "gnn-air": (root / "ideal" / f"seed-{seed}", {"mode": "gnn-air"}),
                "airgnn-nocsi": (root / "airgnn-nocsi" / f"seed-{seed}", {}),
                "airgnn-csi": (root / "airgnn-csi" / f"seed-{seed}", {}),
            },
            gif_label="airgnn-nocsi",
        )
        table["figures"] = {k: str(v) for k, v in figures.items() if k != "velocity_variance"}
    if args.json:
        _print_json(table)
    else:
        print(format_table(table))
    return 0


# ---- plot: the curves of one or several runs --------------------------------------------------
def cmd_plot(args: argparse.Namespace) -> int:
    from .run_plots import plot_runs

    out = plot_runs([Path(r) for r in args.run], Path(args.out), title=args.title)
    print(f"wrote {out}")
    return 0


# ---- bench ------------------------------------------------------------------------------------
def cmd_bench_train(args: argparse.Namespace) -> int:
    from .bench_train import format_bench, run_bench

    result = run_bench(repeats=args.repeats, steps=args.steps, dense_sizes=tuple(args.sizes))
    if args.json:
        _print_json(result)
    else:
        print(format_bench(result))
    return 0


def _add_train_parser(sub: Any) -> None:
    p = sub.add_parser("train", help="train one (task, mode, seed) run into a directory")
    _add_config_flags(p)
    p.add_argument("--mode", default=None, help="ideal | gnn-air | airgnn-nocsi | airgnn-csi (or mode in --config)")
    p.add_argument("--out", required=True, help="run directory (model.npz, metrics.json, history.csv)")
    p.add_argument("--force", action="store_true", help="write into an --out that exists and is not empty")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.add_argument(
        "--publish-to",
        default=None,
        metavar="RUN",
        help="publish each new best model to the running mesh of RUN (a 'mesh up --run RUN' directory) "
        "as its next weights version; a model of another graph or shape is refused",
    )
    p.add_argument(
        "--publish-timeout", type=float, default=10.0, help="seconds any one wait of --publish-to may take (default 10)"
    )
    p.set_defaults(func=cmd_train)


def build_parser() -> Parser:
    parser = Parser(prog=PROG, description="Graph neural networks over the air: train, evaluate, run as a Zenoh mesh.")
    parser.add_argument("--version", action="version", version=f"{PROG} " + __import__("airgnn_mesh").__version__)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)

    _add_train_parser(sub)

    p = sub.add_parser("evaluate", help="re-evaluate a trained run, e.g. under another channel")
    p.add_argument("--run", required=True, help="run directory written by 'train'")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="channel.* or train.* override, e.g. --set channel.beta=1.5",
    )
    p.add_argument(
        "--test-channel",
        default="mode",
        choices=("mode", "ideal", "nocsi", "csi"),
        help="mode (default: the mode's test channel) | ideal | nocsi | csi",
    )
    p.add_argument(
        "--config",
        default=None,
        metavar="FILE.toml",
        help="[channel] / [train] overrides (and a flocking run's mode) in the preset format; --set overrides it",
    )
    p.add_argument("--seed", type=int, default=None, help="seed of the evaluation's channel draws")
    p.add_argument("--out", default=None, help="also write the result JSON here")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser(
        "evaluate-dead-nodes",
        help="test accuracy of a run with a fraction of its nodes dead (silent in every round, no output)",
    )
    p.add_argument("--run", required=True, help="source-localization run directory written by 'train'")
    p.add_argument(
        "--fractions",
        type=float,
        nargs="+",
        default=[0.0, 0.05, 0.1, 0.2],
        help="fractions of dead nodes, each in [0, 1) (default 0 0.05 0.1 0.2)",
    )
    p.add_argument("--sets", type=int, default=5, help="random dead sets per fraction (default 5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the dead sets (default 0)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--out", default=None, help="also write the result JSON here")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=cmd_evaluate_dead_nodes)

    p = sub.add_parser("compare", help="train and test the four methods over seeds; print the results table")
    _add_config_flags(p)
    p.add_argument("--seeds", type=int, default=3, help="number of seeds (default 3)")
    p.add_argument("--out", default="runs/compare", help="directory of the runs (default runs/compare)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--json", action="store_true", help="print the table as JSON")
    p.add_argument(
        "--figures", action="store_true", help="flocking: also the swarm GIF and variance curves of the first seed"
    )
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("plot", help="loss and validation-metric curves of one or several runs to a PNG")
    p.add_argument("--run", action="append", required=True, metavar="DIR", help="run directory (repeatable)")
    p.add_argument("--out", required=True, metavar="FILE.png", help="the PNG to write")
    p.add_argument("--title", default=None, help="figure title (default: none)")
    p.set_defaults(func=cmd_plot)

    bench = sub.add_parser("bench", help="benchmarks (figures and ratios measured in one run)")
    bsub = bench.add_subparsers(dest="bench", metavar="WHAT", parser_class=Parser)
    p = bsub.add_parser("train", help="seconds per training step by mode; edge list vs dense")
    p.add_argument("--repeats", type=int, default=5, help="timed repeats; the median is reported (default 5)")
    p.add_argument("--steps", type=int, default=20, help="training steps per repeat (default 20)")
    p.add_argument("--sizes", type=int, nargs="+", default=[100, 2000], help="graph sizes for edge list vs dense")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench_train)

    cli_mesh.register(sub, bsub)  # mesh, weights, demo, bench mesh
    experiments_cli.register(sub, bsub)  # reproduce, bench reproduce
    chaos_cli.register(sub)  # chaos
    return parser


def _one_line_warnings() -> None:
    """Warnings about the user's input (a data file's disconnected graph) as one line
    ``airgnn-mesh: warning: ...`` on stderr; other warnings as Python shows them."""
    from .tasks.own_data import DataFileWarning

    default = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):  # noqa: ANN001
        if issubclass(category, DataFileWarning):
            print(f"{PROG}: warning: {message}", file=sys.stderr)
        else:
            default(message, category, filename, lineno, file, line)

    warnings.showwarning = show


def main(argv: Sequence[str] | None = None) -> int:

    parser = build_parser()
    _one_line_warnings()
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["evaluate-dead"]:  # the command's former name, kept as a hidden alias
        argv[0] = "evaluate-dead-nodes"
    try:
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            if args.command == "bench":
                raise UsageError(
                    "bench needs a target, e.g. 'airgnn-mesh bench train' (see 'airgnn-mesh bench --help')"
                )
            parser.print_help()
            return 2
        return int(args.func(args) or 0)
    except UsageError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except (
        ConfigError,
        CheckpointError,
        ValueError,
        FileNotFoundError,
        NotADirectoryError,
        PermissionError,
        TimeoutError,
    ) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"{PROG}: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader closed the pipe: stop quietly, and point stdout at /dev/null so that
        # the interpreter's flush at exit does not raise again.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return 141


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
