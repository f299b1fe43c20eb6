"""Print the compact comparison tables of the paper study (README) from the runs' metrics.json files.

    python benchmarks/summarise_study.py SVM=runs/loso/svm_hog HMM=runs/loso/hmm_hog LSTM-HOG=runs/loso/lstm_hog ...
    python benchmarks/summarise_study.py --force force-LSTM=runs/loso/force_lstm joint-V+F=runs/loso/joint_vf
    (add --folds for a table of each fold's video accuracy / force MAE)

For a crossval run the figures are the means over its folds, with the spread over folds (std) beside the
video accuracy / force MAE and the total wall time of the folds.
"""
import json
import sys
from pathlib import Path


def pct(x):
    return "–" if x is None else f"{100 * x:.1f} %"


def seconds(m):
    s = [f.get("seconds") for f in (m.get("folds") or {}).values()]
    return "–" if not s or None in s else f"{sum(s):.0f} s"


def actions(specs):
    rows = ["| method | video acc. (paper's Avg.) ± std over folds | frame acc. | at touch −10 / 0 / +10 / +25 | "
            "AUC observed | earliness | HM | folds' wall time |",
            "|---|---|---|---|---|---|---|---|"]
    for name, m in specs:
        at = (m.get("acc_at_touch") or {}).get("all") or {}
        touch = " / ".join(pct(at.get(k)) for k in ("-10", "0", "10", "25"))
        sd = (m.get("std") or {}).get("acc_video_macro")
        spread = "" if sd is None else f" ± {100 * sd:.1f}"
        rows.append(f"| {name} | {pct(m.get('acc_video_macro'))}{spread} | {pct(m.get('acc_frame'))} | {touch} | "
                    f"{pct(m.get('auc_observed'))} | {m.get('earliness') or 0:.2f} | {pct(m.get('hm'))} | {seconds(m)} |")
    return rows


def forces(specs):
    rows = ["| model | MAE ± std over folds | RMSE | r | MAE ring / middle / pointer / thumb | action video acc. | "
            "folds' wall time |", "|---|---|---|---|---|---|---|"]
    for name, m in specs:
        f = m.get("force_mae_per_finger") or {}
        per = " / ".join(f"{f[k]:.3f}" for k in ("ring", "middle", "pointer", "thumb") if k in f)
        sd = (m.get("std") or {}).get("force_mae")
        spread = "" if sd is None else f" ± {sd:.3f}"
        rows.append(f"| {name} | {m['force_mae']:.3f}{spread} | {m['force_rmse']:.3f} | {m['force_r']:.2f} | {per} | "
                    f"{pct(m.get('acc_video_macro'))} | {seconds(m)} |")
    return rows


def per_fold(specs, key):
    names = sorted({f for _, m in specs for f in (m.get("folds") or {})})
    rows = [f"| method | {' | '.join(n.replace('subject=', '') for n in names)} |", "|---|" + "---|" * len(names)]
    for name, m in specs:
        folds = m.get("folds") or {}
        cells = [(folds.get(n) or {}).get(key) for n in names]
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
