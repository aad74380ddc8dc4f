"""``paper_hosm``: the paper's "high-order" reaching law, eq 23, as printed.

    v = -k1 phi(z) - k2 phi(zdot),     zdot = (z_k - z_{k-1}) / Ts

For the relative-degree-1 sliding variables of both examples, dz/dt contains u itself, so
``phi(dz/dt)`` in continuous time is an algebraic loop; sampled, with zdot from the difference
quotient, the law is a discontinuous first-order relay with two levels (k1 - k2, k1 + k2) and
chatters like ``smc1`` (notes §2). Implemented as printed so the claim can be tested.
"""

from __future__ import annotations

from .base import AbstractTwoGainLaw, scalar


class PaperHOSM(AbstractTwoGainLaw):
    name = "paper_hosm"
    gain_names = ("k1", "k2")
    colour = "tab:red"

    @classmethod
    def design_gains(cls, *, C, p):
        """k1 - k2 > |p| (the worse of its two relay levels) with margin: k1 = 1.5 |p| + 1,
        k2 = 0.5 (C is not used: a relay needs only the bound on p)."""
        return {"k1": 1.5 * p + 1.0, "k2": 0.5}

    def sufficient_conditions(self, *, C, p):
        return {f"k1-k2>|p| (|p|={p})": scalar(self.k1) - scalar(self.k2) > p}

    def init_state(self, z0):
        return ()

    def __call__(self, state, z, zdot, Ts):
        phi = self.switching
        return -self.k1 * phi(z) - self.k2 * phi(zdot), state
