"""Finite-horizon LQR/LQG: the system, its exact costs, learners and the experiment."""

from ..experiments.lqr import LQR_METHODS, LQRConfig, aggregate, lqr_config, run_lqr, summary_table
from ..problems.lqr import LQRSystem, make_system, optimal_costs, policy_cost

__all__ = ["LQRConfig", "LQRSystem", "LQR_METHODS", "aggregate", "lqr_config", "make_system",
           "optimal_costs", "policy_cost", "run_lqr", "summary_table"]
