"""What a sweep's rows say: the return curves and tau plots, the Atari table against the
paper's, the model-error panel's paired differences."""

from __future__ import annotations

import csv
import json
import math
import pathlib
import statistics
from collections import defaultdict
from collections.abc import Iterable
from importlib import resources
from typing import Any

from ..stats import ci95
from .presets import ROBUST_PLANNERS, ROBUST_PLANTS, Preset


def _groups(rows: Iterable[dict[str, Any]]) -> dict[tuple[str, str, int], list[dict[str, Any]]]:
    groups: dict[tuple[str, str, int], list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[(r["env"], r["planner"], r["budget"])].append(r)
    return groups


def paper_table1() -> dict[str, dict[str, float]]:
    """Published Table 1 (SSP-MCTS and UCT, depth 100 frames), keyed by game."""
    text = resources.files("anytime_mcts").joinpath("data/ssp_mcts_paper_table1.csv").read_text()
    out = {}
    for r in csv.DictReader(text.splitlines()):
        out[r["game"].lower()] = {k: float(v) for k, v in r.items() if k != "game"}
    return out


def report(
    experiment: str, spec: Preset, preset_name: str, rows: list[dict[str, Any]], out: pathlib.Path
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = _groups(rows)
    n = max((r.get("planners", 1) for r in rows), default=1)
    workers = f", {n} planners merged at each decision" if n > 1 else ""
    lines = [f"# {experiment} ({preset_name}: {spec.description}{workers})", ""]
    if experiment == "robustness":
        lines += robustness_report(spec, rows, out, plt)
    elif experiment == "continuous":
        lines += [
            "| env | planner | sims/step | episodes | mean return | 95% CI | goal rate |",
            "| --- | --- | ---: | ---: | ---: | ---: | ---: |",
        ]
        fig, axes = plt.subplots(1, len(spec.envs), figsize=(6 * len(spec.envs), 4))
        for ax, env in zip(axes, spec.envs, strict=True):
            for planner in spec.planners:
                pts = [
                    (b, groups[(env, planner, b)])
                    for b in spec.budgets
                    if groups.get((env, planner, b))
                ]
                if not pts:
                    continue
                xs = [b for b, _ in pts]
                means = [statistics.fmean(r["return"] for r in g) for _, g in pts]
                cis = [ci95([r["return"] for r in g]) for _, g in pts]
                ax.plot(xs, means, marker="o", label=planner)
                ax.fill_between(
                    xs,
                    [m - c for m, c in zip(means, cis, strict=True)],
                    [m + c for m, c in zip(means, cis, strict=True)],
                    alpha=0.2,
                )
                for (b, g), m, c in zip(pts, means, cis, strict=True):
                    goal = statistics.fmean(r["terminated"] for r in g)
                    lines.append(
                        f"| {env} | {planner} | {b} | {len(g)} | {m:.1f} | ±{c:.1f} | {goal:.0%} |"
                    )
            ax.set_xscale("log")
            ax.set_xlabel("simulations per step")
            ax.set_ylabel("mean return (95% CI)")
            ax.set_title(env)
            ax.legend()
        fig.tight_layout()
        fig.savefig(out / "continuous_returns.png", dpi=110)
        plt.close(fig)
        top = max(spec.budgets)
        fig, axes = plt.subplots(1, len(spec.envs), figsize=(6 * len(spec.envs), 3.5))
        for ax, env in zip(axes, spec.envs, strict=True):
            hist: dict[int, int] = defaultdict(int)
            for r in groups.get((env, "ssp", top), []):
                for t, n in json.loads(r["tau_hist"]).items():
                    hist[int(t)] += n
            total = sum(hist.values()) or 1
            ax.bar(list(hist), [n / total for n in hist.values()])
            ax.set_xlabel("chosen tau (base steps)")
            ax.set_ylabel("share of decisions")
            ax.set_title(f"{env}, ssp, {top} sims/step")
        fig.tight_layout()
        fig.savefig(out / "continuous_tau.png", dpi=110)
        plt.close(fig)
    else:
        paper = paper_table1()
        lines += [
            "| game | ssp score | uct score | ssp s/step | uct s/step | paper ssp | paper uct |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
        ]
        budget = spec.budgets[0]
        for env in spec.envs:
            game = env.split("/")[1].split("-")[0]
            cols = []
            for planner in ("ssp", "uct"):
                g = groups.get((env, planner, budget), [])
                cols.append(
                    (
                        statistics.fmean(r["return"] for r in g) if g else math.nan,
                        statistics.fmean(r["seconds_per_step"] for r in g) if g else math.nan,
                    )
                )
            p = paper.get(game.lower(), {})
            lines.append(
                f"| {game} | {cols[0][0]:.0f} | {cols[1][0]:.0f} | {cols[0][1]:.3f} | "
                f"{cols[1][1]:.3f} | {p.get('ssp_mcts_score', math.nan):.0f} | "
                f"{p.get('uct_score', math.nan):.0f} |"
            )
        lines += [
            "",
            "Paper columns: Table 1 of the SSP-MCTS paper (500 simulations per step, "
            "depth 100 frames, full episodes, their machine's seconds per step).",
        ]
    (out / f"{experiment}_summary.md").write_text("\n".join(lines) + "\n")


def paired(rows: list[dict[str, Any]], base: list[dict[str, Any]]) -> tuple[float, float, int]:
    """The mean of ``rows``' returns minus ``base``'s on the same seeds, its 95% interval's
    half-width, and the number of seeds they share (0: none, and the others nan)."""
    by_seed = {r["seed"]: r["return"] for r in base}
    diffs = [r["return"] - by_seed[r["seed"]] for r in rows if r["seed"] in by_seed]
    if not diffs:
        return math.nan, math.nan, 0
    return statistics.fmean(diffs), ci95(diffs), len(diffs)


def robustness_table(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per (clock, plant variant, planner): mean return, CI, decisions, misses,
    pre-emptions, goal rate; ``ok`` says whether the default ssp is within the 95% CI of,
    or above, the best of the fixed-tau variants and ps on that plant and clock.

    Paired on the same seeds (the same starting states): every row but ssp has ``diff``,
    its mean return minus ssp's, with ``diff_ci95``; ``ssp adapt`` on a plant with an
    ``oracle`` row has ``vs_oracle`` and ``vs_oracle_ci95`` (adapt minus oracle), and
    ``adapt_ok``: within that interval of the oracle, or above it."""
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[(r.get("clock") or "sim", r["env"], r["planner"])].append(r)
    table: list[dict[str, Any]] = []
    for (clock, env, planner), g in groups.items():
        returns = [r["return"] for r in g]
        table.append(
            {
                "clock": clock,
                "plant": env,
                "planner": planner,
                "episodes": len(g),
                "mean_return": statistics.fmean(returns),
                "ci95": ci95(returns),
                "decisions": statistics.fmean(r["decisions"] for r in g),
                "misses": statistics.fmean(r["misses"] for r in g),
                "preemptions": statistics.fmean(r.get("preemptions", 0) for r in g),
                "goal_rate": statistics.fmean(r["terminated"] for r in g),
            }
        )
    order = {p.label: i for i, p in enumerate(ROBUST_PLANNERS)}
    plants_order = {p.label: i for i, p in enumerate(ROBUST_PLANTS)}
    table.sort(
        key=lambda t: (t["clock"], plants_order.get(t["plant"], 99), order.get(t["planner"], 99))
    )
    for t in table:
        rows_of = {p: g for (c, e, p), g in groups.items() if (c, e) == (t["clock"], t["plant"])}
        if t["planner"] != "ssp":
            d, ci, n = paired(rows_of[t["planner"]], rows_of.get("ssp", []))
            if n:
                t["diff"], t["diff_ci95"] = d, ci
            if t["planner"] == "ssp adapt" and "oracle" in rows_of:
                d, ci, n = paired(rows_of["ssp adapt"], rows_of["oracle"])
                if n:
                    t["vs_oracle"], t["vs_oracle_ci95"] = d, ci
                    t["adapt_ok"] = d + ci >= 0.0
            continue
        rivals = [
            u for u in table
            if u["clock"] == t["clock"] and u["plant"] == t["plant"]
            and (u["planner"].startswith("ssp tau=") or u["planner"] == "ps")
        ]  # fmt: skip
        if rivals:
            best = max(rivals, key=lambda u: u["mean_return"])
            t["ok"] = t["mean_return"] + t["ci95"] >= best["mean_return"] - best["ci95"]
    return table


def robustness_report(
    spec: Preset, rows: list[dict[str, Any]], out: pathlib.Path, plt: Any
) -> list[str]:
    table = robustness_table(rows)
    lines = [
        "Paired columns: the row's return minus ssp's (or the oracle's) on the same seeds, "
        "with the 95% interval of those differences.",
        "",
        "| clock | plant | planner | episodes | mean return | 95% CI | − ssp (paired) "
        "| − oracle (paired) | decisions | misses | pre-emptions | goal rate | ssp ok "
        "| adapt ok |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: "
        "| --- | --- |",
    ]

    def diff(t: dict[str, Any], key: str) -> str:
        if key not in t:
            return ""
        return f"{t[key]:+.1f} ± {t[key + '_ci95']:.1f}"

    for t in table:
        ok = "" if "ok" not in t else ("yes" if t["ok"] else "no")
        adapt_ok = "" if "adapt_ok" not in t else ("yes" if t["adapt_ok"] else "no")
        lines.append(
            f"| {t['clock']} | {t['plant']} | {t['planner']} | {t['episodes']} | "
            f"{t['mean_return']:.1f} | ±{t['ci95']:.1f} | {diff(t, 'diff')} | "
            f"{diff(t, 'vs_oracle')} | {t['decisions']:.1f} | "
            f"{t['misses']:.1f} | {t['preemptions']:.1f} | {t['goal_rate']:.0%} | {ok} | "
            f"{adapt_ok} |"
        )
    families = list(dict.fromkeys(p.label.split(" ")[0] for p in ROBUST_PLANTS))
    clocks = ["sim", "real"]
    fig, axes = plt.subplots(
        len(clocks), len(families), figsize=(5 * len(families), 3.6 * len(clocks)), squeeze=False
    )
    for i, clock in enumerate(clocks):
        for j, fam in enumerate(families):
            ax = axes[i][j]
            variants = [p.label for p in ROBUST_PLANTS if p.label.split(" ")[0] == fam]
            for planner in (p.label for p in ROBUST_PLANNERS):
                pts = [
                    (k, t) for k, v in enumerate(variants) for t in table
                    if t["clock"] == clock and t["plant"] == v and t["planner"] == planner
                ]  # fmt: skip
                if pts:
                    ax.errorbar(
                        [k for k, _ in pts], [t["mean_return"] for _, t in pts],
                        yerr=[t["ci95"] for _, t in pts], marker="o", capsize=3, label=planner,
                    )  # fmt: skip
            ax.set_xticks(range(len(variants)))
            ax.set_xticklabels([v[len(fam) :].strip() or "exact" for v in variants], fontsize=8)
            ax.set_title(f"{fam}, {clock} clock", fontsize=9)
            ax.set_ylabel("mean return (95% CI)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "robustness_returns.png", dpi=110)
    plt.close(fig)
    return lines
