"""``compare``'s tuning stage: its grid, how long each tuning run is, and the rounds that
widen the grid where a chosen point sits at its edge.

The tuning costs at most ``tuning_budget`` environment steps (default: as many as the
evaluation).  Each tuning run gets the evaluation's per-run budget, shortened so that
every grid point x tuning seed x horizon fits.  ``default`` is sized from the budget:
the finest level of ``SIZED_LEVELS`` whose runs get at least a fifth of the evaluation's
budget (else the coarsest, if its runs hold one update), in two thirds of the
tuning budget.  The last third pays for up to ``widen`` rounds: after each, a field
whose chosen value is the grid's smallest or largest gets one more value beyond it (the
next log step; a count doubled or halved; one field a method a round, the step size
first, so the grid grows by one slice) and the tuner runs again over the wider grid,
reusing every run it has (a tuning run is stored by what it runs, not by where in the
grid).  A grid of yours (``code``, ``FILE.toml``) is tuned as given.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path

import tomli_w

from ..config import ConfigError, parse_sets
from ..methods import build_episodic
from ..store import atomic_write_text
from ..sweep import Progress
from ..tune import plans, tune
from ..tune.grids import COUNT_FIELDS, SIZED_LEVELS, preset_key, sized_grid
from .gym import GYM, gym_config

WIDEN_SHARE = 1 / 3  # of the tuning budget kept for the widening rounds (default grid)


class TuningStage:
    """The grid, the steps of each tuning run (``steps``), the cap on the tuning's cost
    (``cap``) and the tuning runs planned (``runs``); ``run`` tunes, then widens."""

    def __init__(self, cfgs, tseeds, grid: str, sets, tuning_budget: int | None,
                 preset: str = "gym", widen: int = 2):
        self.evaluation = sum(len(c.methods) * len(c.seeds) * c.budget for c in cfgs)
        cap = self.evaluation if tuning_budget is None else tuning_budget
        if isinstance(cap, bool) or not isinstance(cap, int) or cap < 1:
            raise ConfigError("tuning-budget", tuning_budget, "environment steps: a "
                                                              "positive integer")
        if isinstance(widen, bool) or not isinstance(widen, int) or widen < 0:
            raise ConfigError("widen", widen, "rounds of widening: an integer >= 0")
        self.cap, self.tseeds, self.sets = cap, tuple(tseeds), list(sets)
        self.tcfgs = [gym_config(c.env, c.env_kwargs, c.horizon, methods=list(c.methods),
                                 seeds=list(tseeds), budget=c.budget,
                                 protocol=c.protocol_name, sets=sets, preset=preset)
                      for c in cfgs]
        self.top = max(self.tcfgs, key=lambda c: c.horizon)
        self.widen = widen if grid == "default" else 0
        room = cap - int(cap * WIDEN_SHARE) if self.widen else cap
        budget = cfgs[0].budget
        if grid == "default":
            for level in range(len(SIZED_LEVELS)):
                g = self.sized(level, budget)
                points, need = self.count(g)
                steps = min(budget, room // max(points * len(tseeds), 1))
                if steps >= max(need, budget // 5):
                    break
            grid = g
        else:
            points, need = self.count(grid)
            steps = min(budget, room // max(points * len(tseeds), 1))
        if steps < need:
            runs = points * len(tseeds)
            raise ConfigError("tuning-budget", cap, f"{runs} tuning runs ({points} grid "
                              f"points x {len(tseeds)} tuning seeds) would get {steps:,} "
                              f"steps each, less than one update ({need:,} steps): give at "
                              f"least --tuning-budget {-(-need * runs * cap // room)}, fewer "
                              "tuning seeds or a smaller grid")
        self.grid, self.steps, self.runs = grid, int(steps), points * len(tseeds)

    def base_tables(self) -> dict[str, dict]:
        """Each method's count at its sized grid's largest (b = N), for the base preset, so
        that the base point itself fits a tuning run (nothing for a grid of yours)."""
        out: dict[str, dict] = {}
        for m, g in (self.grid if isinstance(self.grid, dict) else {}).items():
            for c in COUNT_FIELDS:
                if c in g:
                    out.setdefault(m, {})[c] = max(g[c])
                    if c == "num_directions" and hasattr(self.top.methods[m],
                                                         "num_top_directions"):
                        out[m]["num_top_directions"] = max(g[c])
        return out

    def sized(self, level: int, budget: int) -> dict:
        """The default grid at ``level``, less the fields a ``--set`` fixed."""
        fixed: dict[str, set] = {}
        for section, key, _ in parse_sets(self.sets):
            fixed.setdefault(section, set()).add(key)
        return {m: sized_grid(hp, level, self.update_steps(m, hp), budget,
                              fixed.get(m, set()) | fixed.get(preset_key(m), set()))
                for m, hp in self.top.methods.items()}

    def update_steps(self, method: str, hp) -> int:
        """One update's worst case at the longest horizon."""
        return build_episodic(method, hp, self.top.protocol, compiled=False) \
            .samples_per_update(self.top.horizon)

    def count(self, grid) -> tuple[int, int]:
        """(the grid's points over every method and horizon, the largest update)."""
        plan_list = plans(GYM, self.tcfgs, grid, self.sets)
        need = max(build_episodic(p.method, hp, p.cfg.protocol, compiled=False)
                   .samples_per_update(p.cfg.horizon) for p in plan_list for hp in p.points)
        return sum(len(p.points) for p in plan_list), need

    def widened(self, tuning: dict) -> tuple[dict, list[str]]:
        """The grid with one value beyond an edge that a method's chosen point sits at,
        one field a method (the step size first, then the perturbation, then the count;
        a count only where an update at it fits a tuning run), and what was added."""
        new = {m: {f: list(v) for f, v in t.items()} for m, t in self.grid.items()}
        added, done = [], set()
        for e in tuning["plans"]:
            m, chosen = e["method"], e["chosen"]
            for f, vals in (self.grid.get(m, {}) if chosen and m not in done else {}).items():
                vals, v = sorted(vals), chosen.get(f)
                if len(vals) < 2 or v not in (vals[0], vals[-1]) or (
                        f in COUNT_FIELDS and v == 1 == vals[0]):
                    continue
                hi = v == vals[-1]
                if f in COUNT_FIELDS:
                    beyond = 2 * v if hi else max(1, v // 2)
                else:
                    ratio = vals[-1] / vals[-2] if hi else vals[0] / vals[1]
                    beyond = float(f"{v * ratio:.6g}")
                if beyond in new[m][f] or not self._fits(m, f, beyond):
                    continue
                new[m][f] = sorted([*new[m][f], beyond])
                added.append(f"{m} {f} {beyond:g}")
                done.add(m)  # one field a method a round: the grid grows by one slice
                break
        return new, added

    def _fits(self, method: str, field: str, value) -> bool:
        if field not in COUNT_FIELDS:
            return True
        hp = self.top.methods[method]
        tie = {"num_top_directions": value} if hasattr(hp, "num_top_directions") else {}
        hp = dataclasses.replace(hp, **{field: value, **tie})
        return self.update_steps(method, hp) <= self.steps

    def run(self, out: Path, bar: Progress, say: Callable[[str], None], **tune_kw) -> None:
        """Tune over the grid in ``out``, then widen it while rounds and budget last."""
        path = self._write(out)
        tune(GYM, out, grid=path, tuning_seeds=self.tseeds, threshold=self.steps,
             sets=self.sets, progress=bar, log=say, **tune_kw)
        for _ in range(self.widen):
            tuning = json.loads((out / "tuning.json").read_text())
            grid, added = self.widened(tuning)
            if not added:
                return
            points, _ = self.count(grid)
            more = points * len(self.tseeds) - self.runs
            if (self.runs + more) * self.steps > self.cap:
                say(f"not widened ({', '.join(added)}): {more} more tuning runs would pass "
                    f"the tuning budget of {self.cap:,} steps (--tuning-budget)")
                return
            say(f"widening the grid at its edges ({', '.join(added)}): {more} more tuning "
                "run(s)")
            bar.extend(more, more * self.steps)
            self.grid, self.runs = grid, self.runs + more
            tune(GYM, out, grid=self._write(out), tuning_seeds=self.tseeds,
                 threshold=self.steps, sets=self.sets, progress=bar, log=say, **tune_kw)

    def _write(self, out: Path) -> str:
        if not isinstance(self.grid, dict):
            return self.grid
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "grid.toml", "# compare's grid (sized from the budget, "
                          "widened where a chosen point sat at its edge)\n"
                          + tomli_w.dumps(self.grid))
        return str(out / "grid.toml")
