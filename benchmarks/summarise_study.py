"""Print the compact comparison tables of the paper study (README) from the runs' metrics.json files.

    python benchmarks/summarise_study.py SVM=runs/loso/svm_hog HMM=runs/loso/hmm_hog LSTM-HOG=runs/loso/lstm_hog ...
    python benchmarks/summarise_study.py --force force-LSTM=runs/loso/force_lstm joint-V+F=runs/loso/joint_vf
    (add --folds for a table of each fold's video accuracy / force MAE)

For a crossval run the figures are the means over its folds (and seeds, `--seeds N`), with the 95 % interval of
`metrics.json`'s `ci95` (bootstrap over the (fold, seed) units and sequences) beside the video accuracy / force
MAE, else the spread over folds (std), and the total wall time of the folds; `--folds` averages each fold over
its seeds.
"""
import json
import sys
from pathlib import Path


def pct(x):
    return "–" if x is None else f"{100 * x:.1f} %"


def seconds(m):
    s = [f.get("seconds") for f in (m.get("folds") or {}).values()]
    return "–" if not s or None in s else f"{sum(s):.0f} s"


def spread(m, key, ci_key, fmt):
    """' [lo, hi]' of the run's ci95 for ci_key, else ' ± std over folds' of key, else ''."""
    ci = (m.get("ci95") or {}).get(ci_key)
    if ci:
        return f" [{fmt(ci[0])}, {fmt(ci[1])}]"
    sd = (m.get("std") or {}).get(key)
    return "" if sd is None else f" ± {fmt(sd)}"


def actions(specs):
    rows = ["| method | video acc. (paper's Avg.) [95 % CI] or ± std over folds | frame acc. | at touch −10 / 0 / +10 / +25 | "
            "AUC observed | earliness | HM | folds' wall time |",
            "|---|---|---|---|---|---|---|---|"]
    for name, m in specs:
        at = (m.get("acc_at_touch") or {}).get("all") or {}
        touch = " / ".join(pct(at.get(k)) for k in ("-10", "0", "10", "25"))
        sp = spread(m, "acc_video_macro", "acc_video", lambda v: f"{100 * v:.1f}")
        rows.append(f"| {name} | {pct(m.get('acc_video_macro'))}{sp} | {pct(m.get('acc_frame'))} | {touch} | "
                    f"{pct(m.get('auc_observed'))} | {m.get('earliness') or 0:.2f} | {pct(m.get('hm'))} | {seconds(m)} |")
    return rows


def forces(specs):
    rows = ["| model | MAE [95 % CI] or ± std over folds | RMSE | r | MAE ring / middle / pointer / thumb | action video acc. | "
            "folds' wall time |", "|---|---|---|---|---|---|---|"]
    for name, m in specs:
        f = m.get("force_mae_per_finger") or {}
        per = " / ".join(f"{f[k]:.3f}" for k in ("ring", "middle", "pointer", "thumb") if k in f)
        sp = spread(m, "force_mae", "force_mae", lambda v: f"{v:.3f}")
        rows.append(f"| {name} | {m['force_mae']:.3f}{sp} | {m['force_rmse']:.3f} | {m['force_r']:.2f} | {per} | "
                    f"{pct(m.get('acc_video_macro'))} | {seconds(m)} |")
    return rows


def per_fold(specs, key):
    """Each fold's value (the mean over its seeds: crossval --seeds names its units 'FOLD seed=K')."""
    def by_fold(m):
        out = {}
        for unit, v in (m.get("folds") or {}).items():
            if (v or {}).get(key) is not None:
                out.setdefault(unit.split(" seed=")[0], []).append(v[key])
        return {f: sum(vs) / len(vs) for f, vs in out.items()}

    names = sorted({f for _, m in specs for f in by_fold(m)})
    rows = [f"| method | {' | '.join(n.replace('subject=', '') for n in names)} |", "|---|" + "---|" * len(names)]
    for name, m in specs:
        folds = by_fold(m)
        cells = [folds.get(n) for n in names]
        fmt = (lambda v: "–" if v is None else f"{v:.3f}") if key.startswith("force") else pct
        rows.append(f"| {name} | {' | '.join(fmt(v) for v in cells)} |")
    return rows


def main(args):
    flags = {a for a in args if a.startswith("--")}
    specs = []
    for spec in (a for a in args if not a.startswith("--")):
        name, path = spec.split("=", 1)
        specs.append((name, json.loads((Path(path) / "metrics.json").read_text())))
    force = "--force" in flags
    rows = forces(specs) if force else actions(specs)
    if "--folds" in flags:
        rows += ["", *per_fold(specs, "force_mae" if force else "acc_video_macro")]
    print("\n".join(rows))


if __name__ == "__main__":
    main(sys.argv[1:])
