"""Per-team status codes: failures are data, never exceptions inside a batch."""

from enum import IntEnum


class Status(IntEnum):
    OK = 0
    NONFINITE = 1      # a state, estimate or control became NaN or inf
    DIVERGED = 2       # |x| or the consensus error grew beyond its bound (SimConfig)
    INVALID_GRAPH = 3  # some follower is not reachable from the leader (random graphs)


STATUS_NAMES = {s.value: s.name.lower() for s in Status}
