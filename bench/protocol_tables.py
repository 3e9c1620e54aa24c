"""Compact markdown tables of protocol results.json files (the figures of docs/results.md).

Usage: python bench/protocol_tables.py OUT [--metrics minFDE6,MR6_interaction,...]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

DEFAULT = "minADE6,minFDE6,MR6_argoverse,MR6_interaction,brier-minFDE6"


def _f(v: float | None, sd: float | None = None, pct: bool = False) -> str:
    if v is None or v != v:
        return "—"
    text = f"{v:.1%}" if pct else f"{v:.3f}"
    return text if sd is None or sd != sd else f"{text} ± {sd:.3f}"


def tables(payload: dict, metrics: list[str]) -> str:
    out = []
    std = payload.get("results_std", {})
    for es in payload["eval_sets"]:
        rows = payload["results"].get(es["name"], {})
        if not rows:
            continue
        cv = rows.get("constant_velocity_k6", {}).get("minFDE6")
        out += [f"**{es['name']}** (n = {es['n']})", ""]
        out += ["| model | " + " | ".join(metrics) + " | minFDE6 / CV-K6 |"]
        out += ["|---|" + "---:|" * (len(metrics) + 1)]
        for name, m in rows.items():
            sd = std.get(es["name"], {}).get(name, {})
            cells = [_f(m.get(k), sd.get(k)) for k in metrics]
            ratio = m.get("minFDE6", float("nan")) / cv if cv else float("nan")
            out.append(f"| {name} | " + " | ".join(cells) + f" | {_f(ratio)} |")
        out.append("")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out", type=Path)
    ap.add_argument("--metrics", default=DEFAULT)
    a = ap.parse_args()
    payload = json.loads((a.out / "results.json").read_text())
    print(tables(payload, a.metrics.split(",")))


if __name__ == "__main__":
    main()
