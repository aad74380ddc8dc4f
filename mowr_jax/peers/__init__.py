"""Independent implementations of the bench workload that ``mowr-jax bench --peer`` runs side
by side with the engine.

``numba_bench.py`` is a verbatim copy of the numba peer that issue 14's performance target is
measured against, written independently of this package (same step order, counter-based noise
stream and 12 metrics; validated against the numpy reference in float64 by its author). It
imports only numba and numpy, runs in a subprocess (``python -m mowr_jax.peers.numba_bench
bench ...``) and is never imported by the package; ``PEER_SHA256`` is the digest of the copied
file (tests/test_compile_cache.py checks that the copy is unchanged).
"""

PEER_SHA256 = "69b41a2182575a2a19ba0c10b3c924338d76b339ffd55a78f2787a0ceadd9c33"
