"""Finite-horizon LQR/LQG: the system, its exact costs, learners and the experiment."""

from ..problems.lqr import LQRSystem, make_system, optimal_costs, policy_cost
from .experiment import LQR_METHODS, LQRConfig, aggregate, lqr_config, run_lqr, summary_table

__all__ = ["LQRConfig", "LQRSystem", "LQR_METHODS", "aggregate", "lqr_config", "make_system",
           "optimal_costs", "policy_cost", "run_lqr", "summary_table"]
