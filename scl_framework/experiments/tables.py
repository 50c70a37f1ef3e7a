"""The paper's Table orders-sim (Markdown and LaTeX) and its significance table (Markdown).

Layout as in the paper: a column pair (forgotten, seq. end) per task order,
two lines per method (ADE above FDE), mean ± std in metres; dense rows
(another pedestrian count than the default) are labelled ``SCL-10`` etc.
"""
from __future__ import annotations

from typing import Any, Sequence

from scl_framework.experiments.grid import METHODS

LABELS = {"cv": "CV", "vanilla": "Vanilla", "ewc": "EWC", "coreset": "Coreset", "scl": "SCL", "si": "SI",
          "si+coreset": "SI+Coreset", "offline": "Offline", "agem": "A-GEM", "mas": "MAS"}


def method_label(method: str, agents: int, default_agents: int) -> str:
    label = LABELS.get(method, method)
    return label if agents == default_agents else f"{label}-{agents}"


def _row_keys(rows: Sequence[dict[str, Any]], default_agents: int) -> list[tuple[str, int]]:
    keys = {(r["method"], r["agents"]) for r in rows}
    rank = {m: i for i, m in enumerate(METHODS)}
    return sorted(keys, key=lambda k: (k[1] != default_agents, k[1], rank.get(k[0], len(rank)), k[0]))


def _orders(rows: Sequence[dict[str, Any]]) -> list[str]:
    return list(dict.fromkeys(r["order"] for r in rows))


def _cell(row: dict[str, Any] | None, name: str, metric: str, sign: bool, pm: str) -> str:
    if row is None:
        return "-"
    mean, std = row[f"{name}_{metric}"], row[f"{name}_{metric}_std"]
    return f"{mean:+.2f}{pm}{std:.2f}" if sign else f"{mean:.2f}{pm}{std:.2f}"


def _index(rows: Sequence[dict[str, Any]]) -> dict[tuple[str, str, int], dict[str, Any]]:
    return {(r["order"], r["method"], r["agents"]): r for r in rows}


def markdown_table(rows: Sequence[dict[str, Any]], default_agents: int) -> str:
    orders, index = _orders(rows), _index(rows)
    head = ["Method", ""] + [f"{o.replace(',', ' → ')}: {part}" for o in orders for part in ("forgotten", "seq. end")]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for method, agents in _row_keys(rows, default_agents):
        for metric in ("ade", "fde"):
            label = method_label(method, agents, default_agents) if metric == "ade" else ""
            values = [_cell(index.get((o, method, agents)), name, metric, name == "forgotten", "±")
                      for o in orders for name in ("forgotten", "seq_end")]
            lines.append("| " + " | ".join([label, metric.upper(), *values]) + " |")
    return "\n".join(lines) + "\n"


def latex_table(rows: Sequence[dict[str, Any]], default_agents: int) -> str:
    orders, index = _orders(rows), _index(rows)
    arrow = r" $\shortrightarrow$ "
    spec = "|l |" + "| l | l |" * len(orders)
    titles = [rf"\multicolumn{{2}}{{c||}}{{{o.replace(',', arrow)}}}" for o in orders]
    titles[-1] = titles[-1].replace("{c||}", "{c|}")
    part = r"\thead{forgotten \\ (mean$\pm$std)} & \thead{seq. end \\ (mean$\pm$std)}"
    lines = [r"\begin{tabular}{" + spec + "}", r"\hline", " & " + " & ".join(titles) + r"\\", r"\hline",
             "Method & " + " & ".join([part] * len(orders)) + r"\\", r"\hline"]
    for method, agents in _row_keys(rows, default_agents):
        label = method_label(method, agents, default_agents)
        for metric in ("ade", "fde"):
            sep = "/" if metric == "ade" else ""
            values = [_cell(index.get((o, method, agents)), name, metric, name == "forgotten", r"$\pm$") + sep
                      for o in orders for name in ("forgotten", "seq_end")]
            first = rf"\multirow{{2}}{{*}}{{{label}}}" if metric == "ade" else ""
            lines.append(f"{first} & " + " & ".join(values) + r" \\")
    lines += [r"\hline", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


def significance_markdown(tests: Sequence[dict[str, Any]], alpha: float = 0.05) -> str:
    """Per order: p-values of SCL against each baseline, per environment and metric (bold: p < alpha)."""
    if not tests:
        return "No significance tests (the reference method `scl` did not run).\n"
    out = [f"Two-sided Mann-Whitney U tests of SCL against each baseline on the per-example errors after "
           f"the last task; **bold**: p < {alpha}.\n"]
    for order in dict.fromkeys(t["order"] for t in tests):
        subset = [t for t in tests if t["order"] == order]
        envs = list(dict.fromkeys(t["env"] for t in subset))
        head = ["Method"] + [f"{env} {m.upper()}" for env in envs for m in ("ade", "fde")]
        out += [f"\n### {order.replace(',', ' → ')}\n", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        rank = {m: i for i, m in enumerate(METHODS)}
        for baseline in sorted(dict.fromkeys(t["baseline"] for t in subset), key=lambda m: rank.get(m, len(rank))):
            p = {(t["env"], t["metric"]): t["p"] for t in subset if t["baseline"] == baseline}
            cells = []
            for env in envs:
                for metric in ("ade", "fde"):
                    value = p.get((env, metric))
                    text = "-" if value is None else f"p = {value:.2f}"
                    cells.append(f"**{text}**" if value is not None and value < alpha else text)
            out.append("| " + " | ".join([LABELS.get(baseline, baseline), *cells]) + " |")
    return "\n".join(out) + "\n"
