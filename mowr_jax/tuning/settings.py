"""Options and result of a tuning run."""

from __future__ import annotations

import dataclasses
import math

from .objective import Weights

GRAD_MODES = ("auto", "forward", "reverse")


@dataclasses.dataclass(frozen=True)
class TuneSettings:
    """Options of a tuning run (validated on construction).

    controller: the controller whose gains are tuned (a registered name, or the label of a
    controller object in the study's grid). steps: optimiser iterations. teams: training teams
    per iteration. seed: root of the key schedule. horizon: simulated seconds per run [s]
    (training and validation; a multiple of the cell's Ts). lr: Adam learning rate on the
    log-gains. eps0, eps_end: tanh width at the first / last iteration (units of the switched
    signal). weights: objective weights. validate_teams: held-out teams (>= 1; 4096 for a
    report). grad_mode: auto | forward | reverse. tune_observer: also tune the observer gains.
    gain_scale: initial gains = the cell's gains times this. where: column values that select
    the study cell when the study has several for the controller (e.g. {"example": 2});
    example, scenario: shorthands for where["example"], where["scenario"]. dtype: float32
    (default) or float64 (needs jax_enable_x64; for finite-difference checks).
    """

    controller: str = "super_twisting"
    steps: int = 100
    teams: int = 256
    seed: int = 0
    horizon: float = 5.0
    lr: float = 0.05
    eps0: float = 0.05
    eps_end: float = 0.002
    weights: Weights = Weights()
    validate_teams: int = 4096
    grad_mode: str = "auto"
    tune_observer: bool = False
    gain_scale: float = 1.0
    example: int | None = None
    scenario: str | None = None
    dtype: str = "float32"
    where: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        from ..random_streams import check_seed

        check_seed(self.seed)
        if not isinstance(self.controller, str) or not self.controller:
            raise ValueError(f"controller must be a controller name, got {self.controller!r}")
        for name in ("steps", "teams", "validate_teams"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a whole number >= 1, got {v!r}")
        for name in ("horizon", "lr", "eps0", "eps_end", "gain_scale"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if self.eps_end > self.eps0:
            raise ValueError(f"eps_end ({self.eps_end}) must be <= eps0 ({self.eps0}): the "
                             f"switching is annealed towards sign")
        if self.grad_mode not in GRAD_MODES:
            raise ValueError(f"grad_mode must be one of {list(GRAD_MODES)}, got "
                             f"{self.grad_mode!r}")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"dtype must be float32 or float64, got {self.dtype!r}")
        if not isinstance(self.weights, Weights):
            raise ValueError("weights must be a mowr_jax.tuning.Weights")
        if not isinstance(self.where, dict):
            raise ValueError(f"where must be a dict of column values, got {self.where!r}")

    def cell_filter(self) -> dict:
        return {**self.where, **{k: v for k, v in (("example", self.example),
                                                   ("scenario", self.scenario))
                                 if v is not None}}


@dataclasses.dataclass
class TuneResult:
    initial: dict
    tuned: dict
    improved: bool
    grad_mode: str
    log: object          # pandas DataFrame, one row per iteration
    validation: object   # pandas DataFrame, one row per metric
    paths: dict
