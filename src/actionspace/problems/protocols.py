"""The episodic protocols, JAX-free: the episodic estimators' choices (any episodic problem)
and the LQG system's fields (``problems/lqr.py`` re-exports it), so that the gymnasium LQR
environment (``envs/lqr.py``) and its vector workers load without JAX."""

from __future__ import annotations

from dataclasses import dataclass

from ..config import _choice, _nonnegative, _positive


@dataclass(frozen=True)
class EpisodicProtocol:
    """The episodic estimators' choices (REINFORCE's Q21 and ExAct's replay), for any
    episodic problem; :class:`LQRProtocol` adds the LQG system's fields.

    REINFORCE's log-std score: "code" (a - mu)^2 / s^2 (the -1 is missing) or "exact"
    (a - mu)^2 / s^2 - 1; the return weighting each step: the whole trajectory's
    ("total", code) or the reward to go ("to_go"); "none" (code) or "batch_mean"
    baseline; gradients averaged over all steps ("steps", code) or summed over time and
    averaged over trajectories ("trajectories").  ExAct (appendix eq. action_space_rl):
    the perturbed action sequence is replayed "open_loop" (the paper: a_t + nu delta_t,
    whatever the states do) or "closed_loop" (a_t = K y_t + nu delta_t on the perturbed
    trajectory, whose derivative is the true policy gradient); with the base rollout's
    start state and process noise ("common") or fresh noise ("fresh")."""

    reinforce_score: str = "exact"
    reinforce_return: str = "total"
    reinforce_baseline: str = "none"
    reinforce_average: str = "trajectories"
    exact_replay: str = "closed_loop"
    exact_noise: str = "common"

    def validate(self) -> None:
        _choice("protocol.reinforce_score", self.reinforce_score, ("code", "exact"))
        _choice("protocol.reinforce_return", self.reinforce_return, ("total", "to_go"))
        _choice("protocol.reinforce_baseline", self.reinforce_baseline, ("none", "batch_mean"))
        _choice("protocol.reinforce_average", self.reinforce_average,
                ("steps", "trajectories"))
        _choice("protocol.exact_replay", self.exact_replay, ("open_loop", "closed_loop"))
        _choice("protocol.exact_noise", self.exact_noise, ("common", "fresh"))


@dataclass(frozen=True)
class LQRProtocol(EpisodicProtocol):
    """The finite-horizon LQG system and the quirks of the authors' LQG code (PROTOCOL 5A,
    Q21 to Q27), one field each."""

    # PROTOCOL 5A.1 and D1: control cost R = r I (code 0.01, paper 1e-3); process noise
    # xi_t ~ N(0, noise_var I); A = U diag(s) U' with s the eigenvalues of T'T scaled to
    # norm ``a_norm`` and the smaller half multiplied by ``a_low_factor``; K0 = k0 * ones.
    control_cost: float = 1e-3
    noise_var: float = 0.01
    a_norm: float = 0.9
    a_low_factor: float = 0.1
    initial_gain: float = 0.01
    # Q23: the cost J(K) of a stationary policy: "code" propagates the covariance as
    # A S A' + B K S K' B' (cross terms missing); "exact" uses (A + BK) S (A + BK)'.
    policy_cost: str = "exact"
    # Q23/D21: process noise in J(K) and in the optimum J* ("included" adds W to the
    # covariance and sum_k tr(W P_k) to J*), or "ignored" (code).
    cost_noise: str = "included"
    # 5A.6: "within 5%" = |J(K) - J*| / J* < threshold, tested before every update.
    threshold: float = 0.05
    # the REINFORCE and ExAct fields (Q21, eq. action_space_rl): see EpisodicProtocol

    def validate(self) -> None:
        _positive("protocol.control_cost", self.control_cost)
        _nonnegative("protocol.noise_var", self.noise_var)
        _positive("protocol.a_norm", self.a_norm)
        _nonnegative("protocol.a_low_factor", self.a_low_factor)
        _nonnegative("protocol.initial_gain", self.initial_gain)
        _choice("protocol.policy_cost", self.policy_cost, ("code", "exact"))
        _choice("protocol.cost_noise", self.cost_noise, ("ignored", "included"))
        _positive("protocol.threshold", self.threshold)
        EpisodicProtocol.validate(self)
