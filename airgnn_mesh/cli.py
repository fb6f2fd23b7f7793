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
    p.add_argument("--task", default="source-localization", help="source-localization | flocking")
    p.add_argument("--preset", default="quick", help="quick | paper (TOML overrides in airgnn_mesh/presets)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a config value, e.g. --set channel.beta=1.5 (repeatable)",
    )
    p.add_argument("--seed", type=int, default=0, help="run seed: graph, data, init, channel draws (default 0)")
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch CPU threads (default: torch's choice); use 1 when several jobs share the cores",
    )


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
    from .train import train_run

    cfg = config.resolve(args.task, args.mode, args.preset, args.seed, config.parse_set(args.overrides))
    _set_threads(args.threads)
    out = Path(args.out)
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

    if cfg.task != "source-localization":
        raise UsageError(f"--publish-to supports the source-localization task only, got --task {cfg.task}")
    log = sys.stderr if args.json else sys.stdout
    with MeshPublisher(args.publish_to, timeout_s=args.publish_timeout) as pub:

        def on_best(weights, graph, info) -> None:
            version = pub.publish(weights, graph)
            print(
                f"published weights version {version} to mesh '{pub.mesh}' (epoch {info['epoch']}, "
                f"validation accuracy {info['val_accuracy']:.4f})",
                file=log,
                flush=True,
            )

        metrics = train_run(cfg, out, progress=not args.quiet, on_best=on_best)
    metrics["published_versions"] = pub.published
    return metrics


# ---- evaluate ---------------------------------------------------------------------------------
def cmd_evaluate(args: argparse.Namespace) -> int:
    from .train import evaluate_run

    result = evaluate_run(args.run, config.parse_set(args.overrides), args.test_channel, args.seed)
    if args.out:
        from .train import write_json

        write_json(Path(args.out), result)
    if args.json:
        _print_json({k: v for k, v in result.items() if k != "config"})
    else:
        print(format_evaluation(result))
    return 0


# ---- evaluate-dead: accuracy with dead senders ------------------------------------------------
def cmd_evaluate_dead(args: argparse.Namespace) -> int:
    from .dead_senders import evaluate_dead_senders, format_dead_senders

    _set_threads(args.threads)
    result = evaluate_dead_senders(args.run, args.fractions, args.sets, args.seed)
    if args.out:
        from .train import write_json

        write_json(Path(args.out), result)
    _print_json(result) if args.json else print(format_dead_senders(result))
    return 0


# ---- compare: the four methods over seeds -----------------------------------------------------
def cmd_compare(args: argparse.Namespace) -> int:

    if args.seeds < 1:
        raise UsageError(f"--seeds must be >= 1, got {args.seeds}")
    overrides = config.parse_set(args.overrides)
    _set_threads(args.threads)
    table = compare_modes(
        args.task,
        args.preset,
        list(range(args.seed, args.seed + args.seeds)),
        overrides,
        Path(args.out),
        progress=not args.quiet,
    )
    if args.figures:
        if args.task != "flocking":
            raise UsageError("--figures applies to --task flocking")

        root, s0 = Path(args.out), args.seed
        figures = write_flocking_figures(
            root,
            {
                "ideal (ideal channel)": (root / "ideal" / f"seed-{s0}", {}),
                "gnn-air": (root / "ideal" / f"seed-{s0}", {"mode": "gnn-air"}),
                "airgnn-nocsi": (root / "airgnn-nocsi" / f"seed-{s0}", {}),
                "airgnn-csi": (root / "airgnn-csi" / f"seed-{s0}", {}),
            },
            gif_label="airgnn-nocsi",
        )
        table["figures"] = {k: str(v) for k, v in figures.items() if k != "velocity_variance"}
    if args.json:
        _print_json(table)
    else:
        print(format_table(table))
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


def build_parser() -> Parser:
    parser = Parser(prog=PROG, description="Graph neural networks over the air: train, evaluate, run as a Zenoh mesh.")
    parser.add_argument("--version", action="version", version=f"{PROG} " + __import__("airgnn_mesh").__version__)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)

    p = sub.add_parser("train", help="train one (task, mode, seed) run into a directory")
    _add_config_flags(p)
    p.add_argument("--mode", required=True, help="ideal | gnn-air | airgnn-nocsi | airgnn-csi")
    p.add_argument("--out", required=True, help="run directory (model.npz, metrics.json)")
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
    p.add_argument("--seed", type=int, default=None, help="seed of the evaluation's channel draws")
    p.add_argument("--out", default=None, help="also write the result JSON here")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser(
        "evaluate-dead", help="test accuracy of a run with a fraction of its nodes dead (silenced in every round)"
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
    p.set_defaults(func=cmd_evaluate_dead)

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


def main(argv: Sequence[str] | None = None) -> int:

    parser = build_parser()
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
