"""Finite-horizon LQR/LQG: the system, its exact costs, learners and the experiment."""

from .experiment import LQRConfig, aggregate, lqr_config, run_lqr, summary_table
from .learners import LQR_METHODS
from .system import LQRSystem, make_system, optimal_costs, policy_cost

__all__ = ["LQRConfig", "LQRSystem", "LQR_METHODS", "aggregate", "lqr_config", "make_system",
           "optimal_costs", "policy_cost", "run_lqr", "summary_table"]
