"""TD-MPC (Hansen, Wang, Su, ICML 2022, v1): TOLD model, prioritized episode replay, MPPI-weighted CEM planner."""

from agents.tdmpc.action_space import ActionGeometry, BoxGeometry, FieldGeometry
from agents.tdmpc.agent import TDMPC
from agents.tdmpc.config import TDMPCConfig
from agents.tdmpc.planner import PlanNoise, PlanResult, plan

__all__ = ["TDMPC", "TDMPCConfig", "ActionGeometry", "BoxGeometry", "FieldGeometry",
           "PlanNoise", "PlanResult", "plan"]
