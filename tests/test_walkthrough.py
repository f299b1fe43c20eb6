"""The README's "Your own videos" walk-through, command by command, on copies of tests/data/box.mp4; and the
end-to-end check of own recordings: two real clips named by a pattern import, validate with empty touch frames,
extract, fit and test, and the report says "touch frame known for 0 of 2 sequences"."""
from __future__ import annotations

import json
import re
import shlex
import shutil
import subprocess

import pytest

from manipred.apps.cli import main
from tests.conftest import BOX_MP4, REPO


def walkthrough_commands() -> list[str]:
    text = (REPO / "README.md").read_text()
    block = re.search(r"<!-- walkthrough:start.*?-->\s*```bash\n(.*?)```\s*<!-- walkthrough:end -->", text, re.S)
    assert block, "README.md has no walkthrough block"
    return [ln.strip() for ln in block.group(1).splitlines() if ln.strip() and not ln.startswith("#")]


def test_walkthrough_block_is_the_expected_path():
    cmds = [c.split()[1] for c in walkthrough_commands() if c.startswith("manipred ")]
    assert cmds == ["import", "validate", "extract", "crossval", "stream"]


@pytest.mark.slow
def test_readme_walkthrough_runs(tmp_path, monkeypatch, capsys):
    """Broken on purpose: making touch_frame required again fails ``validate`` here ("'' is not an
    integer"); dropping the count from report.md fails the last asserts."""
    (tmp_path / "tests" / "data").mkdir(parents=True)
    shutil.copy(BOX_MP4, tmp_path / "tests" / "data" / "box.mp4")
    shutil.copytree(REPO / "configs", tmp_path / "configs")
    monkeypatch.chdir(tmp_path)
    for cmd in walkthrough_commands():
        if cmd.startswith("manipred "):
            capsys.readouterr()
            rc = main(shlex.split(cmd)[1:])
            out = capsys.readouterr()
            assert rc == 0, f"{cmd}: {out.err[-2000:]}"
            if " validate " in f" {cmd} ":
                assert "touch frame known for 0 of 2" in out.out
        else:
            subprocess.run(cmd, shell=True, check=True, cwd=tmp_path)
    rows = (tmp_path / "data" / "myclips" / "manifest.csv").read_text().splitlines()
    assert rows[0].startswith("seq_id,subject,object,action,n_frames,touch_frame") and len(rows) == 3
    assert all(",455,," in r for r in rows[1:])  # 455 decodable frames, touch frame empty
    info = json.loads((tmp_path / "data" / "myclips" / "dataset.json").read_text())
    assert info["actions"] == {"box": ["lift", "push"]}
    run = tmp_path / "runs" / "myclips"
    m = json.loads((run / "metrics.json").read_text())
    assert m["totals"]["n_sequences"] == 2 and m["totals"]["n_sequences_touch_known"] == 0
    assert m["auc_observed"] is not None
    assert "touch frame known for 0 of 2 sequences" in (run / "report.md").read_text()
    assert "touch frame known for 0 of 1 sequences" in (run / "folds" / "subject_bob" / "report.md").read_text()
    lines = (run / "stream.jsonl").read_text().splitlines()
    assert len(lines) == 455 and "label" in json.loads(lines[0])
