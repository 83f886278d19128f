"""``polysim batch INPUTS... -o OUTDIR``: many assets, one subfolder each, cached, in parallel."""

from __future__ import annotations

import argparse
from pathlib import Path

from polysim.errors import PolysimError


def register(subparsers) -> None:
    from polysim.commands.reconstruct import add_arguments

    p = subparsers.add_parser(
        "batch",
        help="reconstruct many files (folders, globs, manifests) into one subfolder each, with a cache",
        description="Reconstruct every input into OUTDIR/<name>/ (as `polysim reconstruct` would), skipping "
        "items whose input bytes and effective settings are already in OUTDIR/.cache, on --jobs local worker "
        "processes or a Dask cluster; OUTDIR/batch.json and batch.md summarise every item. A failing item is "
        "recorded and the batch goes on; the exit code is 1 when any item failed.",
    )
    p.add_argument("inputs", nargs="+", help="files, folders, glob patterns, or manifests (.json/.toml: "
                   "{\"items\": [{\"input\": PATH, \"name\"?, \"seed\"?, \"solver\"?, \"config\"?, ...}]})")
    p.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    p.add_argument("--jobs", type=int, help="local worker processes (default: the core count)")
    p.add_argument("--executor", choices=("local", "dask"), default="local")
    p.add_argument("--scheduler", help="dask scheduler address (with --executor dask), e.g. tcp://10.0.0.1:8786")
    p.add_argument("--timeout", type=float, metavar="SECONDS", help="per-item time limit (local executor)")
    p.add_argument("--memory-mb", type=float, help="per-worker address-space cap in MiB (local executor)")
    add_arguments(p, with_input=False)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from polysim.batch import BatchOptions, run_batch
    from polysim.commands.reconstruct import ReconstructOptions

    if args.executor == "dask" and not args.scheduler:
        raise PolysimError("--executor dask needs --scheduler ADDRESS")
    options = BatchOptions(reconstruct=ReconstructOptions.from_args(args), executor=args.executor, jobs=args.jobs,
                           timeout=args.timeout, memory_mb=args.memory_mb, scheduler=args.scheduler,
                           quiet=args.quiet)
    result = run_batch(args.inputs, args.output, options)
    done = len(result.records) - len(result.failed)
    print(f"{done} of {len(result.records)} item(s) done in {result.seconds:.1f} s "
          f"({sum(bool(r.get('cache_hit')) for r in result.records)} from the cache)")
    for r in result.failed:
        print(f"  FAILED {r['name']}: {r['error']}")
    print(f"  summary  {result.json_path}\n  table    {result.md_path}")
    return 1 if result.failed else 0
