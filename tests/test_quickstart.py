"""The README's main job, exactly as configured (only its output folders moved into tmp)."""
import json
import time

import pytest

from manipred.cli import main
from tests.conftest import REPO


@pytest.mark.slow
def test_quickstart_is_well_above_chance_within_budget(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # data/, .cache/ and runs/ are relative to the working directory
    t0 = time.time()
    assert main(["fit", "--config", str(REPO / "configs" / "quickstart.yaml")]) == 0
    elapsed = time.time() - t0
    m = json.loads((tmp_path / "runs" / "quickstart" / "metrics.json").read_text())
    assert m["chance"] == pytest.approx(0.2)
    assert m["acc_frame"] > m["chance"] + 0.1, m["acc_frame"]
    assert m["acc_video"] > m["chance"] + 0.1, m["acc_video"]
    assert (tmp_path / "runs" / "quickstart" / "plots" / "acc_curves.png").stat().st_size > 10_000
    assert elapsed < 300, f"quickstart took {elapsed:.0f} s"  # 3 min on a quiet 2-core machine; slack for CI load
