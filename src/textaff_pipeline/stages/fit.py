"""Fit: the projected track fitted to the paper's rotation + translation model."""

from __future__ import annotations

from typing import Sequence

from ..types import ClipError, ClipRef, ClipState
from ..vision.fit import fit_curve
from .base import StageContext


class FitStage:
    name = "fit"
    version = "2"

    def setup(self, ctx: StageContext) -> None:
        self.cfg = ctx.config.fit

    def prepare(self, refs: Sequence[ClipRef]) -> None:
        pass

    def process(self, state: ClipState) -> ClipState:
        assert state.trajectory is not None and state.trajectory_t is not None
        res = fit_curve(state.trajectory_t, state.trajectory, self.cfg, state.seed, size=state.image_size)
        if not res.success:
            raise ClipError("fit_failed", f"curve fit did not converge (rmse {res.rmse:.2f} px)")
        state.traj_params = res.params  # CurveParams
        state.traj_rmse = float(res.rmse)
        return state
