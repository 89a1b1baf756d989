"""The store scored: each cell's final-stage returns, curves and evaluations (`Scored`), the cells the grid expects,
differences between two cells with their intervals, and the few words every section prints them with."""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import numpy as np

from reporting.settings import Args
from reporting.stats import (
    aggregate_poi,
    comparison_rng,
    curve,
    final_stage_return,
    finite,
    prob,
    seed_mean_curve,
    welch_ci,
    welch_from_stats,
)
from reporting.store import (
    BEYOND_SEEDS,
    EXTENDED_AFTER_LOOK,
    FOLLOW_UPS,
    GRID_EXTRAS_ENV,
    PAPER_SEEDS,
    PAPER_TABLE2,
    SETTINGS,
    check_cells,
    current_first,
    grid_seeds,
    read_result,
    scan_store,
    stale_runs,
)


def seed_list(seeds) -> str:
    """[1, 2, 3, 5] -> '1-3, 5'."""
    parts = []
    for s in sorted(seeds):
        if parts and s == parts[-1][1] + 1:
            parts[-1][1] = s
        else:
            parts.append([s, s])
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in parts)


def fmt(x: float | None, digits: int = 2) -> str:
    return "–" if x is None or np.isnan(x) else f"{x:.{digits}f}"


def mean_std(vals) -> str:
    """'mean ± std (n=k)' over the finite values; one value alone; – for none."""
    v = finite(vals)
    if len(v) == 0:
        return "–"
    return f"{v.mean():.2f} ± {v.std(ddof=1):.2f} (n={len(v)})" if len(v) > 1 else f"{v[0]:.2f} (n=1)"


def interval(lo: float, hi: float) -> str:
    return f"[{lo:.2f}, {hi:.2f}]"


@dataclass(frozen=True)
class Difference:
    """mean(a) - mean(b) over two arms' finite scores, Welch's 95% interval, and the n of each arm."""

    diff: float
    lo: float
    hi: float
    n_a: int
    n_b: int

    def __str__(self) -> str:
        return f"{self.diff:+.2f} {interval(self.lo, self.hi)} (n={self.n_a}, {self.n_b})"

    @property
    def direction(self) -> int:
        """1 where the interval lies above 0, -1 below, 0 where it contains 0 (the seeds cannot tell the arms apart)."""
        return 1 if self.lo > 0 else -1 if self.hi < 0 else 0


def chance_line(diffs: list[Difference]) -> str:
    """How many of these CAPO - PPO comparisons exclude 0, beside what chance alone gives: each interval excludes 0
    with probability about 5% where the arms do not differ (Welch's interval is approximate at 6-10 seeds), and the
    cells are separate runs, so with no difference anywhere the count is about Binomial(N, 0.05)."""
    n, up, down = len(diffs), sum(d.direction == 1 for d in diffs), sum(d.direction == -1 for d in diffs)
    k = up + down
    odds = f", and {k} or more would with probability {prob(at_least(k, n, 0.05))}" if k else ""
    sides = " and ".join(one_sided(up, down, n))
    return (
        f"Of {'these' if n != 1 else 'this'} {n} comparison{'s' * (n != 1)}, {k} exclude{'s' * (k == 1)} 0 ({up} with CAPO "
        f"higher, {down} lower). Each is a 5% test, so were CAPO and PPO alike everywhere about {0.05 * n:.2f} would "
        f"exclude 0 by chance{odds}. Each side alone is a 2.5% test: about {0.025 * n:.2f} would lie above by chance and "
        f"as many below{f', {sides}' if sides else ''}."
    )


def one_sided(up: int, down: int, n: int) -> list[str]:
    """For each side with cells on it, how likely chance alone puts that many or more there (each side a 2.5% test)."""
    return [
        f"{c} or more {where} with probability {prob(at_least(c, n, 0.025))}"
        for c, where in ((up, "above"), (down, "below"))
        if c
    ]


def at_least(k: int, n: int, p: float) -> float:
    """P(X >= k) for X ~ Binomial(n, p)."""
    return 1 - sum(math.comb(n, i) * p**i * (1 - p) ** (n - i) for i in range(k))


def every_cell(args, s: Scored, beyond: Scored) -> list[tuple[str, str, Difference, tuple | None]]:
    """Every CAPO - PPO comparison the store holds, with P(CAPO > PPO) and its interval: the paper's grid in both
    settings, then MuJoCo (reference PPO)."""
    cells = [
        (e, SETTINGS[c], d, poi(s, f"capo{c}", f"ppo{c}", [e], args.bootstrap))
        for e in args.envs
        if e in PAPER_TABLE2
        for c in SETTINGS
        if (d := s.difference(e, f"capo{c}", f"ppo{c}"))
    ]
    return cells + [
        (e, SETTINGS["+ref"], d, poi(beyond, "capo+ref", "ppo+ref", [e], args.bootstrap))
        for e in args.beyond_envs
        if (d := beyond.difference(e, "capo+ref", "ppo+ref"))
    ]


def interim(env_id: str, d: Difference) -> str:
    """', interim: 5 of 10 planned seeds' while a MuJoCo cell without a look has fewer seeds than planned, else
    nothing."""
    target = BEYOND_SEEDS.get(env_id, 10)
    short = env_id not in EXTENDED_AFTER_LOOK and min(d.n_a, d.n_b) < target
    return f", interim: {min(d.n_a, d.n_b)} of {target} planned seeds" if short else ""


def count_line(cells: list[tuple[str, str, Difference, tuple | None]]) -> str:
    """The count of every_cell in one sentence, for the README."""
    n, up, down = len(cells), sum(c[2].direction == 1 for c in cells), sum(c[2].direction == -1 for c in cells)
    odds = "".join(f", {x}" for x in one_sided(up, down, n))
    return (
        f"Over every CAPO − PPO cell held ({n}: the paper's grid in both settings and MuJoCo): CAPO above PPO beyond "
        f"noise in {up}, within noise in {n - up - down}, below in {down}; chance alone would put about {0.025 * n:.2f} "
        f'on each side{odds} (RESULTS.md, "Every CAPO − PPO cell, counted").'
    )


def poi_side(p: tuple | None) -> int | None:
    """Which side of 0.5 an interval of P(a > b) lies: 1 above, -1 below, 0 where it holds 0.5; None without one."""
    return None if p is None else 1 if p[1] > 0.5 else -1 if p[2] < 0.5 else 0


def count_section(cells: list[tuple[str, str, Difference, tuple | None]], beyond_envs: tuple = ()) -> list[str]:
    """Every cell's CAPO - PPO, counted the way a reviewer weighing a change to PPO reads it: by the difference of means,
    then by P(CAPO > PPO); a cell whose seeds were extended after a look at fewer says so, and a MuJoCo cell
    (beyond_envs) short of its planned seeds says it is counted at an interim n."""
    lines = [
        "",
        "## Every CAPO − PPO cell, counted",
        "",
        "Each cell of the paper's grid in both settings and each MuJoCo cell (reference PPO): final-stage return, "
        "Welch's 95% interval. A change to PPO earns its place by matching or beating PPO nearly everywhere (CleanRL "
        "took RPO after it matched or beat PPO on 57 of 61 environments); a cell is counted *above* or *below* only "
        "where its interval excludes 0. The second reading counts the same cells by P(CAPO > PPO), the share of seed "
        "pairs in which CAPO scores higher, where its 95% interval excludes 0.5.",
        "",
    ]
    if not cells:
        return lines + ["No cell holds both arms yet."]
    n, up, down = len(cells), sum(c[2].direction == 1 for c in cells), sum(c[2].direction == -1 for c in cells)

    def look(e: str, setting: str, d: Difference) -> str | None:
        """How seeds 11-20 came to be added to this cell, once they are there."""
        return EXTENDED_AFTER_LOOK.get(e) if setting == SETTINGS["+ref"] and d.n_a > 10 else None

    def pending(e: str, setting: str, d: Difference) -> str:
        """'interim: 5 of 10 planned seeds' for a MuJoCo cell short of its planned seeds, else nothing."""
        return interim(e, d)[2:] if e in beyond_envs and setting == SETTINGS["+ref"] else ""

    def named(e: str, setting: str, d: Difference) -> str:
        how, short = look(e, setting, d), pending(e, setting, d)
        return f"{e} ({setting}{f'; seeds 11-20 {how}' if how else ''}{f'; {short}' if short else ''})"

    lines += ["| outcome | by the difference of means | which | by P(CAPO > PPO) | which |", "|---|---|---|---|---|"]
    for name, direction in (("above PPO beyond noise", 1), ("within noise", 0), ("below PPO beyond noise", -1)):
        which = [named(e, setting, d) for e, setting, d, _ in cells if d.direction == direction]
        by_rank = [named(e, setting, d) for e, setting, d, p in cells if poi_side(p) == direction]
        lines.append(
            f"| {name} | {len(which)} | {', '.join(which) if direction else ''} | {len(by_rank)} | "
            f"{', '.join(by_rank) if direction else ''} |"
        )
    looked = [named(e, setting, d) for e, setting, d, _ in cells if look(e, setting, d)]
    short = [named(e, setting, d) for e, setting, d, _ in cells if pending(e, setting, d)]
    lines += [
        "",
        chance_line([c[2] for c in cells]),
        "",
        f"Read as a reviewer would: CAPO matches or beats PPO (within noise or above) in {n - down} of {n} cells, is "
        f"above it beyond noise in {up}, below in {down}; with no difference anywhere about {0.025 * n:.2f} cells would "
        "land on each side by chance, and the cells' intervals are separate tests, not corrected for their number. "
        "P(CAPO > PPO)'s interval comes from a bootstrap over few seeds and is optimistic (report definitions), so its "
        "count leans outside 0.5 more often than its nominal 5%."
        + (
            f" Seeds were extended after a look at n = 10 in {'; '.join(looked)}: that n was chosen after seeing the "
            "cell's data, but a cell is counted beyond noise at n = 20 only if it was beyond noise at n = 10 too, so "
            "extending only hits keeps each cell's chance of a false hit at or below its test's level."
            if looked
            else ""
        )
        + (
            f" Counted before all their planned seeds are in: {'; '.join(short)}; such a cell may move when the rest "
            "are in."
            if short
            else ""
        ),
    ]
    return lines


def difference(a, b) -> Difference | None:
    """The Difference of two arms' scores over their finite values; None below 2 each."""
    a, b = finite(a), finite(b)
    return (
        Difference(float(a.mean() - b.mean()), *welch_ci(a, b), len(a), len(b)) if len(a) > 1 and len(b) > 1 else None
    )


def diff_cells(a, b) -> tuple[str, str, str]:
    """(difference, 'Welch CI (n=na, nb)', beyond noise?) of mean(a) - mean(b) over finite values; blanks below 2 each."""
    d = difference(a, b)
    if d is None:
        return "", "", ""
    return (
        f"{d.diff:.2f}",
        f"{interval(d.lo, d.hi)} (n={d.n_a}, {d.n_b})",
        {1: "yes, higher", -1: "yes, lower", 0: "no"}[d.direction],
    )


def outcome(d: Difference, whose: str = "the") -> str:
    """A CAPO - PPO difference in words."""
    return {
        1: "CAPO is higher beyond noise",
        -1: "CAPO is lower beyond noise",
        0: f"{whose} seeds cannot tell CAPO from PPO",
    }[d.direction]


def fmt_steps(x: float | None) -> str:
    return "–" if x is None else f"{x / 1e3:.0f}k"


@dataclass
class Scored:
    runs: dict  # (env, arm, seed) -> result
    finals: dict  # (env, arm, seed) -> final-stage return
    grids: dict  # env -> the learning curves' step grid
    curves: dict  # (env, arm) -> (seed-mean curve, sample std over seeds, n seeds)
    cells: dict  # (env, arm) -> seeds reported

    def seeds(self, env_id: str, arm: str) -> list[int]:
        return self.cells.get((env_id, arm), [])

    def scores(self, env_id: str, arm: str) -> np.ndarray:
        return np.array([self.finals[env_id, arm, s] for s in self.seeds(env_id, arm)])

    def evaluations(self, env_id: str, arm: str) -> list[dict]:
        return [
            self.runs[env_id, arm, s]["evaluation"]
            for s in self.seeds(env_id, arm)
            if "evaluation" in self.runs[env_id, arm, s]
        ]

    def external(self, env_id: str, arm: str) -> bool:
        return any("external" in self.runs[env_id, arm, s]["meta"] for s in self.seeds(env_id, arm))

    def difference(self, env_id: str, a: str, b: str) -> Difference | None:
        return difference(self.scores(env_id, a), self.scores(env_id, b))

    def why_not_compared(self, env_id: str, a: str, b: str) -> str:
        """Why two arms have no Difference: 'not run' when one has no runs, else too few scores."""
        if not (self.seeds(env_id, a) and self.seeds(env_id, b)):
            return "not run"
        return f"too few seeds (n = {len(finite(self.scores(env_id, a)))}, {len(finite(self.scores(env_id, b)))})"


def score(args: Args, runs: dict) -> Scored:
    finals, seed_curves, grids, cells = {}, {}, {}, {}
    for (env_id, arm, seed), r in sorted(runs.items()):
        steps_returns = np.array(r["returns"], dtype=float).reshape(-1, 2)
        budget = r["meta"]["args"]["total_timesteps"]
        finals[env_id, arm, seed] = final_stage_return(
            steps_returns[:, 0], steps_returns[:, 1], budget, args.final_fraction
        )
        grid = grids.setdefault(env_id, np.linspace(0, budget, args.grid_points + 1)[1:])
        if grid[-1] != budget:
            sys.exit(
                f"error: {env_id} has runs with different budgets ({int(grid[-1])} and {budget} steps); report them separately."
            )
        seed_curves.setdefault((env_id, arm), []).append(
            curve(steps_returns[:, 0], steps_returns[:, 1], grid, args.window_fraction * budget)
        )
        cells.setdefault((env_id, arm), []).append(seed)
    curves = {cell: (*seed_mean_curve(cs), len(cs)) for cell, cs in seed_curves.items()}
    return Scored(runs, finals, grids, curves, cells)


def poi_name(a: str, b: str, envs: list[str]) -> str:
    """The name of a probability-of-improvement comparison, which seeds its bootstrap."""
    return f"P({a} > {b}) on {', '.join(envs)}"


def poi(s: Scored, a: str, b: str, envs: list[str], n: int) -> tuple[float, float, float] | None:
    """P(a > b), mean over envs, and its 95% interval from the comparison's own bootstrap; None below 2 seeds each."""
    pairs = [(finite(s.scores(e, a)), finite(s.scores(e, b))) for e in envs]
    if any(len(x) < 2 for pair in pairs for x in pair):
        return None
    return aggregate_poi(pairs, n, comparison_rng(poi_name(a, b, envs)))


def poi_text(s: Scored, a: str, b: str, envs: list[str], n: int) -> str:
    """'P [95% CI]' of P(a > b) as `poi` gives it; blank below 2 seeds each."""
    p = poi(s, a, b, envs, n)
    return "" if p is None else f"{p[0]:.2f} {interval(p[1], p[2])}"


def paper_difference(env_id: str) -> Difference:
    """The paper's CAPO - PPO with Welch's interval from its Table 2 mean ± std (taken as the sample std) at its 6 seeds."""
    (ca, sa), (cb, sb) = PAPER_TABLE2[env_id]["capo"], PAPER_TABLE2[env_id]["ppo"]
    return Difference(ca - cb, *welch_from_stats(ca, sa, PAPER_SEEDS, cb, sb, PAPER_SEEDS), PAPER_SEEDS, PAPER_SEEDS)


CONTROL_MEANING = {  # where CAPO beats PPO: what CAPO - capo-batch-mean says, by the direction of its interval
    1: "CAPO beats its batch-mean control: the per-sample signal, not only its average, makes the difference here",
    -1: "the batch-mean control scores higher than CAPO: the average omega does as well",
    0: "the batch-mean control cannot be told from CAPO, so these seeds do not show that the per-sample signal, "
    "rather than its batch average, makes the difference",
}


def control_against_ppo(s: Scored, env_id: str, c: str) -> str:
    """Where CAPO beats PPO and its batch-mean control cannot be told from CAPO: whether the control itself beats PPO
    (then the batch's average omega already gives a gain), in a clause that follows CONTROL_MEANING[0]."""
    v = s.difference(env_id, f"capo-batch-mean{c}", f"ppo{c}")
    if v is None:
        return ""
    said = {1: "is itself above PPO beyond noise", 0: "cannot be told from PPO either", -1: "is below PPO beyond noise"}
    return (
        f"; the control {said[v.direction]}, batch-mean − PPO {v.diff:+.2f} {interval(v.lo, v.hi)} (n = {v.n_a}, "
        f"{v.n_b}){': the batch-average omega already gives a gain over PPO' if v.direction == 1 else ''}"
    )


def control_needed(s: Scored, env_id: str, c: str) -> bool:
    """Whether CAPO - PPO excludes 0 in setting c, so that its batch-mean control is part of the grid."""
    d = s.difference(env_id, f"capo{c}", f"ppo{c}")
    return d is not None and d.direction != 0


def expected_cells(args: Args, s: Scored, store: dict) -> dict[tuple[str, str], tuple[int, ...]]:
    """(environment, arm) -> the seeds the report expects. With --seeds: those seeds of every arm of the report and of
    every arm in the store. Without: issue 17's grid (grid_seeds) of the report's arms, of the arms already in the
    store on GRID_EXTRAS_ENV, of the batch-mean control wherever CAPO - PPO excludes 0, at capo's seeds there,
    and of issue 26's FOLLOW_UPS at seeds 1-10. Imported arms are expected of no seed."""
    imported = {cell for cell in store if s.external(*cell)}
    if args.seeds is not None:
        cells = [(e, a) for e in args.envs for a in args.algos] + list(store)
        return {cell: tuple(args.seeds) for cell in cells if cell not in imported}
    expected = {(e, a): grid_seeds(e, a) for e in args.envs for a in args.algos}
    expected |= {cell: grid_seeds(*cell) for cell in store if cell[0] == GRID_EXTRAS_ENV and cell not in imported}
    expected |= {
        (e, f"capo-batch-mean{c}"): grid_seeds(e, f"capo{c}")
        for e in args.envs
        for c in SETTINGS
        if control_needed(s, e, c)
    }
    expected |= {cell: tuple(range(1, 11)) for cell in FOLLOW_UPS if cell[0] in args.envs}
    return expected


def load(args: Args, envs: tuple[str, ...]) -> tuple[dict, Scored, dict]:
    """The store's cells of envs, their runs scored (the current ones first: current_first), and the stale runs."""
    store = scan_store(args.results_dir, envs)
    runs = {
        (e, a, seed): read_result(args.results_dir / e / a / f"seed{seed}.json")
        for (e, a), seeds in store.items()
        for seed in seeds
        if args.seeds is None or seed in args.seeds
    }
    stale = stale_runs(runs, args.presets, args.results_dir)
    runs = current_first(runs, stale)
    check_cells(runs)
    return store, score(args, runs), stale


def sensitivity_envs(args: Args, s: Scored) -> list[str]:
    return [e for e in args.envs if any(s.seeds(e, f"capo{c}") and s.seeds(e, f"ppo{c}") for c in args.cells if c)]


def setting_groups(arms: tuple[str, ...]) -> list[list[str]]:
    """The arms grouped by setting (capo, ppo, a2c; capo+ref, ppo+ref): the arms an IQM or profile compares."""
    groups = {}
    for arm in arms:
        groups.setdefault(arm.partition("+")[2], []).append(arm)
    return list(groups.values())


def normalised_scores(s: Scored, envs, arms: list[str]) -> tuple[list[str], dict[str, list[np.ndarray]]]:
    """Final-stage returns normalised per environment to [0, 1] by the lowest and highest run there of `arms`, over
    the environments where all of them have scores: those environments, and each arm's scores in their order."""
    envs = [e for e in envs if all(len(finite(s.scores(e, a))) for a in arms)]
    bounds = {}
    for env_id in envs:
        every = np.concatenate([finite(s.scores(env_id, a)) for a in arms])
        bounds[env_id] = every.min(), max(every.max() - every.min(), 1e-12)
    return envs, {arm: [(finite(s.scores(e, arm)) - bounds[e][0]) / bounds[e][1] for e in envs] for arm in arms}
