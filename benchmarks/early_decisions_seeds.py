"""The three-seed tables of benchmarks/early_decisions.md from the runs of early_decisions.sh.

    python benchmarks/early_decisions_seeds.py ROOT [--dtw dtw.json]

ROOT/OBJECTIVE/sSEED is one ``early_decisions.sh`` OUT_DIR (``OBJECTIVE=… SEED=… bash benchmarks/early_decisions.sh
TS_DIR ROOT/OBJECTIVE/sSEED``); every ROOT/*/s*/runs/NAME/MODEL with a metrics.json is read. Per set, encoder and
objective: mean ± std over the seeds found of the full-length accuracy (argmax at the last frame of the test
predictions), the default rule's decision accuracy, earliness and HM (fit's metrics.json), the accuracy at 10 %
observed, and the fit wall (times.txt: final + 3 inner models); ``--dtw``: the 1-NN DTW accuracies written by
``early_decisions_aeon.py --dtw-only`` (NAMEpN is compared with NAME's).
"""
from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np

from early_decisions import MODELS, at_fraction, last_frame_acc
from manipred.core.contract import load_predictions


def run_figures(run: Path) -> dict:
    m = json.loads((run / "metrics.json").read_text())
    preds = load_predictions(run / "predictions.npz")
    return {"full": last_frame_acc(preds), "acc": m["decision"]["acc"], "earliness": m["earliness"], "hm": m["hm"],
            "at10": at_fraction(preds, 0.1)[0]}


def fit_walls(out: Path) -> dict:
    """{(NAME, MODEL): seconds} from an OUT_DIR's times.txt (the last line of each pair)."""
    walls = {}
    f = out / "times.txt"
    for line in f.read_text().splitlines() if f.is_file() else []:
        hit = re.match(r"(\S+) (\S+): (\d+) s", line)
        if hit:
            walls[hit[1], hit[2]] = float(hit[3])
    return walls


def collect(root: Path) -> dict:
    """{(NAME, MODEL, OBJECTIVE): {figure: [value per seed]}}."""
    table: dict = {}
    for out in sorted(root.glob("*/s*")):
        objective, walls = out.parent.name, fit_walls(out)
        for run in sorted(out.glob("runs/*/*")):
            if not (run / "metrics.json").is_file() or run.name not in MODELS:
                continue
            cell = table.setdefault((run.parent.name, run.name, objective), {})
            for k, v in {**run_figures(run), "wall": walls.get((run.parent.name, run.name))}.items():
                cell.setdefault(k, []).append(v)
    return table


def ms(values, digits=3) -> str:
    v = [x for x in values if x is not None]
    if not v:
        return "–"
    return f"{np.mean(v):.{digits}f} ± {np.std(v, ddof=1):.{digits}f}" if len(v) > 1 else f"{v[0]:.{digits}f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path)
    ap.add_argument("--dtw", type=Path)
    a = ap.parse_args()
    dtw = json.loads(a.dtw.read_text()) if a.dtw else {}
    table = collect(a.root)
    names = sorted({k[0] for k in table})
    print("| set | model | objective | seeds | full-length acc. | 1-NN DTW | decision acc. | earliness | **HM** "
          "| acc. at 10 % | fit wall s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in names:
        ref = (dtw.get(name) or dtw.get(re.sub(r"p\d+$", "", name)) or {}).get("1NN-DTW", {}).get("acc_full_length")
        for model in MODELS:
            for objective in ("frame", "prefix_weighted"):
                c = table.get((name, model, objective))
                if c:
                    print(f"| {name} | {model} | {objective} | {len(c['hm'])} | {ms(c['full'])} | "
                          f"{'–' if ref is None else f'{ref:.3f}'} | {ms(c['acc'])} | {ms(c['earliness'])} | "
                          f"**{ms(c['hm'])}** | {ms(c['at10'])} | {ms(c['wall'], 0)} |")


if __name__ == "__main__":
    main()
