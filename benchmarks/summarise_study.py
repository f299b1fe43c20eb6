"""Print the compact comparison table of the paper study (README) from the runs' metrics.json files.

    python benchmarks/summarise_study.py SVM=runs/svm_hog HMM=runs/hmm_hog LSTM-HOG=runs/mad_hog_lstm ...
"""
import json
import sys
from pathlib import Path


def pct(x):
    return "–" if x is None else f"{100 * x:.1f} %"


def main(args):
    rows = ["| method | video acc. (paper's Avg.) | frame acc. | at touch −10 / 0 / +10 / +25 | AUC observed | earliness | HM |",
            "|---|---|---|---|---|---|---|"]
    for spec in args:
        name, path = spec.split("=", 1)
        m = json.loads((Path(path) / "metrics.json").read_text())
        at = (m.get("acc_at_touch") or {}).get("all") or {}
        touch = " / ".join(pct(at.get(k)) for k in ("-10", "0", "10", "25"))
        rows.append(f"| {name} | {pct(m.get('acc_video_macro'))} | {pct(m.get('acc_frame'))} | {touch} | "
                    f"{pct(m.get('auc_observed'))} | {m.get('earliness', 0):.2f} | {pct(m.get('hm'))} |")
    print("\n".join(rows))


if __name__ == "__main__":
    main(sys.argv[1:])
