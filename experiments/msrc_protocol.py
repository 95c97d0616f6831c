"""MSRC-12: the whole leave-persons-out protocol of ``tabow eval msrc12`` with Msrc12Config fields from JSON.

    python experiments/msrc_protocol.py --data ../shared/data --json msrc12-atoms.json '{"dnpdl_atoms": [null, 40]}'

Lists become tuples; every other field keeps what ``tabow eval msrc12`` gives it.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import replace

import threadpoolctl

from msrc_dev import config_fields
from tabow.tools import stream_commands
from tabow.tools.cli import build_parser, progress_printer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="../shared/data")
    parser.add_argument("--json")
    parser.add_argument("overrides", nargs="?", default="{}")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    for name in ("tabow.tools.training", "tabow.models"):
        logging.getLogger(name).setLevel(logging.WARNING)
    # One BLAS thread, as `tabow` runs.
    threadpoolctl.threadpool_limits(limits=1, user_api="blas")
    eval_args = build_parser().parse_args(["eval", "msrc12", "--data", args.data]
                                          + (["--json", args.json] if args.json else []))
    config = replace(stream_commands.config_from_args(eval_args), **config_fields(json.loads(args.overrides)))
    stream_commands.main(eval_args, progress_printer(time.perf_counter()), config)


if __name__ == "__main__":
    main()
