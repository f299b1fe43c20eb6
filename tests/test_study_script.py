"""benchmarks/paper_study_loso.sh's options, with a stand-in ``manipred`` that only records its arguments: the
default run writes the shipped tables, a variant (an output folder, ``DECISION=``) writes everything into its
folder and gives every crossval the rule, and never touches the shipped files."""
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _study(tmp_path: Path, *args: str, decision: str | None = None, seeds: str | None = None) -> list[list[str]]:
    """Run the study script in a copy of benchmarks/ under tmp_path; the manipred commands it ran."""
    bench = tmp_path / "benchmarks"
    bench.mkdir(exist_ok=True)
    for name in ("paper_study_loso.sh", "study_step.sh"):
        shutil.copy(ROOT / "benchmarks" / name, bench / name)
    (bench / "summarise_study.py").write_text("")  # the tables' summary reads runs the stand-in did not write
    (bench / "paper_findings.py").write_text('import sys; print("| claims of", sys.argv[1], "|")')
    shim = tmp_path / "bin"
    shim.mkdir(exist_ok=True)
    calls = tmp_path / "calls.txt"
    calls.write_text("")
    # a report call writes a table body into its --out, as `manipred report` does
    (shim / "manipred").write_text(
        f'#!/bin/sh\nprintf "%s\\0" "$@" >> {calls}\nprintf "\\n" >> {calls}\n'
        'if [ "$1" = report ]; then prev=; for a in "$@"; do\n'
        '  [ "$prev" = --out ] && printf "## Classification accuracy\\n" > "$a"; prev=$a; done; fi\n')
    (shim / "manipred").chmod(0o755)
    (shim / "python").symlink_to(sys.executable)
    env = {**os.environ, "PATH": f"{shim}{os.pathsep}{os.environ['PATH']}"}
    env.pop("DECISION", None)
    env.pop("SEEDS", None)
    if decision is not None:
        env["DECISION"] = decision
    if seeds is not None:
        env["SEEDS"] = seeds
    subprocess.run(["bash", "benchmarks/paper_study_loso.sh", *args], cwd=tmp_path, env=env, check=True,
                   capture_output=True)
    return [line.split("\0")[:-1] for line in calls.read_text().splitlines() if line]


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_default_study_writes_the_shipped_tables(tmp_path):
    calls = _study(tmp_path)
    crossvals = [c for c in calls if c[0] == "crossval"]
    assert len(crossvals) == 7
    assert all("--decision" not in c for c in crossvals)
    assert [c[c.index("--out") + 1] for c in crossvals][0] == "runs/loso/svm_hog"
    reports = [c for c in calls if c[0] == "report"]
    assert [r[r.index("--out") + 1] for r in reports] == ["benchmarks/paper_study_loso_mad.md",
                                                         "benchmarks/paper_study_loso_haf.md"]
    assert "docs/paper_study_acc_over_time.png" in reports[0]
    assert (tmp_path / "benchmarks" / "paper_study_loso.times").read_text().splitlines()[0].startswith("extract_mad_hog ")
    head = (tmp_path / "benchmarks" / "paper_study_loso_mad.md").read_text().splitlines()
    assert head[0] == "# The paper's study on SynthMAD: actions, leave-one-subject-out"
    assert head[2].startswith("Command: `bash benchmarks/paper_study_loso.sh") and head[3].startswith("Machine: ")
    assert head[-1] == "## Classification accuracy"  # the report itself, below its header
    findings = (tmp_path / "benchmarks" / "paper_study_loso_findings.md").read_text().splitlines()
    assert findings[0].startswith("# The paper's claims") and findings[-1] == "| claims of runs/loso |"


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_variant_study_writes_only_into_its_folder(tmp_path):
    rule = "{name: stable, k: 5, threshold: 0.5}"
    calls = _study(tmp_path, "runs/fixed", decision=rule)
    crossvals = [c for c in calls if c[0] == "crossval"]
    assert len(crossvals) == 7
    for c in crossvals:
        assert "--decision" in c and c[c.index("--decision") + 1] == rule, shlex.join(c)
        assert c[c.index("--out") + 1].startswith("runs/fixed/"), shlex.join(c)
    vf = next(c for c in crossvals if "configs/mad_vf.yaml" in c)
    assert "runs/fixed/force_lstm/folds/subject_s05/model.ckpt" in vf[-1]  # its force stage: this study's
    reports = [c for c in calls if c[0] == "report"]
    assert [r[r.index("--out") + 1] for r in reports] == ["runs/fixed/paper_study_loso_mad.md",
                                                         "runs/fixed/paper_study_loso_haf.md"]
    assert all(a.split("=", 1)[1].startswith("runs/fixed/") for r in reports for a in r if "=" in a)
    assert "runs/fixed/paper_study_acc_over_time.png" in reports[0]
    assert (tmp_path / "runs/fixed/paper_study_loso.times").exists()
    assert (tmp_path / "runs/fixed/paper_study_loso_findings.md").read_text().splitlines()[-1] == "| claims of runs/fixed |"
    assert sorted(p.name for p in (tmp_path / "benchmarks").iterdir()) == [
        "paper_findings.py", "paper_study_loso.sh", "study_step.sh", "summarise_study.py"]  # no shipped table, log or times written
    assert not (tmp_path / "docs").exists()


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_seeds_give_every_crossval_the_seeds_and_vf_seed_0s_force_stage(tmp_path):
    calls = _study(tmp_path, "runs/seeds", seeds="3")
    crossvals = [c for c in calls if c[0] == "crossval"]
    assert len(crossvals) == 7 and all(c[c.index("--seeds") + 1] == "3" for c in crossvals)
    vf = next(c for c in crossvals if "configs/mad_vf.yaml" in c)
    assert "runs/seeds/force_lstm/folds/subject_s05/seeds/seed_0/model.ckpt" in vf[-1]
    head = (tmp_path / "runs/seeds/paper_study_loso_haf.md").read_text().splitlines()
    assert head[2] == "Command: `SEEDS=3 bash benchmarks/paper_study_loso.sh runs/seeds`  "


def test_a_claim_holds_only_when_the_difference_goes_its_way_and_is_significant():
    """benchmarks/paper_findings.py's verdict: the claim's direction (+1: B better, -1: B lower is better) at
    p < 0.05. Broken once by ignoring the direction: the force-MAE rows failed."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from paper_findings import finding
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    assert finding({"p": 0.01, "delta": 0.1}, +1) == "holds"
    assert finding({"p": 0.01, "delta": -0.02}, -1) == "holds"
    assert finding({"p": 0.01, "delta": 0.02}, -1).startswith("does not hold")
    assert finding({"p": 0.01, "delta": -0.1}, +1).startswith("does not hold")
    assert finding({"p": 0.2, "delta": 0.3}, +1) == "no difference detectable at this size"
