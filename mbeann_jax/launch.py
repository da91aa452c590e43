"""``python -m mbeann_jax.launch run ...``: one host's share of a multi-process ``mbeann-jax run``.

The command line of :mod:`mbeann_jax.runs.distributed` (which splits a run's trials over the
processes of a ``jax.distributed`` job); it sits beside the CLI it calls, above the runs.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from mbeann_jax import cli
from mbeann_jax.runs.distributed import initialize_from_env, process_dir, trial_share


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mbeann_jax.launch run ...``: this process's share of ``mbeann-jax run``.

    Reads the process id and count with :func:`initialize_from_env` (``--auto`` first lets
    JAX detect a cluster), then calls ``mbeann-jax run`` with ``--trials``, ``--seed`` and
    ``--out`` replaced by the share of this process.

    Args:
        argv: ``["run", ...mbeann-jax run options]`` (default ``sys.argv[1:]``).

    Returns:
        The exit status.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    auto = "--auto" in argv
    argv = [a for a in argv if a != "--auto"]
    if not argv or argv[0] != "run":
        print("usage: python -m mbeann_jax.launch [--auto] run <mbeann-jax run options>")
        return 2
    args = cli.build_parser().parse_args(argv)
    p, n = initialize_from_env(auto=auto)
    share = trial_share(args.trials, p, n)
    if len(share) == 0:
        print(f"process {p} of {n}: no trials to run ({args.trials} trials)")
        return 0
    out = process_dir(args.out or f"runs/{args.task}-{args.algorithm}", p)
    print(
        f"process {p} of {n}: trials {share.start}..{share.stop - 1} "
        f"(seeds {args.seed + share.start}..{args.seed + share.stop - 1}) -> {out}"
    )
    extra = ["--trials", str(len(share)), "--seed", str(args.seed + share.start)]
    return cli.main([*argv, *extra, "--out", str(out)])


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
