"""Independent implementations of the bench workload that ``mowr-jax bench --peer`` runs side
by side with the engine.

``numba_bench.py`` is a verbatim copy of the numba peer that issue 14's performance target is
measured against, written independently of this package (same step order, counter-based noise
stream and 12 metrics; validated against the numpy reference in float64 by its author). It
imports only numba and numpy, runs in a subprocess (``python -m mowr_jax.peers.numba_bench
bench ...``, or through numba_alternate.py below) and is never imported by the
package's own process; ``PEER_SHA256`` is the digest of the copied
file (tests/test_bench_peer.py checks that the copy is unchanged).

``numba_alternate.py`` is this package's: it runs the peer's own functions in a subprocess that
compiles once and then runs the whole batch on each request, so that ``bench`` can alternate
the peer's runs with the engine's (``python -m mowr_jax.peers.numba_alternate``).
"""

PEER_SHA256 = "69b41a2182575a2a19ba0c10b3c924338d76b339ffd55a78f2787a0ceadd9c33"
