"""The numba peer as a subprocess that runs on request, so that ``mowr-jax bench --peer numba``
can alternate its runs with the engine's (one process each, never both at once).

Why. The peer's own ``bench`` command compiles and times its runs in one go, after the
engine's. On a shared 2-core machine the speed of the whole machine drifts by up to 2x between
minutes (measured: the same engine program at 2.9e7 and 4.2e7 team-steps/s ten minutes apart),
so two rates measured minutes apart give a ratio that says more about the drift than about the
two programs (0.98x to 1.60x in one hour). Alternated run by run, both see the same machine:
the ratio of each pair is the measurement, and their median the figure.

Protocol (one line of JSON an answer, on stdout; requests on stdin, a word a line):
- after start: ``{"ready": true, "compile_s", "threads", "machine", ...}`` once the kernel is
  compiled (numba's compile of the same variant ``numba_bench.py bench`` uses: ``soa-hash``,
  float32, blocks of 16, 512-bit vectors, fastmath);
- ``run``: one whole run of all the teams: ``{"run_s", "status_ok", "metrics_median"}``;
- ``quit`` or end of input: exit 0.

The workload, the kernel and its timing are ``numba_bench.py``'s own functions (``build``,
``example2_kwargs``, ``simulate``), imported unchanged: this file adds the loop only.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np


def _answer(obj: dict) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--teams", type=int, required=True)
    ap.add_argument("--steps", type=int, required=True)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    from . import numba_bench as peer  # imports numba: after the argument check

    peer.set_vector_width(512)  # numba_bench.py bench's defaults
    import numba

    kernel, compile_s = peer.build("soa-hash", "float32", 16, True)
    kw = peer.example2_kwargs(args.teams, args.seed)
    _answer({"ready": True, "impl": "numba", "variant": "soa-hash", "dtype": "float32",
             "tb": kernel.TB, "teams": args.teams, "steps": args.steps,
             "threads": numba.get_num_threads(), "compile_s": round(compile_s, 3),
             "machine": {"cpu": peer._cpu(), "cores": os.cpu_count(), "numba": numba.__version__,
                         "numpy": np.__version__,
                         "NUMBA_NUM_THREADS": os.environ.get("NUMBA_NUM_THREADS", "")}})
    for line in sys.stdin:
        word = line.strip()
        if word == "quit":
            break
        if word != "run":
            _answer({"error": f"unknown request {word!r} (run or quit)"})
            return 2
        metrics, status, run_s = peer.simulate(kernel, kw, args.steps, "float32")
        _answer({"run_s": run_s, "status_ok": int(np.sum(status == 0)),
                 "metrics_median": {k: float(np.nanmedian(v.astype(float)))
                                    for k, v in metrics.items()}})
    return 0


if __name__ == "__main__":
    sys.exit(main())
