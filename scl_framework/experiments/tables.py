"""The paper's Table orders-sim (Markdown and LaTeX) and its significance table (Markdown).

Layout as in the paper: a column pair (forgotten, seq. end) per task order,
two lines per method (ADE above FDE), in metres; each figure as
``mean [low, high]``, the 95 % bootstrap interval over tracks and seeds (rows
without ``_ci`` keys: ``mean±std``). Dense rows
(another pedestrian count than the default) are labelled ``SCL-10`` etc.; on
a grid of several predictors (``--predictors``) a Predictor column follows
the method.
"""
from __future__ import annotations

from typing import Any, Sequence

from scl_framework.experiments.grid import METHODS

LABELS = {"cv": "CV", "vanilla": "Vanilla", "ewc": "EWC", "coreset": "Coreset", "scl": "SCL", "si": "SI",
          "si+coreset": "SI+Coreset", "offline": "Offline", "agem": "A-GEM", "mas": "MAS"}
"""Table labels of the built-in methods; any other method (``lwf``, ``lwf[lam=10]``) is named as written."""

RowKey = tuple[str, Any, Any]
"""(method, agents, predictor) of a table row."""


def method_label(method: str, agents: Any, default_agents: Any) -> str:
    label = LABELS.get(method, method)
    return label if agents == default_agents else f"{label}-{agents}"


def predictors_of(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The learned predictors of ``rows`` (their ``predictor`` other than the CV row's)."""
    return list(dict.fromkeys(r.get("predictor") for r in rows if r["method"] != "cv" and r.get("predictor")))


def _row_keys(rows: Sequence[dict[str, Any]], default_agents: Any) -> list[RowKey]:
    keys = {(r["method"], r["agents"], r.get("predictor")) for r in rows}
    rank = {m: i for i, m in enumerate(METHODS)}
    return sorted(keys, key=lambda k: (k[1] != default_agents, str(k[1]), rank.get(k[0], len(rank)), k[0],
                                       str(k[2])))


def _orders(rows: Sequence[dict[str, Any]]) -> list[str]:
    return list(dict.fromkeys(r["order"] for r in rows))


def figure(row: dict[str, Any], key: str, sign: bool, pm: str = "±") -> str:
    """``+0.12 [+0.08, +0.15]`` (``mean [low, high]``), or ``mean±std`` for a row without ``KEY_ci``."""
    fmt = "{:+.2f}" if sign else "{:.2f}"
    interval = row.get(f"{key}_ci")
    if interval is None:
        return f"{fmt.format(row[key])}{pm}{row[f'{key}_std']:.2f}"
    return f"{fmt.format(row[key])} [{fmt.format(interval[0])}, {fmt.format(interval[1])}]"


def _cell(row: dict[str, Any] | None, name: str, metric: str, sign: bool, pm: str) -> str:
    return "-" if row is None else figure(row, f"{name}_{metric}", sign, pm)


def _index(rows: Sequence[dict[str, Any]]) -> dict[tuple[str, str, Any, Any], dict[str, Any]]:
    return {(r["order"], r["method"], r["agents"], r.get("predictor")): r for r in rows}


def markdown_table(rows: Sequence[dict[str, Any]], default_agents: Any) -> str:
    orders, index = _orders(rows), _index(rows)
    several = len(predictors_of(rows)) > 1
    head = ["Method", *(["Predictor"] if several else []), ""] + [
        f"{o.replace(',', ' → ')}: {part}" for o in orders for part in ("forgotten", "seq. end")]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for method, agents, predictor in _row_keys(rows, default_agents):
        for metric in ("ade", "fde"):
            label = method_label(method, agents, default_agents) if metric == "ade" else ""
            learned = [predictor if metric == "ade" else ""] if several else []
            values = [_cell(index.get((o, method, agents, predictor)), name, metric, name == "forgotten", "±")
                      for o in orders for name in ("forgotten", "seq_end")]
            lines.append("| " + " | ".join([label, *learned, metric.upper(), *values]) + " |")
    return "\n".join(lines) + "\n"


def latex_table(rows: Sequence[dict[str, Any]], default_agents: Any) -> str:
    orders, index = _orders(rows), _index(rows)
    several = len(predictors_of(rows)) > 1
    arrow = r" $\shortrightarrow$ "
    spec = "|l |" + ("l |" if several else "") + "| l | l |" * len(orders)
    titles = [rf"\multicolumn{{2}}{{c||}}{{{o.replace(',', arrow)}}}" for o in orders]
    titles[-1] = titles[-1].replace("{c||}", "{c|}")
    part = r"\thead{forgotten \\ (mean [95\,\% CI])} & \thead{seq. end \\ (mean [95\,\% CI])}"
    lead = " & " if several else ""
    lines = [r"\begin{tabular}{" + spec + "}", r"\hline", lead + " & " + " & ".join(titles) + r"\\", r"\hline",
             "Method & " + ("Predictor & " if several else "") + " & ".join([part] * len(orders)) + r"\\",
             r"\hline"]
    for method, agents, predictor in _row_keys(rows, default_agents):
        label = method_label(method, agents, default_agents)
        for metric in ("ade", "fde"):
            sep = "/" if metric == "ade" else ""
            values = [_cell(index.get((o, method, agents, predictor)), name, metric, name == "forgotten",
                            r"$\pm$") + sep for o in orders for name in ("forgotten", "seq_end")]
            first = rf"\multirow{{2}}{{*}}{{{label}}}" if metric == "ade" else ""
            learned = [(rf"\multirow{{2}}{{*}}{{{predictor}}}".replace("_", r"\_") if metric == "ade" else "")
                       ] if several else []
            lines.append(" & ".join([first, *learned, *values]) + r" \\")
    lines += [r"\hline", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


def _p_text(value: float | None, alpha: float) -> str:
    if value is None:
        return "-"
    text = f"p = {value:.2f}" if value >= 0.005 else f"p = {value:.0e}"
    return f"**{text}**" if value < alpha else text


def significance_markdown(tests: Sequence[dict[str, Any]], alpha: float = 0.05, reference: str = "scl") -> str:
    """Per order: ``reference`` (SCL by default) against each baseline, per environment and metric, both
    tests (bold: p < alpha): the paired test over tracks (Holm) first, the paper's Mann-Whitney U on
    windows second."""
    if not tests:
        return f"No significance tests (the reference method `{reference}` did not run).\n"
    out = [f"{LABELS.get(reference, reference)} against each baseline on the errors after the last task; "
           f"**bold**: p < {alpha}.\n",
           "- **paired over tracks** (read this one): two-sided Wilcoxon signed-rank test on the per-track "
           "mean errors (every method sees the same validation windows; a track is one pedestrian), "
           "Holm-corrected over the tests of the order; `n` = tracks paired.",
           "- **Mann-Whitney U** (the paper's): two-sided, on the per-window errors as if independent; windows "
           "of one pedestrian share most of their steps, so these p-values are too small.\n"]
    several = len({t.get("predictor") for t in tests}) > 1
    rank = {m: i for i, m in enumerate(METHODS)}
    for order in dict.fromkeys(t["order"] for t in tests):
        subset = [t for t in tests if t["order"] == order]
        envs = list(dict.fromkeys(t["env"] for t in subset))
        columns = [(env, m) for env in envs for m in ("ade", "fde")]
        baselines = sorted(dict.fromkeys((t["baseline"], t.get("agents"), t.get("predictor")) for t in subset),
                           key=lambda b: (str(b[2]), str(b[1]), rank.get(b[0], len(rank)), b[0]))
        out.append(f"\n### {order.replace(',', ' → ')}\n")
        for title, key in (("paired over tracks, Holm", "p_paired"), ("Mann-Whitney U on windows", "p")):
            head = ["Method", *(["Predictor"] if several else [])] + [f"{env} {m.upper()}" for env, m in columns]
            out += [f"\n{title}:\n", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
            for baseline, agents, predictor in baselines:
                found = {(t["env"], t["metric"]): t for t in subset
                         if (t["baseline"], t.get("agents"), t.get("predictor")) == (baseline, agents, predictor)}
                cells = []
                for column in columns:
                    test = found.get(column)
                    text = "-" if test is None else _p_text(test.get(key), alpha)
                    if key == "p_paired" and test is not None and test.get("n_tracks") is not None:
                        text += f" (n {test['n_tracks']})"
                    cells.append(text)
                label = LABELS.get(baseline, baseline) + ("" if agents is None else f"-{agents}")
                out.append("| " + " | ".join([label, *([predictor or ""] if several else []), *cells]) + " |")
    return "\n".join(out) + "\n"
