"""The compiled runner: every seed of one method in one jitted program, three stop rules.

Every problem a run can compile (a bandit, LQG, any JAX episodic problem with an exact
cost) goes through this module; a gymnasium environment, which steps on the host, is
driven by ``experiments.gym.run_one`` with the same estimators, oracle calls and key purposes
(``config.KEY_*``), and the same two stop rules checked on the host.  The stop rule is
the experiment's choice:

* the **evaluation grid** (:class:`Runner`; the bandits' curves): the run goes to its
  budget and is evaluated at fixed sample counts;
* **samples to a threshold** (:func:`threshold_loop`; the LQG experiment): the exact
  value of the current policy is checked before every update, and the run stops when it
  is within the threshold of the target;
* **regret at horizons** (:func:`regret_loop`; the appendix's online learners): each
  learner plays the regret stream with its theorem's schedule for each horizon T of a
  grid and stops after T rounds, all horizons in one pass.

The grid: one seed's run is ``lax.scan`` over the segments between evaluation points,
each a ``lax.fori_loop`` of updates; a run of many seeds is that function under
``jax.vmap`` (or ``lax.map``).  Randomness: every seed has its own key; update ``i``
uses ``fold_in(alg_key, i)`` and evaluation ``j`` uses ``fold_in(eval_key, j)``, so no
random draw depends on how runs are batched or chunked.  Chunking never changes a
number; the batch of seeds can change the last bits (XLA vectorises a batch of 1 and of
10 differently): equal to round-off.  The host drives the scan in chunks of evaluation
points, which gives a progress display and a checkpoint after each chunk (resume is
exact).

Divergence on the grid: after each segment, a non-finite metric or parameter, or a cost
above ``divergence_factor`` times the initial cost, marks the seed diverged at its
sample count; its later metrics are NaN and it stops updating.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax import lax

from . import sweep

# the purposes of the keys derived from a seed (PROTOCOL Q27): one set for every runner
# (the regret pass keeps the theory experiments' own pair, experiments/regret.py)
from .config import KEY_ALG, KEY_ENV, KEY_EVAL, KEY_INIT, KEY_INSTANCE  # noqa: F401
from .estimators.online import step
from .methods import online_learners
from .problems.regret import StreamParams, stream_chunk, unit_sphere
from .stoprules import beyond, diverged


def seed_key(seed: int) -> jax.Array:
    return jax.random.key(seed)


def sample_grid(budget: int, points: int, kind: str) -> np.ndarray:
    """Evaluation points shared by every method and seed: 0, then ``points`` up to budget."""
    if kind == "log":
        lo = min(10, budget)
        g = np.geomspace(lo, budget, points)
    else:
        g = np.linspace(budget / points, budget, points)
    g = np.unique(np.round(g).astype(np.int64))
    return np.concatenate([[0], g[g > 0]])


class Carry(NamedTuple):
    params: Any  # () for an estimator whose state holds them (``own_step``)
    est_state: Any
    opt_state: Any
    iteration: jax.Array
    samples: jax.Array
    diverged: jax.Array
    diverged_at: jax.Array
    ref_metric: jax.Array


def own_step(estimator) -> bool:
    """Whether the estimator takes its own step (ARS: ``update``, no optimizer)."""
    return getattr(estimator, "own_step", False)


def samples_per_update(problem, estimator, inst, params) -> int:
    """The samples one update draws, as counted by its oracle (traced abstractly)."""
    seen: list[int] = []
    shared = problem.shared_data()

    def one(inst_, params_):
        oracle = problem.oracle(estimator.level, problem.bind(shared, inst_))
        state = estimator.init(params_)
        if own_step(estimator):
            g, n = estimator.update(state, oracle, *jax.random.split(jax.random.key(0)), 1)
        else:
            g, _, n = estimator.estimate(jax.random.key(0), params_, state, oracle)
        seen.append(int(n))
        return g

    jax.eval_shape(one, inst, params)
    return seen[0]


class Runner:
    """A compiled, vmapped training run of one method over a batch of seeds.

    The problem's ``shared_data()`` (e.g. a data set) is an argument of the compiled
    functions, unbatched: one copy for all seeds, and not baked into the program.
    """

    def __init__(self, problem, estimator, optimizer: optax.GradientTransformation | None,
                 divergence_factor: float, chunk: int = 10, build: Callable | None = None,
                 seed_batching: str | None = None, streams: int | None = None):
        """``build(hpv) -> (estimator, optimizer)``, if given, makes the method inside the
        compiled function from ``hpv``, a dict of traced hyperparameters (step sizes,
        perturbation lengths, learning rates: the fields that change no shape).  Then
        ``run(..., points=HPV)`` runs every grid point of HPV (one value per point along
        the leading axis) for every seed, in one compiled program.  ``seed_batching``
        ("vmap" or "map"; default: the problem's) is how the seeds share the program:
        the same random streams either way, and the same numbers up to round-off.

        ``streams`` (mapped seeds only; default: one per usable core): the seeds are
        split into that many contiguous groups, each a call of the same compiled program
        from its own thread, run at once.  One LeNet update leaves the second core idle
        much of the time (small ops, one after another), so two programs at once fill
        it: 1.3-1.5x the samples per second on 2 cores (BENCHMARKS.md).  A seed's
        numbers do not depend on its group (the program maps seeds one after another)."""
        self.seed_batching = seed_batching or problem.seed_batching
        if self.seed_batching not in ("vmap", "map"):
            raise ValueError(f"seed_batching = {self.seed_batching!r}: 'vmap' or 'map'")
        if streams is None:
            streams = sweep.default_workers() if self.seed_batching == "map" else 1
        if int(streams) < 1 or (streams > 1 and self.seed_batching != "map"):
            raise ValueError(f"streams = {streams!r}: 1, or more with mapped seeds")
        self.streams = int(streams)
        self.problem, self.est, self.opt = problem, estimator, optimizer
        self.build = build
        self.divergence_factor = divergence_factor
        self.chunk = chunk
        self.shared = problem.shared_data()
        # the initial parameters are their own program: it does not depend on the method,
        # so every method of a problem compiles the same one (a compilation-cache hit);
        # a map over seeds, not a vmap: the same numbers, half the compile time (LeNet's
        # ten batched threefry draws: 8.8 s vmapped, 4.0 s mapped)
        self._params_jit = jax.jit(lambda shared, insts, kds: lax.map(
            lambda a: self._params_one(shared, *a), (insts, kds)))
        init = self._init_one
        if build is not None:  # grid points: a leading axis of each seed's carry
            init = jax.vmap(init, in_axes=(None, 0))
        init = jax.vmap(init, in_axes=(0, None))
        if self.seed_batching == "map":
            def chunk_(shared, insts, kds, carry, seg_iters, seg_index, hpv):
                return lax.map(lambda a: self._chunk_one(shared, *a, seg_iters, seg_index, hpv),
                               (insts, kds, carry))
        else:
            chunk_ = jax.vmap(self._chunk_one, in_axes=(None, 0, 0, 0, None, None, None))
        self._init_jit, self._chunk_jit = jax.jit(init), jax.jit(chunk_)
        self._hpv: dict = {}

    def _method(self, hpv):
        return (self.est, self.opt) if self.build is None else self.build(hpv)

    def _init(self, instances, key_data):
        params = self._params_jit(self.shared, instances, key_data)
        return self._init_jit(params, self._hpv)

    def _chunk(self, instances, key_data, carry, seg_iters, seg_index):
        def call(part):
            insts, kds, c = part
            return self._chunk_jit(self.shared, insts, kds, c, seg_iters, seg_index, self._hpv)

        n = len(key_data)
        k = min(self.streams, n)
        if k == 1:
            return call((instances, key_data, carry))
        bounds = np.linspace(0, n, k + 1).round().astype(int)  # contiguous, sizes +- 1
        parts = [jax.tree_util.tree_map(lambda a, lo=lo, hi=hi: a[lo:hi],
                                        (instances, key_data, carry))
                 for lo, hi in zip(bounds[:-1], bounds[1:])]
        with ThreadPoolExecutor(k) as pool:  # XLA releases the GIL while a call runs
            outs = list(pool.map(lambda p: jax.block_until_ready(call(p)), parts))
        return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *outs)

    # one seed ------------------------------------------------------------------------
    def _params_one(self, shared, inst, key_data):
        inst = self.problem.bind(shared, inst)
        key = jax.random.wrap_key_data(key_data)
        return self.problem.init_params(jax.random.fold_in(key, KEY_INIT), inst)

    def _init_one(self, params, hpv):
        est, opt = self._method(hpv)
        zero = jnp.zeros((), jnp.int64)
        # an own-step estimator's state holds the parameters
        return Carry(() if own_step(est) else params, est.init(params),
                     () if opt is None else opt.init(params), zero, zero,
                     jnp.zeros((), bool), zero - 1, jnp.full((), jnp.nan, self.problem.dtype))

    def _update(self, est, opt, inst, alg_key, i, state):
        params, est_state, opt_state, samples = state
        oracle = self.problem.oracle(est.level, inst)
        key = jax.random.fold_in(alg_key, i)
        if own_step(est):
            # an estimator that takes its own step (ARS): the update's key split into the
            # learner's and the oracle's, a third derived for ARS's random tie order
            k_alg, k_env = jax.random.split(key)
            est_state, n = est.update(est_state, oracle, k_alg, k_env, 1,
                                      jax.random.fold_in(key, 7))
            return params, est_state, opt_state, samples + n
        g, est_state, n = est.estimate(key, params, est_state, oracle)
        updates, opt_state = opt.update(g, opt_state, params)
        return optax.apply_updates(params, updates), est_state, opt_state, samples + n

    def _chunk_one(self, shared, inst, key_data, carry: Carry, seg_iters, seg_index, hpv):
        """One seed, every segment of a chunk.

        With ``build`` the carry and ``hpv`` have a leading axis of grid points, vmapped
        *inside* each update: the draws that depend only on this seed's keys (contexts,
        directions, test batches) are then made once and shared by every point (common
        random numbers, computed once).  The points share the update counter; a
        diverged point's later updates are computed and discarded.
        """
        inst = self.problem.bind(shared, inst)
        key = jax.random.wrap_key_data(key_data)
        alg_key = jax.random.fold_in(key, KEY_ALG)
        eval_key = jax.random.fold_in(key, KEY_EVAL)
        higher = self.problem.higher_is_better
        points = self.build is not None

        def update(i, state, h):
            est, opt = self._method(h)
            return self._update(est, opt, inst, alg_key, i, state)

        def close(j, c: Carry, params, est_state, opt_state, samples, iteration, h):
            """Evaluate one point after a segment and check it for divergence."""
            est, _ = self._method(h)
            held = params
            if own_step(est):
                params = est.gain(est_state)
            metric = self.problem.evaluate(inst, jax.random.fold_in(eval_key, j), params,
                                           est.obs_norm(est_state), est.test_batch)
            metric = metric.astype(c.ref_metric.dtype)
            ref = jnp.where(j == 0, metric, c.ref_metric)
            finite = jnp.isfinite(metric) & jnp.all(jnp.stack(
                [jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree_util.tree_leaves(params)]))
            bad = ~finite
            if not higher:  # stoprules: a loss beyond factor x its value at 0 samples
                bad = bad | beyond(metric, ref, self.divergence_factor, False, 1e-12, jnp)
            newly = bad & ~c.diverged
            diverged = c.diverged | bad
            out = Carry(held, est_state, opt_state, iteration, samples, diverged,
                        jnp.where(newly, samples, c.diverged_at), ref)
            return out, (jnp.where(diverged, jnp.nan, metric), samples)

        def segment(c: Carry, xs):
            n_it, j = xs
            state = (c.params, c.est_state, c.opt_state, c.samples)
            if not points:
                n = jnp.where(c.diverged, 0, n_it).astype(jnp.int64)
                new = lax.fori_loop(c.iteration, c.iteration + n,
                                    lambda i, s: update(i, s, hpv), state)
                return close(j, c, *new, c.iteration + n, hpv)
            start = c.iteration[0]
            stop = c.diverged

            def body(i, s):
                new = jax.vmap(lambda st, h: update(i, st, h))(s, hpv)
                return jax.tree_util.tree_map(
                    lambda a, b: jnp.where(stop.reshape(stop.shape + (1,) * (a.ndim - 1)),
                                           a, b), s, new)

            new = lax.fori_loop(start, start + n_it.astype(jnp.int64), body, state)
            it = c.iteration + n_it.astype(jnp.int64)
            return jax.vmap(close, in_axes=(None, 0, 0, 0, 0, 0, 0, 0))(j, c, *new, it, hpv)

        carry, outs = lax.scan(segment, carry, (seg_iters, seg_index))
        if points:  # (segments, points) -> (points, segments), as the seed axis will be
            outs = jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, 0, -1), outs)
        return carry, outs

    # many seeds, driven in chunks ---------------------------------------------------------
    def n_chunks(self, n_grid: int) -> int:
        return -(-n_grid // self.chunk)

    def schedule(self, grid: np.ndarray, per_update: int) -> np.ndarray:
        """Updates to run before each evaluation point: all that fit in its budget."""
        cumulative = grid // per_update
        return np.diff(np.concatenate([[0], cumulative])).astype(np.int64)

    def run(self, instances, key_data, grid: np.ndarray, per_update: int,
            on_chunk: Callable[[int, int], None] | None = None,
            checkpoint: Callable[[int, Any, list], None] | None = None,
            resume: tuple[int, Any, list] | None = None, points: dict | None = None):
        """Run every seed over the whole grid; returns (metrics, samples, final carry).

        ``checkpoint(next_chunk, carry, outputs)`` is called after each chunk;
        ``resume`` is such a triple, from which the run continues exactly.  With
        ``points`` (a runner made with ``build``) every output has an axis of grid
        points after the seed axis: (seeds, points, ...).
        """
        if (points is None) != (self.build is None):
            raise ValueError("points are given exactly when the runner was made with build")
        self._hpv = {} if points is None else {k: jnp.asarray(v) for k, v in points.items()}
        seg = self.schedule(grid, per_update)
        n_grid = len(grid)
        n_chunks = self.n_chunks(n_grid)
        pad = n_chunks * self.chunk - n_grid
        seg = np.concatenate([seg, np.zeros(pad, np.int64)])
        index = np.arange(len(seg), dtype=np.int64)
        if resume is not None:
            start, carry, outputs = resume
        else:
            start, carry, outputs = 0, self._init(instances, key_data), []
        for c in range(start, n_chunks):
            sl = slice(c * self.chunk, (c + 1) * self.chunk)
            carry, (metric, samples) = self._chunk(instances, key_data, carry,
                                                   jnp.asarray(seg[sl]), jnp.asarray(index[sl]))
            outputs.append((np.asarray(metric), np.asarray(samples)))
            if checkpoint is not None:
                checkpoint(c + 1, carry, outputs)
            if on_chunk is not None:
                on_chunk(c + 1, n_chunks)
        metric = np.concatenate([m for m, _ in outputs], axis=-1)[..., :n_grid]
        samples = np.concatenate([s for _, s in outputs], axis=-1)[..., :n_grid]
        if metric.shape[-1] != n_grid:  # never store a run with fewer points than its grid
            raise RuntimeError(f"{metric.shape[-1]} of {n_grid} evaluation points computed")
        return metric, samples, carry


def stack_instances(instances: list) -> Any:
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *instances)


# ---------------------------------------------------------------------------------------
# The second stop rule: samples to a threshold


def seed_stream(key_data, purpose: int) -> jax.Array:
    """The key of one purpose (``KEY_ENV``, ``KEY_ALG``, ...) from a seed's key data."""
    return jax.random.fold_in(jax.random.wrap_key_data(key_data), purpose)


class Threshold(NamedTuple):
    """Samples to a threshold: before every update the problem's exact cost J(K) of the
    current gain is compared with the target J*; the run stops when |J - J*| / J* is under
    ``threshold`` ("reached"), when the next update would pass the budget ("censored"),
    or when J(K) or the learner's state (gain, Adam moments) is non-finite or J(K) is
    above ``divergence_factor`` times max(J(K0), J*) ("diverged"; None: only non-finite
    values).  ``max_checks``: the most evaluations a run can make (budget // samples per
    update + 1), the length of the recorded cost curve."""

    threshold: float
    max_checks: int
    divergence_factor: float | None = None


def threshold_loop(problem, rule: Threshold, learner=None, build: Callable | None = None):
    """jit(vmap(one seed's samples-to-threshold loop)) of a JAX episodic problem with an
    exact cost: ``problem.initial_gain(inst)``, ``problem.oracle(inst)`` (the estimator's
    only access to the problem) and ``problem.exact_cost(inst, K, H)`` (not counted as
    samples, PROTOCOL Q26).  H and the budget are traced: one compile for every H.

    Returns ``loop(insts, targets, key_data, H, budget, points=None)`` -> (updates,
    samples used, reached, diverged, the cost before every update (NaN past the end),
    the final gain), one row per seed.  With ``build(hpv) -> learner`` the learner is made
    inside the compiled function from traced hyperparameters and the loop also maps over
    grid points: call it with ``points`` (a dict of arrays, one value per point) to get
    outputs of shape (points, seeds, ...).  Seed s's update e uses ``fold_in(k_alg, e)``
    and ``fold_in(k_env, e)`` of its ``KEY_ALG`` and ``KEY_ENV`` streams, as
    ``experiments.gym.run_one`` does."""
    if (learner is None) == (build is None):
        raise ValueError("give the learner, or build(hpv) to make it from traced values")
    thr, max_checks, factor = rule

    def one(inst, target, kd, H, budget, hpv):
        learner_ = learner if build is None else build(hpv)
        k_env, k_alg = seed_stream(kd, KEY_ENV), seed_stream(kd, KEY_ALG)
        state = learner_.init(problem.initial_gain(inst))
        oracle = problem.oracle(inst)
        per = learner_.samples_per_update(H)
        j0 = problem.exact_cost(inst, learner_.gain(state), H)
        ref = jnp.maximum(j0, target)  # stoprules: J(K) beyond factor x max(J(K0), J*)
        costs = jnp.full((max_checks,), jnp.nan, j0.dtype)
        false = jnp.zeros((), bool)
        zero = jnp.zeros((), jnp.int64)

        def body(c):
            state, e, used, _, _, _, costs = c
            J = problem.exact_cost(inst, learner_.gain(state), H)
            costs = costs.at[e].set(J)
            reached = jnp.abs(J - target) / target < thr
            # a non-finite learner state also ends the run: e.g. Adam's second moment
            # overflows (g^2 > 1.8e308 at large H) and every later step is 0
            finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in
                                        jax.tree_util.tree_leaves(state)
                                        if jnp.issubdtype(x.dtype, jnp.floating)]))
            bad = diverged(J, ref, factor, False, 0.0, jnp) | ~finite
            done = reached | bad | ((e + 1) * per > budget)
            new, n = learner_.update(state, oracle, jax.random.fold_in(k_alg, e),
                                     jax.random.fold_in(k_env, e), H)
            state = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), state, new)
            return (state, e + jnp.where(done, 0, 1), used + jnp.where(done, 0, n), done,
                    reached, bad, costs)

        init = (state, zero, zero, false, false, false, costs)
        state, e, used, _, reached, bad, costs = lax.while_loop(lambda c: ~c[3], body, init)
        return e, used, reached, bad, costs, learner_.gain(state)

    f = jax.vmap(one, in_axes=(0, 0, 0, None, None, None))
    if build is not None:
        f = jax.vmap(f, in_axes=(None, None, None, None, None, 0))
    f = jax.jit(f)

    def loop(insts, targets, key_data, H, budget, points=None):
        if (points is None) != (build is None):
            raise ValueError("points are given exactly when the loop was made with build")
        return f(insts, targets, key_data, H, budget, {} if points is None else points)

    return loop


# ---------------------------------------------------------------------------------------
# The third stop rule: regret at horizons (the appendix's online learners)


def regret_loop(stream, key, pt: tuple, d: int, learners: tuple[str, ...],
                T_grid: tuple[int, ...], chunk: int):
    """Regret at horizons: one pass over the regret stream (``problems/regret.py``) for
    every online learner named in ``learners`` (``estimators/online.py``, the registry's
    ``online`` world) and every horizon T of ``T_grid``; ``pt`` is the stream's bounds
    (a ``StreamParams`` as a tuple).

    Each (learner, T) run uses the theorem's schedule for its T and stops after T
    rounds; all runs see the same rounds (x_t, y_t) and share the learner's draws (u_t
    for BGD, e_t for RSAS): common random numbers.  The pass goes in phases between
    consecutive T of the grid, updating only the runs still playing, so the work is
    sum(T) rounds, not len(T_grid) * max(T).  Returns, per learner, the cumulative loss
    of the played points and of the centres over the first T rounds (shape
    (len(T_grid),)), and the stream's moments (S, b, c) at each T."""

    p = StreamParams(*pt)
    nT = len(T_grid)
    on = online_learners()
    sched = {m: np.array([on[m].schedule(p, d, T) for T in T_grid]) for m in learners}
    sphere = any(on[m].draw == "sphere" for m in learners)  # a learner draws directions
    vstep = {m: jax.vmap(lambda w, x, y, draw, t, mu, delta, L=on[m]: step(
        L, w, x, y, draw, t, mu, delta, p.radius), in_axes=(0, None, None, None, None, 0, 0))
        for m in learners}

    def phase(j, ws, lp, lc, S, b, cc, c0, c1):
        """Rounds [c0 chunk, c1 chunk) for the runs j, j+1, ... (those with T > c0 chunk)."""
        def one_chunk(c, carry):
            ws, lp, lc, S, b, cc = carry
            x, y = stream_chunk(stream, p, c, chunk)
            ku, ke = jax.random.split(jax.random.fold_in(key, c))
            U = unit_sphere(ku, (chunk, d)) if sphere else jnp.zeros((chunk, 1))
            E = jnp.where(jax.random.bernoulli(ke, shape=(chunk,)), 1.0, -1.0)

            def body(i, carry):
                ws, lp, lc = carry
                t = c * chunk + i
                out = ({}, {}, {})
                for m in learners:
                    draw = U[i] if on[m].draw == "sphere" else E[i]
                    w2, played, centre = vstep[m](ws[m], x[i], y[i], draw, t,
                                                  sched[m][j:, 0], sched[m][j:, 1])
                    out[0][m], out[1][m], out[2][m] = w2, lp[m] + played, lc[m] + centre
                return out

            ws, lp, lc = lax.fori_loop(0, chunk, body, (ws, lp, lc))
            return ws, lp, lc, S + x.T @ x, b + x.T @ y, cc + y @ y

        return lax.fori_loop(c0, c1, one_chunk, (ws, lp, lc, S, b, cc))

    z = jnp.zeros
    ws = {m: z((nT, d)) for m in learners}
    lp_out = {m: [] for m in learners}
    lc_out = {m: [] for m in learners}
    lp = {m: z((nT,)) for m in learners}
    lc = {m: z((nT,)) for m in learners}
    S, b, cc = z((d, d)), z((d,)), z(())
    snaps = ([], [], [])
    start = 0
    for j, T in enumerate(T_grid):
        ws, lp, lc, S, b, cc = phase(j, ws, lp, lc, S, b, cc, start // chunk, T // chunk)
        for m in learners:  # run j has finished: keep its totals, drop it
            lp_out[m].append(lp[m][0])
            lc_out[m].append(lc[m][0])
            ws[m], lp[m], lc[m] = ws[m][1:], lp[m][1:], lc[m][1:]
        for k, v in enumerate((S, b, cc)):
            snaps[k].append(v)
        start = T
    stack = {m: jnp.stack(v) for m, v in lp_out.items()}, \
        {m: jnp.stack(v) for m, v in lc_out.items()}
    return stack[0], stack[1], tuple(jnp.stack(v) for v in snaps)
