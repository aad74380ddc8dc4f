"""Communication delay of a team's links (docs/semantics.md, "Communication delay").

``LinkDelay(samples, max_delay)``: link j -> i (column j) and the pin of follower i (column N)
deliver the sender's broadcast ``samples[i, j]`` sampling periods late. ``max_delay`` is static:
it sizes the ring buffer the engine keeps in its scan carry (memory O(max_delay), independent
of the horizon), so teams of one batch share it while their delays differ.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Int

from ._checks import check_int_at_least, concrete


class LinkDelay(eqx.Module):
    samples: Int[Array, "N N+1"]
    """Delay of each link in samples: [i, j] for the edge j -> i, [i, N] for the leader's pin;
    the diagonal [i, i] delays follower i's own broadcast in its own neighbourhood error (a
    processing latency, usually 0)."""
    max_delay: int = eqx.field(static=True)
    """Largest delay any team of the batch may have (>= 1; the ring buffer's length)."""

    def __init__(self, samples: ArrayLike, max_delay: int | None = None):
        raw = concrete(samples)  # before the int32 cast, which would truncate 1.5 to 1 silently
        if raw is not None and raw.dtype.kind not in "iub" and (
                raw.dtype.kind not in "f" or not np.all(np.isfinite(raw) & (raw == np.round(raw)))):
            bad = np.unique(raw[~(np.isfinite(raw) & (raw == np.round(raw)))]) \
                if raw.dtype.kind == "f" else raw.reshape(-1)
            raise ValueError(f"LinkDelay.samples must be whole numbers of samples (integers), "
                             f"got {bad.tolist()[:6]}")
        self.samples = jnp.asarray(samples, dtype=jnp.int32)
        d = concrete(self.samples)
        if max_delay is None:
            if d is None:
                raise ValueError("LinkDelay: give max_delay when the delays are traced")
            max_delay = max(int(np.max(d, initial=0)), 1)
        check_int_at_least("LinkDelay.max_delay", max_delay, 1)
        self.max_delay = int(max_delay)

    def __check_init__(self):
        d = concrete(self.samples)
        if d is None:
            return
        if d.ndim < 2 or d.shape[-1] != d.shape[-2] + 1:
            raise ValueError(f"LinkDelay.samples must have shape (N, N + 1) (edges j -> i in "
                             f"columns 0..N-1, the leader's pin in column N), got {d.shape}")
        if np.any(d < 0) or np.any(d > self.max_delay):
            raise ValueError(f"LinkDelay.samples must be integers in [0, max_delay = "
                             f"{self.max_delay}], got {np.unique(d).tolist()[:8]}")

    @classmethod
    def uniform(cls, n_followers: int, samples: int, max_delay: int | None = None, *,
                self_delay: bool = False) -> LinkDelay:
        """Every link (edges and pins) delayed by the same number of samples; with
        ``self_delay`` each follower also uses its own state that late in its neighbourhood
        error (the uniform-delay protocol of Olfati-Saber & Murray, 2004)."""
        check_int_at_least("delay samples", samples, 0)
        d = np.full((n_followers, n_followers + 1), samples, dtype=np.int32)
        if not self_delay:
            np.fill_diagonal(d[:, :n_followers], 0)
        return cls(d, max_delay=max(samples, 1) if max_delay is None else max_delay)
