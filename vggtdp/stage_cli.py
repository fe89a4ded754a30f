"""The command line every stage script shares: the params file, the method and task a stage is for, where
its record and headline figures go (vggtdp.headlines) and, for training and evaluation, the stores and
models folder. dvc.yaml's cmd passes every path; only --params has a default (DVC's params.yaml)."""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path
from typing import Callable

from vggtdp import methods
from vggtdp.checks import ConfigError
from vggtdp.config import Params, load_params

DEBUG = "VGGTDP_DEBUG"  # set to 1: a refusal prints its traceback too


def stage_parser(doc: str, *, method: bool = False, task: bool = False, record: str | None = None,
                 policy_inputs: bool = False) -> argparse.ArgumentParser:
    """record: what the --details JSON holds (with --metrics, its headline figures);
    policy_inputs: --demos, --tokens (methods that read tokens) and --models, for train and eval."""
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--params", default="params.yaml", help="the params file (default: params.yaml)")
    if method:
        parser.add_argument("--method", required=True, help="a method under `methods` in the params")
    if task:
        parser.add_argument("--task", required=True, help="a MetaWorld v3 task under `tasks` in the params")
    if record:
        parser.add_argument("--details", required=True, help=f"{record} (JSON)")
        parser.add_argument("--metrics", required=True, help="its headline figures (DVC metrics JSON)")
    if policy_inputs:
        parser.add_argument("--demos", required=True, type=Path, help="the task's demo store")
        parser.add_argument("--tokens", type=Path, help="the task's token store (methods that read tokens)")
        parser.add_argument("--models", required=True, type=Path, help="the method's models folder for the task")
    return parser


def parse(parser: argparse.ArgumentParser) -> tuple[argparse.Namespace, Params]:
    """The command line and its params file (validated); the library's progress and warnings on stderr."""
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    params = load_params(args.params)
    # what the stage is for must be in the params, before anything runs
    if getattr(args, "task", None) is not None and args.task not in params.tasks:
        raise ConfigError(f"tasks.{args.task}", args.task, f"--task must be one of the params' tasks "
                                                          f"{sorted(params.tasks)} ({args.params})")
    if getattr(args, "method", None) is not None:
        params.method(args.method)
    return args, params


def run(main: Callable[[], int]) -> int:
    """Run a stage's main: a refusal (bad params, a missing or damaged input) is one line naming the key
    or file and the fix, and exit code 1; the traceback only with VGGTDP_DEBUG=1."""
    if os.environ.get(DEBUG) == "1":
        return main()
    try:
        return main()
    except (ConfigError, OSError, ValueError, KeyError, RuntimeError) as err:
        name = Path(sys.argv[0]).stem
        print(f"{name}: {type(err).__name__}: {err}\n{name}: ({DEBUG}=1 shows the traceback)", file=sys.stderr)
        return 1


def token_store(parser: argparse.ArgumentParser, args: argparse.Namespace) -> Path | None:
    """--tokens for a method that reads tokens (an error naming the flag when it is missing), else None."""
    if not methods.get(args.method).reads_tokens:
        return None
    if args.tokens is None:
        parser.error(f"method {args.method} reads tokens: pass its token store with --tokens")
    return args.tokens
