"""``paper``: the observer of eq 14 as printed.

    xhat_{k+1} = xhat_k + Ts rhs^(y_k, u_k, d_k)

a copy of the nominal model evaluated at the *measurement* and driven by the true disturbance
d(t) (which a real controller cannot know). It has no output-injection term, so it cannot
correct its own error: its estimation error integrates the model mismatch and the noise
(a random walk). Kept so the paper's claim 2 can be tested.
"""

from __future__ import annotations

from .base import AbstractObserver, nominal_rhs


class PaperObserver(AbstractObserver):
    name = "paper"
    gain_names = ()

    @classmethod
    def design_gains(cls, *, L):
        return {}  # no injection, no gains

    def init_state(self, y0):
        return y0

    def estimate(self, state):
        return state

    def update(self, xhat, y, u, d, nominal, Ts):
        return xhat + Ts * nominal_rhs(nominal, y, u, d)
